"""One campaign run, as a worker executes it: the flight (simulated in the worker, cached on disk per
scenario, seed and duration), the estimator, and one table row of its evaluation.

:func:`execute` never raises for a run that fails: the row says ``status: failed`` with the error,
so that one bad run cannot stop a campaign. Only the row (a flat dict of numbers and short
strings) goes back through the scheduler; flights stay where the workers made them.
"""

from __future__ import annotations

import fcntl
import functools
import os
import socket
import subprocess
import time
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from evaluation.comparison import PARAMETER_COLUMNS, bound_rms, evaluate_method
from fgloc.app.campaign.spec import Estimator, FlightKey, RunSpec
from fgloc.app.pipeline import run_method
from fgloc.base.flight import Flight, load_flight, save_flight

AXES = ("east", "north", "up")
MEMORY_FLIGHTS = 2  # flights a worker keeps in memory: the runs of one flight are submitted together


class RunStatus(str, Enum):
    OK = "ok"
    FAILED = "failed"


@dataclass
class _Memo:
    flights: dict

    def get(self, key: str) -> Flight | None:
        return self.flights.get(key)

    def put(self, key: str, flight: Flight) -> None:
        self.flights[key] = flight
        while len(self.flights) > MEMORY_FLIGHTS:
            self.flights.pop(next(iter(self.flights)))


_MEMO = _Memo({})


@functools.cache
def code_version() -> str:
    """The code a worker runs: fgloc's version and, in a git checkout, ``git describe --always
    --dirty`` (rows of one campaign folder made by different code are flagged by the summary)."""
    from fgloc import __version__

    try:
        described = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).resolve().parent,
                                   capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        described = ""
    return f"{__version__}+{described}" if described else __version__


def cached_flight(key: FlightKey, cache: Path) -> tuple[Flight, float]:
    """The simulated flight of ``key`` and the CPU seconds this call spent simulating it (0 when it
    came from the cache). The first worker to need a flight simulates it and writes it into
    ``cache/<flight_id>`` (a flight directory, atomically) under a file lock; the others wait and read it."""
    memo = _MEMO.get(key.flight_id)
    if memo is not None:
        return memo, 0.0
    cache.mkdir(parents=True, exist_ok=True)
    folder = cache / key.flight_id
    spent = 0.0
    with open(cache / f"{key.flight_id}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not folder.is_dir():
            from fgloc.sim import simulate

            start = time.process_time()
            simulation = simulate(key.scenario.load(), seed=key.seed, duration=key.duration)
            save_flight(simulation.flight, folder)
            spent = time.process_time() - start
    flight = load_flight(folder)
    _MEMO.put(key.flight_id, flight)
    return flight, spent


def _axes(prefix: str, values) -> dict:
    return {f"{prefix}_{axis}": float(v) for axis, v in zip(AXES, np.asarray(values, dtype=float))}


def _counts(diagnostics: dict) -> dict:
    """Gated, used and forced measurement counts as flat ``<what>_<kind>`` columns."""
    out = {}
    for what in ("used", "gated", "forced"):
        value = diagnostics.get(what)
        if isinstance(value, dict):
            out.update({f"{what}_{kind}": int(n) for kind, n in value.items() if isinstance(n, (int, np.integer))})
    for name, value in diagnostics.items():
        if ("gated" in name or "rejected" in name) and isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            out[name] = int(value)
    return out


def _estimate_row(run: RunSpec, flight: Flight) -> dict:
    estimator = run.method.estimator
    if estimator.is_filter:
        from fgloc.estimation.ukf.options import FilterMethod

        result = run_method(flight, FilterMethod(estimator.value), filter_options=run.method.filter_options())
    else:
        result = run_method(flight, estimator.smoother_method, smoother_options=run.method.smoother_options())
    row = {"cpu_s": result.cpu_time, "wall_s": result.runtime}
    if result.error is not None:
        return {**row, "status": RunStatus.FAILED.value, "error": result.error}
    evaluation = evaluate_method(result, flight.truth)
    row.update(status=RunStatus.OK.value, samples=evaluation.samples)
    row.update(_axes("rmse", evaluation.rmse) | _axes("me", evaluation.me) | _axes("sd", evaluation.sd))
    row.update(rmse_3d=float(evaluation.rmse_3d), rotation_deg=float(evaluation.rotation_deg), nees=float(evaluation.nees_mean))
    for parameter in evaluation.parameters:
        row[f"err_{parameter.name}"] = parameter.error
        row[f"sigma_{parameter.name}"] = parameter.sigma
        row[f"z_{parameter.name}"] = parameter.error / parameter.sigma if parameter.sigma > 0 else float("nan")
    row.update(_counts(result.diagnostics))
    return row


def _bound_row(flight: Flight) -> dict:
    from fgloc.estimation.smoothing import SmootherOptions, cramer_rao_bound

    start, cpu = time.perf_counter(), time.process_time()
    bound = cramer_rao_bound(flight, SmootherOptions())
    row = _axes("crb", bound_rms(bound, float(bound.t[0]), float(bound.t[-1])))
    for name in PARAMETER_COLUMNS:
        if name in bound.std:
            row[f"crb_{name}"] = float(bound.std[name][-1])
    return {**row, "status": RunStatus.OK.value, "cpu_s": time.process_time() - cpu, "wall_s": time.perf_counter() - start}


def execute(run: RunSpec, cache: Path | str) -> dict:
    """Run one campaign run and return its table row (see the module docstring)."""
    row = {**run.labels(), "worker": f"{socket.gethostname()}:{os.getpid()}", "code": code_version()}
    try:
        flight, row["simulate_cpu_s"] = cached_flight(run.flight, Path(cache))
        row["flight_seconds"] = float(flight.imu.t[-1] - flight.imu.t[0])
        row.update(_bound_row(flight) if run.method.estimator is Estimator.BOUND else _estimate_row(run, flight))
    except Exception as error:  # noqa: BLE001  a failing run is a row of the table, not the end of the campaign
        from fgloc.app.pipeline import error_text

        row.update(status=RunStatus.FAILED.value, error=error_text(error))
    return row
