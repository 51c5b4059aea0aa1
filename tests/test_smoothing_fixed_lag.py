"""Fixed-lag smoother with shared parameter variables (parameter segments): the graph ties segments
by walks only, marginalization folds old keyframes into the parameters (the head at the end agrees
with ISAM2 over the whole flight), outputs stay per keyframe, recovery keeps working."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from evaluation.metrics import rmse
from fgloc.sim import load_scenario, simulate
from fgloc.estimation.smoothing import FixedLagSolver, SmootherMethod, SmootherOptions, run_smoother
from fgloc.estimation.smoothing.fixed_lag import run_fixed_lag
from fgloc.estimation.smoothing.graph import FlightGraph, Keys, parameter_segments
from fgloc.estimation.smoothing.initialization import vision_initial_values
from fgloc.estimation.smoothing.keyframes import build_keyframes


@pytest.fixture(scope="module")
def flight():
    return simulate(load_scenario("flight2"), seed=205, duration=10.0).flight


def test_parameter_segments() -> None:
    t = np.array([0.0, 0.4, 0.99, 1.0, 2.5, 3.0])
    assert parameter_segments(t, None) is None and parameter_segments(t, 0.0) is None
    assert parameter_segments(t, math.inf) == (0,) * 6
    assert parameter_segments(t + 7.0, 1.0) == (0, 0, 0, 1, 2, 3)
    keys = Keys((1, 2), (0, 0, 1))
    assert keys.rope(0) == keys.rope(1) != keys.rope(2)
    assert keys.marker(1, 2) == keys.marker(0, 2) != keys.marker(0, 1)
    assert keys.pose(0) != keys.pose(1)
    # Without segments every keyframe has its own parameters, as before.
    plain = Keys((1, 2))
    assert plain.rope(3) == gtsam.symbol("l", 3) and plain.parameters_of(3)[0] == plain.rope(3)


def _walk_factor_count(graph: FlightGraph) -> int:
    """Motion factors that touch only parameter variables (the walks)."""
    count = 0
    for k in range(1, len(graph)):
        parameters = set(graph.keys.parameters_of(k - 1)) | set(graph.keys.parameters_of(k))
        factors = graph.motion_factors(k)
        count += sum(set(factors.at(i).keys()) <= parameters for i in range(factors.size()))
    return count


def test_segments_walk_only_between_segments(flight) -> None:
    options = SmootherOptions(keyframe_stride=3, parameter_segment=4.0)
    graph = FlightGraph(flight, build_keyframes(flight, options), options)
    segments = graph.keys.segments
    changes = sum(segments[k] != segments[k - 1] for k in range(1, len(graph)))
    assert changes == len(set(segments)) - 1 >= 1
    # Per segment change: rope, dt, time offset and one walk per marker.
    assert _walk_factor_count(graph) == changes * (3 + len(graph.keys.marker_ids))
    values = vision_initial_values(graph)
    assert values.exists(graph.keys.rope(len(graph) - 1)) and not values.exists(gtsam.symbol("l", len(set(segments))))


@pytest.mark.parametrize("segment", [math.inf, 4.0])
def test_shared_parameters_keep_what_marginalization_folds_in(flight, segment) -> None:
    # The sliding-window solver needs one parameter variable for the flight; segments run on ISAM2.
    solver = FixedLagSolver.SLIDING_WINDOW if math.isinf(segment) else FixedLagSolver.ISAM2
    options = SmootherOptions(fixed_lag_parameter_segment=segment, lag=1.0, fixed_lag_solver=solver)
    fixed = run_smoother(flight, SmootherMethod.FIXED_LAG, options)
    whole = run_smoother(flight, SmootherMethod.ISAM2, options)
    assert len(fixed.trajectory) == len(fixed.head) == len(whole.trajectory)
    assert np.all(rmse(fixed.trajectory, flight.truth) < 0.2)
    # Marginalized keyframes' information stays in the shared parameters: at the last keyframe the
    # fixed-lag head and ISAM2 (nothing marginalized) agree to a fraction of the parameters' sigma.
    for column in ("rope_length", "dt_z", "tf1_z"):
        sigma = whole.trajectory.std[column][-1]
        assert np.isfinite(sigma) and sigma > 0
        assert abs(fixed.head.columns[column][-1] - whole.trajectory.columns[column][-1]) < 0.25 * sigma, column
    # Per-keyframe outputs: within a segment the lagged parameters are what was known when each
    # keyframe left the window, so they change along the flight.
    assert np.ptp(fixed.trajectory.columns["rope_length"]) > 0
    assert np.all(np.isfinite(fixed.trajectory.std["rope_length"]))


class _BrokenLink(FlightGraph):
    """No factors at all into one keyframe (a dropout of every stream): its state is unconstrained
    on arrival."""

    broken = 20

    def keyframe_factors(self, k: int, initial: gtsam.Values | None = None) -> gtsam.NonlinearFactorGraph:
        return gtsam.NonlinearFactorGraph() if k == self.broken else super().keyframe_factors(k, initial)


def test_recovery_keeps_the_shared_parameters(flight) -> None:
    options = SmootherOptions(keyframe_stride=3, lag=1.0, parameter_segment=math.inf)
    graph = _BrokenLink(flight, build_keyframes(flight, options), options)
    result = run_fixed_lag(graph, vision_initial_values(graph))
    recoveries = result.diagnostics["recoveries"]
    # The empty keyframe is singular once the next one links to it (or at once).
    assert recoveries and recoveries[0]["keyframe"] in (_BrokenLink.broken, _BrokenLink.broken + 1)
    assert np.all(np.isfinite(result.trajectory.position))
    assert np.all(rmse(result.trajectory, flight.truth) < 0.3)
    # The re-anchored parameters keep what they had accumulated, jointly: the rope length's sigma
    # ends near the unbroken run's (loose recovery priors would leave it larger, separate marginal
    # priors on the correlated rope length and dt smaller: measured 0.033 against 0.043 m).
    intact = FlightGraph(flight, build_keyframes(flight, options), options)
    reference = run_fixed_lag(intact, vision_initial_values(intact)).trajectory.std["rope_length"][-1]
    assert 0.95 * reference < result.trajectory.std["rope_length"][-1] < 1.25 * reference
