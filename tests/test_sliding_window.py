"""The sliding-window fixed-lag solver against gtsam's IncrementalFixedLagSmoother on the same
factors: with every variable relinearized at every solve and a few Gauss-Newton solves per
keyframe, both solve each window to its minimum and marginalize at the same points, so the head
and lagged estimates and their marginal sigmas must agree to solver tolerance."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fgloc.base.errors import EstimationError
from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, run_smoother
from fgloc.estimation.smoothing.options import FixedLagSolver
from fgloc.sim import load_scenario, simulate

# Both solvers follow the same scheme (fgloc.estimation.smoothing.sliding_window), so with the
# same options they solve the same linear systems; relinearizing every variable at every solve
# (threshold 0, skip 1) makes the check cover relinearization, and a 0.3 s lag on a 1.2 s flight
# marginalization. Two regimes:
# * "marginalization": one solve per keyframe, keyframes leave through the Schur complement here
#   and ISAM2's marginalizeLeaves there;
# * "gauss-newton": no keyframe leaves, three Gauss-Newton solves per keyframe.
# What remains is floating point: ISAM2 factors the Jacobian by QR, here the normal equations by
# Cholesky (condition number up to ~1e7 in these windows). Measured agreement: 1e-11 m and 5e-9
# relative on sigmas; tolerances 1e-8 m and 1e-6 relative.
# (With marginalization and several solves per keyframe the two differ by ~0.2 mm: ISAM2's extra
# updates back-substitute only steps above its wildfire threshold, 1e-3.)
POSITION_TOLERANCE, SIGMA_RELATIVE = 1e-8, 1e-6
REGIMES = {
    "marginalization": SmootherOptions(lag=0.3, relinearize_threshold=0.0, relinearize_skip=1, fixed_lag_iterations=1),
    "gauss-newton": SmootherOptions(lag=10.0, relinearize_threshold=0.0, relinearize_skip=1, fixed_lag_iterations=3),
}


@pytest.fixture(scope="module")
def flight():
    return simulate(load_scenario("flight2"), seed=20, duration=1.2).flight


@pytest.fixture(scope="module", params=sorted(REGIMES))
def regime(request, flight):
    options = REGIMES[request.param]
    runs = {solver: run_smoother(flight, SmootherMethod.FIXED_LAG, replace(options, fixed_lag_solver=solver)) for solver in FixedLagSolver}
    return request.param, runs, POSITION_TOLERANCE, SIGMA_RELATIVE


def _positions(trajectory) -> np.ndarray:
    return np.asarray(trajectory.position)


@pytest.mark.parametrize("which", ["trajectory", "head"])
def test_estimates_equal_gtsam_incremental_fixed_lag(regime, which) -> None:
    _, runs, tolerance, _ = regime
    ours, theirs = (getattr(runs[s], which) for s in (FixedLagSolver.SLIDING_WINDOW, FixedLagSolver.ISAM2))
    assert len(ours) == len(theirs) > 20
    assert np.allclose(ours.t, theirs.t)
    difference = np.abs(_positions(ours) - _positions(theirs))
    assert difference.max() < tolerance, difference.max()
    assert np.abs(np.asarray(ours.velocity) - np.asarray(theirs.velocity)).max() < 10 * tolerance
    for column in ("rope_length", "dt_x", "dt_z", "time_offset", "gnss_x", "ba_z", "bg_z", "tf1_x"):
        assert np.abs(ours.columns[column] - theirs.columns[column]).max() < tolerance, column


@pytest.mark.parametrize("which", ["trajectory", "head"])
def test_marginals_equal_gtsam_incremental_fixed_lag(regime, which) -> None:
    _, runs, _, relative = regime
    ours, theirs = (getattr(runs[s], which) for s in (FixedLagSolver.SLIDING_WINDOW, FixedLagSolver.ISAM2))
    columns = ("east", "north", "up", "ve", "vn", "vu", "roll", "pitch", "yaw")
    if which == "trajectory":  # the lagged estimate has every variable's marginal
        columns += ("rope_length", "time_offset", "dt_x", "dt_z", "gnss_x", "ba_z", "bg_z", "tf1_x")
    for column in columns:
        a, b = ours.std[column], theirs.std[column]
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(b > 0), column
        assert np.max(np.abs(a - b) / b) < relative, (column, np.max(np.abs(a - b) / b))


def test_marginalization_happened(regime) -> None:
    # With the 0.3 s lag on a 1.2 s flight most keyframes left the window through the Schur
    # complement; either way the lagged estimate differs from the head (it saw later frames).
    name, runs, _, _ = regime
    result = runs[FixedLagSolver.SLIDING_WINDOW]
    assert result.diagnostics["solver"] == "sliding-window"
    assert result.diagnostics["solves"] == (3 if name == "gauss-newton" else 1) * len(result.trajectory)
    assert result.diagnostics["relinearized_variables"] > 0
    assert np.abs(_positions(result.trajectory) - _positions(result.head)).max() > 1e-4


def test_default_options_match_isam2_accuracy(flight) -> None:
    # With the defaults (relinearize above 0.05 every 10th solve, one solve per keyframe), the two
    # solvers follow the same scheme; their errors against the truth stay within 2 mm of each other.
    from evaluation.metrics import rmse

    errors = {solver: rmse(run_smoother(flight, SmootherMethod.FIXED_LAG, SmootherOptions(lag=0.3, fixed_lag_solver=solver)).trajectory, flight.truth)
              for solver in FixedLagSolver}
    assert np.all(np.abs(np.asarray(errors[FixedLagSolver.SLIDING_WINDOW]) - np.asarray(errors[FixedLagSolver.ISAM2])) < 2e-3), errors


def test_parameter_segments_need_isam2(flight) -> None:
    options = SmootherOptions(fixed_lag_parameter_segment=0.4, fixed_lag_solver=FixedLagSolver.SLIDING_WINDOW)
    with pytest.raises(EstimationError, match="fixed_lag_parameter_segment"):
        run_smoother(flight, SmootherMethod.FIXED_LAG, options)
    assert math.isinf(SmootherOptions().fixed_lag_parameter_segment)


def test_memory_bounded_by_the_window() -> None:
    # What a run holds beyond its outputs must not grow with the flight: keyframes leave the window
    # with their factors, linearization points and conditionals, and the outputs are compact rows.
    # Traced peak of the solver on a 2 s and a 4 s flight with a 0.3 s lag: measured 0.5 kB more per
    # extra keyframe (the output rows); with per-keyframe Values and covariance dicts it was 12 kB.
    import tracemalloc

    from fgloc.estimation.smoothing import api
    from fgloc.estimation.smoothing.sliding_window import run_sliding_window

    options = SmootherOptions(lag=0.3)
    options = replace(options, keyframe_stride=options.fixed_lag_stride, parameter_segment=options.fixed_lag_parameter_segment)
    peaks = []
    for duration in (2.0, 4.0):
        graph = api.build_graph(simulate(load_scenario("flight2"), seed=3, duration=duration).flight, options)
        initial = api.initial_states(graph)
        run_sliding_window(graph, initial)  # compiled kernels and caches loaded before tracing
        tracemalloc.start()
        try:
            start = tracemalloc.get_traced_memory()[0]
            run_sliding_window(graph, initial)
            peaks.append((len(graph), tracemalloc.get_traced_memory()[1] - start))
        finally:
            tracemalloc.stop()
    (n_short, short), (n_long, long) = peaks
    assert n_long > 1.8 * n_short
    per_keyframe = (long - short) / (n_long - n_short)
    assert per_keyframe < 2000, per_keyframe


def test_ring_growth_keeps_the_estimates(monkeypatch) -> None:
    # A 2.5 s lag holds ~75 keyframes, more than the conditionals' first ring capacity (64): the ring
    # grows mid-flight and its rows move. Started large enough never to grow, the run must give the
    # same numbers to the bit (the ring's layout is bookkeeping, not arithmetic).
    from fgloc.estimation.smoothing import sliding_window

    flight = simulate(load_scenario("flight2"), seed=20, duration=3.0).flight
    options = SmootherOptions(lag=2.5)
    capacities = []
    grow = sliding_window.SlidingWindow._grow
    monkeypatch.setattr(sliding_window.SlidingWindow, "_grow", lambda self, capacity: (capacities.append(capacity), grow(self, capacity))[1])
    grown = run_smoother(flight, SmootherMethod.FIXED_LAG, options)
    assert capacities == [64, 128]
    monkeypatch.setattr(sliding_window, "_RING", 512)
    roomy = run_smoother(flight, SmootherMethod.FIXED_LAG, options)
    assert capacities[2:] == [512]
    for a, b in ((grown.trajectory, roomy.trajectory), (grown.head, roomy.head)):
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.quaternion, b.quaternion)
        for name in a.std:
            np.testing.assert_array_equal(a.std[name], b.std[name])


def test_released_fix_records_keep_the_estimates() -> None:
    # run_smoother's fixed lag drops each keyframe's fix records once the window's arrays hold them
    # (~1.5 kB a fix carried to the end otherwise); the estimates are those of a run that keeps them.
    from fgloc.estimation.smoothing import api
    from fgloc.estimation.smoothing.sliding_window import run_sliding_window

    options = SmootherOptions(lag=0.5)
    options = replace(options, keyframe_stride=options.fixed_lag_stride, parameter_segment=options.fixed_lag_parameter_segment)
    graph = api.build_graph(simulate(load_scenario("flight2"), seed=3, duration=3.0).flight, options)
    initial = api.initial_states(graph)
    kept = run_sliding_window(graph, initial)
    assert sum(len(kf.positions) for kf in graph.keyframes) > 100
    released = run_sliding_window(graph, initial, release_fixes=True)
    assert sum(len(kf.positions) for kf in graph.keyframes) == 0
    np.testing.assert_array_equal(kept.trajectory.position, released.trajectory.position)
    np.testing.assert_array_equal(kept.head.position, released.head.position)
    for name in kept.trajectory.std:
        np.testing.assert_array_equal(kept.trajectory.std[name], released.trajectory.std[name])
