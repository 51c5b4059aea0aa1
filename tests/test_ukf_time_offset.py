"""The UKF's camera time-offset state (``FilterOptions.time_offset_state``): the fix model at an
offset ``tau`` (exact for the bird, first order for the camera), its reduction to the paper's fix
at ``tau = 0``, the state's layout and random walk, and on a short simulated flight the offset
found to within its reported sigma while the paper's state (option off) has no such column."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fgloc.estimation.measurements.fiducial import ukf_fix, ukf_fix_at_offset
from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter
from fgloc.estimation.ukf.core import SigmaBatch
from fgloc.estimation.ukf.slung_load import GRAVITY, ProcessNoise, StateLayout, process
from fgloc.sim import simulate

EXCITED = Path(__file__).resolve().parents[1] / "benchmarks" / "flight3_excited.yaml"

vectors = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)


def _geometry(rng: np.random.Generator):
    R = Rotation.random(4, random_state=rng).as_matrix()
    p, v, dt = rng.normal(0, 3, (4, 3)), rng.normal(0, 2, (4, 3)), rng.normal(0, 0.02, (4, 3))
    tf = rng.normal(0, 0.3, (4, 3))
    R_CG = Rotation.random(random_state=rng).as_matrix()
    return R, p, v, dt, tf, R_CG, rng.normal(0, 0.2, 3), rng.normal(0, 3, 3)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), delta=st.floats(-0.008, 0.008), gyro=vectors, omega=vectors, v_B=vectors)
def test_at_zero_offset_it_is_the_papers_fix(seed, delta, gyro, omega, v_B):
    R, p, v, dt, tf, R_CG, t_CB, p_B = _geometry(np.random.default_rng(seed))
    acc = R @ np.array([0.1, -0.2, 9.8]) + GRAVITY
    E = Rotation.from_rotvec(gyro * delta).as_matrix()
    expected = ukf_fix(R, p, v, dt, tf, delta, E, acc, R_CG, t_CB, p_B)
    got = ukf_fix_at_offset(R, p, v, dt, tf, np.zeros(4), delta, gyro, acc, R_CG, t_CB, p_B, omega, v_B)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), gyro=vectors, omega=vectors, v_B=vectors)
def test_the_offset_moves_the_fix_as_the_exposure_time_does(seed, gyro, omega, v_B):
    """Against the exact geometry at ``t + tau``: the camera turning at ``omega`` (in C) and its body
    moving at ``v_B`` (the lever arm ``t_CB`` fixed in C), the bird carried with the IMU. The error
    is second order in tau (quarters when tau halves)."""
    R, p, v, dt, tf, R_CG, t_CB, p_B = _geometry(np.random.default_rng(seed))
    acc = R @ np.array([0.3, 0.1, 9.7]) + GRAVITY

    def exact(tau: float) -> np.ndarray:
        R_CG_t = Rotation.from_rotvec(-omega * tau).as_matrix() @ R_CG  # dR_CG/dt = -[omega]x R_CG
        R_i = R @ Rotation.from_rotvec(gyro * tau).as_matrix()
        p_F = p + v * tau + 0.5 * tau * tau * acc + (R_i @ tf[:, :, None])[:, :, 0]
        p_C = p_B + v_B * tau - R_CG_t.T @ t_CB  # camera centre from the moving body
        return (p_F - p_C) @ R_CG_t.T + dt

    errors = []
    for tau in (4e-3, 2e-3):
        got = ukf_fix_at_offset(R, p, v, dt, tf, np.full(4, tau), 0.0, gyro, acc, R_CG, t_CB, p_B, omega, v_B)
        errors.append(np.max(np.abs(got - exact(tau))))
        assert errors[-1] <= 0.05 * np.max(np.abs(exact(tau) - exact(0.0)))  # the first-order move is modelled
    assert errors[1] <= 0.3 * errors[0] + 1e-13  # second order: 1/4 ideally


def test_layout_and_random_walk_of_the_offset():
    layout = StateLayout((1, 2), imu_bias=True, clock=True)
    assert layout.tau == 10 + 6 + 6 and layout.space.n_vec == layout.tau + 1 and layout.noise_dim == 13 + 6 + 6 + 1
    noise = ProcessNoise(gyro=1e-3, accel=1e-2, rope=1e-4, dt=1e-4, tf=1e-4, clock=1e-5)
    variances = noise.variances(layout, 0.5)
    assert variances[-1] == pytest.approx(1e-10 * 0.5)
    # The process moves tau by its noise only.
    n = 3
    points = SigmaBatch(np.tile(np.eye(3), (n, 1, 1, 1)), np.zeros((n, layout.space.n_vec)))
    kick = np.zeros((n, layout.noise_dim))
    kick[:, -1] = [0.0, 1e-4, -2e-4]
    moved = process(points, kick, layout, np.eye(3), np.zeros(3), np.zeros(3), 0.5)
    np.testing.assert_allclose(moved.vector[:, layout.tau], [0.0, 1e-4, -2e-4])


@pytest.fixture(scope="module")
def simulation():
    return simulate(str(EXCITED), seed=2, duration=10.0)


def test_the_filter_finds_the_flights_time_offset(simulation):
    flight = simulation.flight
    estimate = run_filter(flight, FilterMethod.UKF).trajectory
    tau, sigma = estimate.columns["time_offset"][-1], estimate.std["time_offset"][-1]
    assert sigma < 1e-3 < abs(simulation.hidden.time_offset)  # the offset (2-6 ms) is resolved
    assert abs(tau - simulation.hidden.time_offset) < 4.0 * sigma
    paper = run_filter(flight, FilterMethod.UKF, FilterOptions(time_offset_state=False)).trajectory
    assert "time_offset" not in paper.columns
