"""Sensor models and the bird's kinematics: analytic rates, exact IMU increments, noise statistics."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.geometry import so3
from fgloc.sim.dynamics import bird_angular_velocity, bird_rotation
from fgloc.sim.sensors import GRAVITY, ImuSpec, gauss_markov, imu_increments, random_walk, simulate_imu

angles = st.floats(-np.pi, np.pi)


@settings(max_examples=60, deadline=None)
@given(angles, st.floats(0.0, 1.2), angles, st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2), st.floats(-3, 3))
def test_bird_angular_velocity_matches_finite_differences(azimuth, tilt, theta, wx, wy, wz, theta_dot):
    u = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)])
    u_dot = np.array([wx, wy, wz]) - u * (u @ np.array([wx, wy, wz]))  # tangent to the sphere
    eps = 1e-6

    def rotation(s):
        v = u + s * u_dot
        return bird_rotation((v / np.linalg.norm(v))[None], np.array([theta + s * theta_dot]))[0]

    numeric = so3.vee(rotation(0.0).T @ (rotation(eps) - rotation(-eps)) / (2 * eps))
    analytic = bird_angular_velocity(u[None], u_dot[None], np.array([theta]), np.array([theta_dot]))[0]
    assert np.allclose(analytic, numeric, atol=1e-5 * (1 + np.abs(numeric).max()))


def test_imu_increments_integrate_exactly():
    rng = np.random.default_rng(1)
    n, dt = 400, 0.005
    rates = np.cumsum(rng.standard_normal((n, 3)) * 0.05, axis=0)
    R = [np.eye(3)]
    for w in rates:
        R.append(R[-1] @ so3.exp(w * dt))
    R = np.array(R)
    v = np.cumsum(rng.standard_normal((n + 1, 3)) * 0.01, axis=0)
    gyro, accel = imu_increments(R, v, dt)
    R_k, v_k = R[0].copy(), v[0].copy()
    for k in range(n):
        v_k = v_k + (R_k @ accel[k] + GRAVITY) * dt
        R_k = R_k @ so3.exp(gyro[k] * dt)
    assert np.abs(R_k - R[-1]).max() < 1e-12
    assert np.abs(v_k - v[-1]).max() < 1e-12


def test_gauss_markov_statistics():
    rng = np.random.default_rng(2)
    x = gauss_markov(rng, 200_000, 0.01, 0.5, 2.0, dims=1)[:, 0]
    assert abs(x.std() - 0.5) < 0.05
    lag = 200  # one correlation time
    correlation = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert abs(correlation - np.exp(-1.0)) < 0.06


def test_random_walk_increments():
    rng = np.random.default_rng(3)
    walk = random_walk(rng, 100_001, 0.005, 2e-3, 0.0, dims=2)
    steps = np.diff(walk, axis=0)
    assert abs(steps.std() / (2e-3 * np.sqrt(0.005)) - 1.0) < 0.02


def test_imu_white_noise_matches_the_densities():
    spec = ImuSpec()
    rng = np.random.default_rng(4)
    n = 60_000
    zero = np.zeros((n, 3))
    imu = simulate_imu(rng, zero, zero, spec, perfect=False)
    dt = 1.0 / spec.rate
    gyro_white = imu.gyro - imu.gyro_bias
    accel_white = imu.accel - imu.accel_bias
    assert abs(gyro_white.std() / (spec.gyro_noise_density / np.sqrt(dt)) - 1.0) < 0.03
    assert abs(accel_white.std() / (spec.accel_noise_density / np.sqrt(dt)) - 1.0) < 0.03
    # ARW 0.3 deg/sqrt(h) and VRW 0.029 m/s/sqrt(h) in SI densities
    assert np.isclose(spec.gyro_noise_density, np.radians(0.3) / 60.0)
    assert np.isclose(spec.accel_noise_density, 0.029 / 60.0)
    # bias drift over bias_time is about the instability
    drift = np.abs(imu.gyro_bias[int(spec.bias_time / dt)] - imu.gyro_bias[0])
    assert np.all(drift < 5 * np.radians(spec.gyro_bias_instability_deg_h) / 3600.0)
    perfect = simulate_imu(rng, zero, zero, spec, perfect=True)
    assert not perfect.gyro.any() and not perfect.accel.any()
