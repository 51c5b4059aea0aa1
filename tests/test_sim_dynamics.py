"""Simulator truth consistency: IMU integration, rope constraint, attitude, determinism, paths."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgloc.base.geometry import so3
from fgloc.sim import simulate
from fgloc.sim.dynamics import bird_angular_velocity
from fgloc.sim.paths import build_path
from fgloc.sim.scenarios import load_scenario

GRAVITY = np.array([0.0, 0.0, -9.80665])


@pytest.fixture(scope="module")
def perfect_flight2():
    return simulate("flight2", duration=12.0, perfect=True, seed=5)


@pytest.fixture(scope="module")
def noisy_flight3():
    return simulate("flight3", duration=12.0, seed=7)


def _integrate(imu_t, gyro, accel, R0, v0, p0, steps):
    R, v, p = R0.copy(), v0.copy(), p0.copy()
    out_R, out_p = [R.copy()], [p.copy()]
    for k in range(steps):
        dt = imu_t[k + 1] - imu_t[k]
        a_world = R @ accel[k] + GRAVITY
        p = p + v * dt + 0.5 * a_world * dt * dt
        v = v + a_world * dt
        R = R @ so3.exp(gyro[k] * dt)
        out_R.append(R.copy())
        out_p.append(p.copy())
    return np.array(out_R), np.array(out_p), v


@pytest.mark.parametrize("start", [0.0, 1.5])
def test_noise_free_imu_reproduces_truth_over_10_s(perfect_flight2, start):
    flight = perfect_flight2.flight
    truth = flight.truth
    k0 = int(np.flatnonzero(np.isclose(truth.t, start))[0])
    steps = 2000  # 10 s at 200 Hz
    R_true = truth.rotations()
    R, p, v = _integrate(
        flight.imu.t[k0:], flight.imu.gyro[k0:], flight.imu.accel[k0:], R_true[k0], truth.velocity[k0], truth.position[k0], steps
    )
    position_error = np.linalg.norm(p - truth.position[k0 : k0 + steps + 1], axis=1).max()
    attitude_error = max(np.degrees(np.linalg.norm(so3.log(a.T @ b))) for a, b in zip(R, R_true[k0 : k0 + steps + 1]))
    velocity_error = np.linalg.norm(v - truth.velocity[k0 + steps])
    assert position_error < 0.01
    assert attitude_error < 0.01
    assert velocity_error < 1e-6
    # The bird really moves: the check is not trivially satisfied by a bird at rest.
    assert np.linalg.norm(truth.position[k0 + steps] - truth.position[k0]) > 5.0
    assert np.degrees(np.linalg.norm(flight.imu.gyro[k0 : k0 + steps], axis=1).max()) > 2.0


def test_gyro_samples_are_mean_rates_over_the_following_interval(perfect_flight2):
    """The sample at t_k equals the analytic body rate averaged over [t_k, t_k+1] (to the tiny coning
    term), and NOT the instantaneous rate at t_k (which lags by dt/2)."""
    sim = perfect_flight2
    state = sim.pendulum
    omega = bird_angular_velocity(state.u, state.u_dot, state.theta, state.theta_dot)
    imu = sim.flight.imu
    step = 5  # 1 kHz dynamics grid, 200 Hz IMU
    j0 = np.rint((imu.t - state.t[0]) / (state.t[1] - state.t[0])).astype(int)
    j0 = j0[j0 + step < len(state.t)]
    # Trapezoid over the six grid points of each interval.
    mean_rate = sum(omega[j0 + i] * w for i, w in enumerate([0.5, 1, 1, 1, 1, 0.5])) / step
    mean_error = np.abs(imu.gyro[: len(j0)] - mean_rate).max()
    instantaneous_error = np.abs(imu.gyro[: len(j0)] - omega[j0]).max()
    assert mean_error < 2e-4
    assert instantaneous_error > 5 * mean_error


def test_rope_length_is_kept_and_bird_hangs_along_rope(perfect_flight2):
    world = perfect_flight2.world
    t = world.bird.t[::50]
    p_A, p_top = world.rope_segments(t)
    R_GL, p_L = world.bird_poses(t)
    lengths = np.linalg.norm(p_L - p_A, axis=1)
    assert np.abs(lengths - world.rope_length).max() < 1e-6
    rope_up = (p_A - p_L) / lengths[:, None]
    assert np.abs(np.sum(rope_up * R_GL[:, :, 2], axis=1) - 1.0).max() < 1e-9
    truth = perfect_flight2.flight.truth
    assert np.allclose(truth.columns["rope_length"], world.rope_length)


def test_truth_columns_and_hidden_effects(noisy_flight3):
    sim = noisy_flight3
    truth = sim.flight.truth
    names = ["rope_length", "dt_x", "dt_y", "dt_z", "tf1_x", "tf1_y", "tf1_z", "tf2_x", "tf2_y", "tf2_z"]
    names += ["bg_x", "bg_y", "bg_z", "ba_x", "ba_y", "ba_z", "swing"]
    for name in names:
        assert name in truth.columns, name
    config, world = sim.flight.config, sim.world
    dt_true = -config.extrinsics.R_BC.T @ (world.p_BC - config.extrinsics.p_BC)
    assert np.allclose([truth.columns[f"dt_{a}"][0] for a in "xyz"], dt_true)
    # The hidden errors are draws from the priors flight.yaml states (their distribution over seeds:
    # tests/test_flight_priors.py): present, and within four sigma.
    priors = config.priors
    assert 0.0 < np.linalg.norm(dt_true) < 4.0 * np.sqrt(3.0) * priors.lever_arm
    assert 0.0 < abs(world.rope_length - config.rope.length) < 4.0 * priors.rope_length
    assert 0.001 < abs(world.time_offset) < 0.01
    for marker in config.markers:
        offset = np.linalg.norm(marker.t_LF - world.t_LF[marker.id])
        assert 0.0 < offset < 4.0 * np.sqrt(3.0) * priors.marker_position
        assert np.allclose([truth.columns[f"tf{marker.id}_{a}"][0] for a in "xyz"], world.t_LF[marker.id])
    # Biases drift (random walk) at a plausible level.
    bg = np.column_stack([truth.columns[f"bg_{a}"] for a in "xyz"])
    assert np.degrees(np.abs(bg).max()) * 3600 < 60.0
    assert np.ptp(bg, axis=0).max() > 0.0


def test_perfect_flight_has_no_hidden_effects(perfect_flight2):
    sim = perfect_flight2
    config, world = sim.flight.config, sim.world
    assert world.time_offset == 0.0
    assert np.allclose(world.p_BC, config.extrinsics.p_BC)
    assert world.rope_length == config.rope.length
    truth = sim.flight.truth
    assert all(np.all(truth.columns[f"b{s}_{a}"] == 0.0) for s in "ga" for a in "xyz")
    R_ahrs = sim.flight.ahrs.rotations()
    R_true = Rotation.from_quat(so3.wxyz_to_xyzw(truth.quaternion[::2])).as_matrix()
    assert np.abs(R_ahrs - R_true).max() < 1e-9
    assert config.metadata["perfect"] is True
    # Perfect conics are the exact ones (visibility rules still apply, no random misses).
    conics, exact = sim.flight.conics, sim.truth_conics
    assert len(conics) == len(exact) > 0
    assert np.array_equal(conics.coefficients, exact.coefficients)


def test_noise_levels_are_plausible(noisy_flight3):
    sim = noisy_flight3
    flight, world = sim.flight, sim.world
    R_true, p_true = world.uav.interpolate(flight.master.t)
    position_error = flight.master.position - p_true
    assert 0.002 < np.sqrt(np.mean(position_error**2)) < 0.04
    R_err = np.einsum("nji,njk->nik", R_true, flight.master.rotations())
    angle = np.degrees(np.linalg.norm(Rotation.from_matrix(R_err).as_rotvec(), axis=1))
    assert 0.001 < np.median(angle) < 0.2
    R_bird = flight.truth.rotations()[::2]
    R_err = np.einsum("nji,njk->nik", R_bird, flight.ahrs.rotations())
    angle = np.degrees(np.linalg.norm(Rotation.from_matrix(R_err).as_rotvec(), axis=1))
    assert 0.05 < np.median(angle) < 3.0


def test_determinism_by_seed():
    fractions = []
    a = simulate("flight1", duration=3.0, seed=11, progress=fractions.append)
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert np.all(np.diff(fractions) >= 0.0) and len(fractions) > 10
    b = simulate("flight1", duration=3.0, seed=11)
    c = simulate("flight1", duration=3.0, seed=12)
    assert np.array_equal(a.flight.imu.gyro, b.flight.imu.gyro)
    assert np.array_equal(a.flight.conics.coefficients, b.flight.conics.coefficients)
    assert np.array_equal(a.flight.truth.position, b.flight.truth.position)
    assert not np.array_equal(a.flight.imu.gyro, c.flight.imu.gyro)
    assert a.flight.config.metadata["seed"] == 11


@pytest.mark.parametrize(
    "name, speed_range, max_bank_deg",
    [("flight1", (3.0, 6.0), 25.0), ("flight2", (3.0, 6.5), 25.0), ("flight3", (8.0, 10.5), 27.0)],
)
def test_paths_follow_the_paper_flights(name, speed_range, max_bank_deg):
    scenario = load_scenario(name)
    path = build_path(scenario.path, scenario.duration, np.random.default_rng(0), np.zeros(3))
    t = np.arange(scenario.path.hover + 5.0, scenario.duration, 0.05)
    speed = np.linalg.norm(path.position(t, 1), axis=1)
    bank = np.degrees(path.bank_angles(t))
    assert speed_range[0] <= speed.max() <= speed_range[1]
    assert bank.max() <= max_bank_deg
    if name == "flight3":
        assert bank.max() > 15.0
    # Attitude follows acceleration: the body z axis is the thrust direction.
    R = path.rotation(t)
    assert np.allclose(R[:, :, 2], path.thrust_direction(t))
    # Derivatives are exact: the spline's velocity matches finite differences of its position.
    fd = (path.position(t + 1e-5) - path.position(t - 1e-5)) / 2e-5
    assert np.abs(fd - path.position(t, 1)).max() < 1e-5
