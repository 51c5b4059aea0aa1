"""Manifold UKF vs the additive-quaternion baseline under large attitude uncertainty (degraded AHRS),
and the initial-attitude options the comparison uses (benchmarks/manifold_vs_vector.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evaluation import metrics
from fgloc.estimation.measurements import MeasurementOptions
from fgloc.base.geometry import so3
from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter
from fgloc.estimation.ukf.initialization import initial_state
from fgloc.estimation.ukf.schedule import prepare
from fgloc.estimation.ukf.slung_load import StateLayout

DEGRADED = Path(__file__).resolve().parents[1] / "benchmarks" / "flight3_degraded_ahrs.yaml"


@pytest.fixture(scope="module")
def degraded_flight():
    from fgloc.sim import load_scenario, simulate

    return simulate(load_scenario(DEGRADED), seed=3, duration=20.0).flight


def test_degraded_scenario_reaches_the_filter(degraded_flight):
    # The filter must be told the degraded sigmas (it reads them from flight.yaml's ahrs section).
    assert np.degrees(degraded_flight.config.ahrs.heading_sigma) == pytest.approx(15.0)
    assert np.degrees(degraded_flight.config.ahrs.roll_pitch_sigma) == pytest.approx(2.5)


def test_both_methods_survive_a_degraded_ahrs(degraded_flight):
    # Which of the two wins under large attitude uncertainty depends on the seed (seed 4 of this 20 s
    # flight: 4.4 deg manifold vs 2.5 deg baseline; benchmarks/manifold_vs_vector.py has the table
    # over seeds), so the test asserts what holds for every seed: both stay finite and neither
    # diverges, on identical fixes (the paper's front-end).
    options = FilterOptions(measurements=MeasurementOptions())
    for method in (FilterMethod.UKF, FilterMethod.UKF_VECTOR):
        result = run_filter(degraded_flight, method, options)
        assert np.all(np.isfinite(result.trajectory.position)), method
        t_min = float(result.trajectory.t[0]) + 5.0
        assert metrics.rmse_3d(result.trajectory, degraded_flight.truth, t_min=t_min) < 0.5, method
        assert float(np.max(metrics.rotation_error_deg(result.trajectory, degraded_flight.truth, t_min=t_min))) < 20.0


def test_manifold_and_vector_agree_on_default_sensors():
    # With an AHRS-quality attitude the concentrated Gaussian is nearly flat, so the two
    # parametrizations must give the same estimate (measured: to 0.1 mm on flight3, 180 s).
    from fgloc.sim import load_scenario, simulate

    flight = simulate(load_scenario("flight3"), seed=5, duration=12.0).flight
    # The same (paper's) state for both: the vector baseline has no time-offset state.
    manifold = run_filter(flight, FilterMethod.UKF, FilterOptions(time_offset_state=False)).trajectory
    vector = run_filter(flight, FilterMethod.UKF_VECTOR, FilterOptions()).trajectory
    np.testing.assert_allclose(manifold.t, vector.t)
    difference = np.linalg.norm(manifold.position - vector.position, axis=1)
    assert float(np.sqrt(np.mean(difference**2))) < 2e-3, float(np.sqrt(np.mean(difference**2)))


def test_initial_attitude_options(degraded_flight):
    options = FilterOptions()
    _, schedule = prepare(degraded_flight, options)
    layout = StateLayout(degraded_flight.config.marker_ids)
    mean0, P0 = initial_state(degraded_flight, schedule, layout, options)
    error = (0.1, -0.2, 0.3)
    perturbed = FilterOptions(initial_attitude_error=error, initial_attitude_sigma=0.5)
    mean1, P1 = initial_state(degraded_flight, schedule, layout, perturbed)
    # The error is a rotation about G's axes applied to the AHRS attitude.
    np.testing.assert_allclose(mean1.rotations[0], so3.exp(np.array([error]))[0] @ mean0.rotations[0], atol=1e-12)
    np.testing.assert_allclose(P1[:3, :3], 0.25 * np.eye(3), atol=1e-15)
    # The defaults leave the prior as it was: the AHRS attitude and its flight.yaml covariance.
    np.testing.assert_array_equal(FilterOptions().initial_attitude_error, (0.0, 0.0, 0.0))
    assert FilterOptions().initial_attitude_sigma is None
    sigma = np.sqrt(np.linalg.eigvalsh(P0[:3, :3]))
    np.testing.assert_allclose(sigma, np.sort([degraded_flight.config.ahrs.roll_pitch_sigma] * 2
                                              + [degraded_flight.config.ahrs.heading_sigma]), rtol=1e-9)


def test_vector_baseline_sign_flip_carries_the_covariance():
    # q and -q are one rotation; the flip to qw >= 0 is x -> D x with D = diag(-I4, I), so the
    # covariance must become D P D (regression: the mean alone was flipped, inverting every
    # attitude cross-covariance whenever the heading crossed 180 deg).
    from fgloc.estimation.ukf.vector_baseline import _normalized

    rng = np.random.default_rng(4)
    A = rng.normal(size=(7, 7))
    P = A @ A.T
    x = np.concatenate([[-0.1, 0.2, -0.3, 0.9], rng.normal(size=3)])
    x_new, P_new = _normalized(x, P)
    D = np.diag([-1.0] * 4 + [1.0] * 3)
    np.testing.assert_allclose(x_new[:4], -x[:4] / np.linalg.norm(x[:4]))
    np.testing.assert_allclose(x_new[4:], x[4:])
    np.testing.assert_allclose(P_new, D @ P @ D)
    kept, P_kept = _normalized(-x, P)  # qw already >= 0: nothing but the normalization
    np.testing.assert_allclose(kept[:4], -x[:4] / np.linalg.norm(x[:4]))
    np.testing.assert_allclose(P_kept, P)


def test_no_heading_scenario_is_flight3_without_an_ahrs_heading():
    # benchmarks/flight3_no_heading_ahrs.yaml: flight3 with the AHRS heading an unknown offset of
    # 90 deg sigma (slow drift); tilt and everything else as flight3.
    from fgloc.sim import load_scenario

    base = load_scenario("flight3")
    no_heading = load_scenario(DEGRADED.parent / "flight3_no_heading_ahrs.yaml")
    assert no_heading.ahrs.heading_deg == 90.0 and no_heading.ahrs.heading_tau == 3600.0
    assert no_heading.ahrs.roll_pitch_deg == base.ahrs.roll_pitch_deg
    assert no_heading.imu == base.imu and no_heading.markers == base.markers and no_heading.duration == base.duration
