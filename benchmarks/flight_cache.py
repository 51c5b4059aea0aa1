"""Simulated conic-level flights cached on disk, shared by the benchmarks that rerun the same
flights (accuracy_ukf, bound_ukf, consistency_parameters, manifold_vs_vector).

A cached flight written by an older simulator is simulated again when its flight.yaml lacks what
the simulator states now (``rope.stretch_sigma``, ninth session): an estimator would otherwise
read the old file's defaults and measure the old model without saying so. Other simulator changes
still need the cache deleted.
"""

from __future__ import annotations

from pathlib import Path

from fgloc.base.flight import Flight, load_flight, save_flight
from fgloc.base.flight.io import read_config


def cached_flight(directory: Path, scenario: str, seed: int | None, duration: float | None = None) -> Flight:
    """The flight in ``directory``, simulated there first (``scenario``: a name or YAML path;
    ``seed`` None: the scenario's own) when absent or written by an older simulator."""
    yaml = directory / "flight.yaml"
    if not yaml.is_file() or read_config(yaml).rope.stretch_sigma is None:
        from fgloc.sim import load_scenario, simulate

        save_flight(simulate(load_scenario(scenario), seed=seed, duration=duration).flight, directory, force=True)
    return load_flight(directory)
