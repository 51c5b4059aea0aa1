"""The registry of measurement kinds: the one list from which the estimators take their
measurements.

Each entry names its kind and where its parts live: the graph factors of a keyframe (the
CustomFactor graph of the fixed-lag smoother, ISAM2 and the Python/gtsam LM batch), their
vectorized form (the default sparse batch solver; None for a factor the sparse batch leaves to
gtsam's linearization, with the built-in factors), and whether the UKF applies it. A kind that is
the smoothers' vision factor (fix or conic) is used when the smoother's options choose it.

Because both smoother factor lists are derived from :data:`REGISTRY`, a kind cannot be in one and
silently missing from the other; tests/test_measurement_registry.py checks, for every kind, that
both graphs hold the same factors with the same error.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gtsam

from fgloc.estimation.measurements import ahrs, conic, fiducial, rope
from fgloc.estimation.measurements.kinds import MeasurementKind


@dataclass(frozen=True)
class Measurement:
    """One registered kind: ``graph_factors(graph, k)`` the factors at keyframe k of a
    :class:`fgloc.estimation.smoothing.graph.FlightGraph`; ``vectorized(graph)`` an object with
    ``blocks(state_arrays, with_jacobians) -> list[Block]`` holding the same factors for the whole
    flight (None: gtsam linearizes the factors in the sparse batch too); ``vision``: one of the
    alternative vision factors, used when the smoother's options select this kind; ``ukf``: the
    UKF applies this kind (its update is in :mod:`fgloc.estimation.ukf.updates`)."""

    kind: MeasurementKind
    graph_factors: Callable[[object, int], list[gtsam.NonlinearFactor]]
    vectorized: Callable[[object], object] | None
    vision: bool = False
    ukf: bool = False


# In the order their factors enter a keyframe's graph (and their blocks the sparse batch).
REGISTRY: tuple[Measurement, ...] = (
    Measurement(rope.KIND, rope.graph_factors, rope.RopeBlocks, ukf=True),
    Measurement(ahrs.KIND, ahrs.graph_factors, None, ukf=True),
    Measurement(fiducial.KIND, fiducial.graph_factors, fiducial.FiducialBlocks, vision=True, ukf=True),
    Measurement(conic.KIND, conic.graph_factors, conic.ConicBlocks, vision=True),
)


def smoother_measurements(vision: MeasurementKind) -> list[Measurement]:
    """The registered kinds a smoother uses with the vision factor ``vision`` (FIDUCIAL or CONIC)."""
    return [m for m in REGISTRY if not m.vision or m.kind is vision]


def ukf_kinds() -> list[MeasurementKind]:
    """The kinds the UKF applies, in the enum's order (the order of its tallies)."""
    applied = {m.kind for m in REGISTRY if m.ukf}
    return [kind for kind in MeasurementKind if kind in applied]
