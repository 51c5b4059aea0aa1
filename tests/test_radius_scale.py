"""The per-marker radius-scale Gauss-Markov state (issue 13): the fiducial factor with its seventh key
and the scalar Gauss-Markov factor against numerical Jacobians, the vectorized batch against the
CustomFactors, the UKF's frame model and process, and short end-to-end runs."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from factor_checks import analytic_jacobians, assert_batch_matches_custom_factors, numerical_jacobians, random_pose, random_rotation
from factors.common import gaussian
from factors.exposure import Exposure
from factors.fiducial import fiducial_position_factor
from factors.gauss_markov import gauss_markov_parameters, scalar_gauss_markov_factor
from fgloc.base.errors import EstimationError
from fgloc.base.geometry import so3
from fgloc.estimation.measurements import PRIORS
from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, build_graph, initial_values, run_smoother
from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter
from fgloc.estimation.ukf.core import SigmaBatch
from fgloc.estimation.ukf.slung_load import ProcessNoise, StateLayout, frame_model, process
from fgloc.sim import load_scenario, simulate

X, F, D, V, T, E, S = 1, 2, 3, 5, 6, 7, 8
seeds = st.integers(0, 2**32 - 1)


def _values(rng: np.random.Generator, scale: float) -> gtsam.Values:
    values = gtsam.Values()
    values.insert(X, random_pose(rng))
    values.insert(F, rng.normal(0.0, 0.3, 3))
    values.insert(D, rng.normal(0.0, 0.05, 3))
    values.insert(V, rng.normal(0.0, 3.0, 3))
    values.insert(T, float(rng.uniform(-0.01, 0.01)))
    values.insert(E, rng.normal(0.0, 0.02, 3))
    values.insert(S, scale)
    return values


def _exposure(rng: np.random.Generator) -> Exposure:
    return Exposure(random_rotation(rng), rng.normal(0, 10, 3), float(rng.uniform(-0.02, 0.02)), so3.exp(rng.normal(0.0, 0.01, 3)),
                    so3.hat(rng.normal(0, 0.5, 3)) @ random_rotation(rng), rng.normal(0, 5, 3), rng.normal(0.0, 1.0, 3))


@settings(max_examples=25, deadline=None)
@given(seeds, st.floats(-0.05, 0.05))
def test_scaled_fiducial_jacobians_match_numerical(seed: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    values = _values(rng, scale)
    factor = fiducial_position_factor((X, V, F, D, T, E, S), rng.normal(0, 5, 3), _exposure(rng), gaussian(np.diag(rng.uniform(0.01, 0.1, 3) ** 2)))
    np.testing.assert_allclose(analytic_jacobians(factor, values), numerical_jacobians(factor, values), atol=1e-5, rtol=1e-6)


def test_scaled_fiducial_predicts_one_plus_s_times_the_unscaled() -> None:
    rng = np.random.default_rng(7)
    values = _values(rng, 0.004)
    measured, exposure, noise = rng.normal(0, 5, 3), _exposure(rng), gaussian(np.eye(3) * 1e-4)
    plain = fiducial_position_factor((X, V, F, D, T, E), measured, exposure, noise).unwhitenedError(values) + measured
    scaled = fiducial_position_factor((X, V, F, D, T, E, S), measured, exposure, noise).unwhitenedError(values) + measured
    np.testing.assert_allclose(scaled, 1.004 * plain, rtol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seeds, st.floats(0.01, 5.0), st.floats(0.001, 0.2))
def test_scalar_gauss_markov_factor(seed: int, tau: float, interval: float) -> None:
    rng = np.random.default_rng(seed)
    values = gtsam.Values()
    values.insert(1, float(rng.normal(0.0, 1e-3)))
    values.insert(2, float(rng.normal(0.0, 1e-3)))
    factor = scalar_gauss_markov_factor(1, 2, 6e-4, tau, interval)
    phi, sigma_w = gauss_markov_parameters(6e-4, tau, interval)
    assert np.isclose(factor.unwhitenedError(values)[0], values.atDouble(2) - phi * values.atDouble(1), rtol=1e-12)
    assert np.isclose(factor.whitenedError(values)[0], factor.unwhitenedError(values)[0] / sigma_w, rtol=1e-9)
    np.testing.assert_allclose(analytic_jacobians(factor, values), numerical_jacobians(factor, values, step=1e-8), rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def flight():
    return simulate(load_scenario("flight2"), seed=101, duration=2.0).flight


def test_vectorized_batch_matches_custom_factors_with_scales(flight) -> None:
    graph = build_graph(flight, SmootherOptions(radius_scale_state=True))
    values = initial_values(graph)
    rng = np.random.default_rng(5)
    for k in range(len(graph)):
        for m in graph.keys.marker_ids:
            values.update(graph.keys.scale(k, m), float(rng.normal(0.0, 2e-3)))
    problem = assert_batch_matches_custom_factors(graph, values)
    # The scales are in the graph: one per marker and keyframe, each in one Gauss-Markov link per step.
    scale_keys = {graph.keys.scale(k, m) for k in range(len(graph)) for m in graph.keys.marker_ids}
    assert scale_keys <= set(problem.layout.dims)


def _frame_inputs(rng: np.random.Generator, layout: StateLayout, n_fix: int):
    S = 5
    rotations = np.array([random_rotation(rng) for _ in range(S)])[:, None]
    x = rng.normal(0.0, 0.1, (S, layout.space.n_vec))
    x[:, 0:3] += np.array([0.0, 0.0, -7.0])
    x[:, 6] = 7.0
    slots = rng.integers(0, len(layout.marker_ids), n_fix)
    delta = rng.uniform(-0.007, 0.007, n_fix)
    E = np.array([so3.exp(rng.normal(0.0, 0.01, 3)) for _ in range(n_fix)])
    R_CG = np.array([random_rotation(rng) for _ in range(n_fix)])
    return (SigmaBatch(rotations, x), np.zeros((S, 3 * n_fix + 1)), slots, delta, E, rng.normal(0, 1, 3), R_CG,
            rng.normal(0, 0.1, 3), rng.normal(0, 1, (n_fix, 3)), rng.normal(0, 1, 3))


def test_ukf_frame_model_scales_each_fix_by_its_marker() -> None:
    rng = np.random.default_rng(11)
    layout = StateLayout((1, 2), radius_scale=True)
    points, noise, slots, delta, E, accel, R_CG, t_CB, p_B, p_A = _frame_inputs(rng, layout, 3)
    points.vector[:, layout.scale_start:] = 0.0
    plain = frame_model(points, noise, slots, delta, E, accel, R_CG, t_CB, p_B, p_A)
    at_zero = frame_model(points, noise, slots, delta, E, accel, R_CG, t_CB, p_B, p_A, scale=layout.scale_start)
    np.testing.assert_array_equal(plain, at_zero)
    points.vector[:, layout.scale_start:] = rng.normal(0.0, 0.01, (len(points.vector), 2))
    scaled = frame_model(points, noise, slots, delta, E, accel, R_CG, t_CB, p_B, p_A, scale=layout.scale_start)
    plain = frame_model(points, noise, slots, delta, E, accel, R_CG, t_CB, p_B, p_A)
    for f, slot in enumerate(slots):
        grow = 1.0 + points.vector[:, layout.scale_start + slot]
        np.testing.assert_allclose(scaled[:, 3 * f : 3 * f + 3], grow[:, None] * plain[:, 3 * f : 3 * f + 3], rtol=1e-13)
    np.testing.assert_array_equal(scaled[:, -1], plain[:, -1])  # the rope does not see the rings


def test_ukf_process_decays_the_scales_and_keeps_them_stationary() -> None:
    rng = np.random.default_rng(2)
    layout = StateLayout((1, 2, 3), clock=True, radius_scale=True)
    noise_model = ProcessNoise(1e-4, 1e-3, 0.0, 0.0, 0.0, clock=1e-5, scale_sigma=6e-4, scale_time=0.8)
    T = 1 / 30
    phi = noise_model.scale_decay(T)
    variances = noise_model.variances(layout, T)
    assert len(variances) == layout.noise_dim == 3 + layout.space.n_vec
    np.testing.assert_allclose(variances[-3:], 6e-4**2 * (1 - phi**2))
    # The stationary variance is kept: phi^2 sigma^2 + sigma^2 (1 - phi^2) = sigma^2.
    assert np.isclose(phi**2 * 6e-4**2 + variances[-1], 6e-4**2)
    x = rng.normal(0.0, 0.01, (4, layout.space.n_vec))
    w = np.zeros((4, layout.noise_dim))
    w[:, -3:] = rng.normal(0.0, 1e-4, (4, 3))
    moved = process(SigmaBatch(np.tile(np.eye(3), (4, 1, 1, 1)), x), w, layout, np.eye(3), np.zeros(3), np.zeros(3), T, phi)
    np.testing.assert_allclose(moved.vector[:, -3:], phi * x[:, -3:] + w[:, -3:], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(moved.vector[:, layout.tau], x[:, layout.tau])  # tau still walks (its noise is 0 here)


def test_estimators_with_the_state_on_conic_level_fixes() -> None:
    """On the simulator's own (white) fixes there is no shared scale error: the state stays within
    its prior and the estimate within a few percent of the run without it, in the UKF and the batch."""
    run = simulate(load_scenario("flight2"), seed=31, duration=8.0)
    flight, truth = run.flight, run.flight.truth
    from evaluation.metrics import rmse

    for estimate in (lambda on: run_filter(flight, FilterMethod.UKF, FilterOptions(radius_scale_state=on)).trajectory,
                     lambda on: run_smoother(flight, SmootherMethod.BATCH, SmootherOptions(radius_scale_state=on)).trajectory):
        without, with_state = estimate(False), estimate(True)
        for m in flight.config.marker_ids:
            s, sigma = with_state.columns[f"radius_scale{m}"], with_state.std[f"radius_scale{m}"]
            assert np.all(np.isfinite(s)) and np.all(sigma <= PRIORS.radius_scale_sigma * 1.001)
            assert np.max(np.abs(s) / sigma) < 4.0
        a = np.linalg.norm(rmse(without, truth, t_min=2.0))
        b = np.linalg.norm(rmse(with_state, truth, t_min=2.0))
        assert b < 1.1 * a


def test_sliding_window_refuses_the_state(flight) -> None:
    with pytest.raises(EstimationError, match="radius_scale_state"):
        run_smoother(flight, SmootherMethod.FIXED_LAG, SmootherOptions(radius_scale_state=True))


def test_default_carries_the_state_for_conics_measured_in_images(flight) -> None:
    from dataclasses import replace as swap

    from fgloc.estimation.measurements.fiducial import radius_scale_wanted

    assert not radius_scale_wanted(flight.conics, None)  # the conic simulator's: white fixes
    assert radius_scale_wanted(flight.conics, True)
    measured = swap(flight.conics, source=np.where(flight.conics.source == "sim", "track", flight.conics.source))
    assert radius_scale_wanted(measured, None) and not radius_scale_wanted(measured, False)
    assert radius_scale_wanted(swap(flight.conics, source=None), None)  # unknown source: as measured
    assert build_graph(flight, SmootherOptions()).keys.radius_scale is False
    assert build_graph(swap(flight, conics=measured), SmootherOptions()).keys.radius_scale is True
