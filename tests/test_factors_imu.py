"""IMU preintegration (CombinedImuFactor) and random-walk factors: consistency and Jacobians."""

from __future__ import annotations

import gtsam
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from factor_checks import analytic_jacobians, numerical_jacobians, random_pose
from factors.imu import GRAVITY, combined_imu_factor, preintegrate, preintegration_params
from factors.random_walk import point_walk_factor, scalar_walk_factor, walk_sigma
from fgloc.base.flight import ImuNoise, ImuSeries
from fgloc.base.geometry import so3

NOISE = ImuNoise(
    gyro_noise_density=np.radians(0.3) / 60.0,
    gyro_bias_random_walk=1e-5,
    accel_noise_density=0.029 / 60.0,
    accel_bias_random_walk=1e-4,
    rate=200.0,
)


def _constant_motion_imu(omega: np.ndarray, accel_G: np.ndarray, R0: np.ndarray, duration: float, rate: float = 200.0) -> ImuSeries:
    """Exact IMU samples of a body rotating at constant body rate with constant world acceleration."""
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    g = np.array([0.0, 0.0, -GRAVITY])
    gyro = np.tile(omega, (len(t), 1))
    # Specific force a = R_LG (dv/dt - g) at each sample time (gtsam rotates by the start attitude).
    accel = np.array([(R0 @ so3.exp(omega * tk)).T @ (accel_G - g) for tk in t])
    return ImuSeries(t, gyro, accel)


def test_preintegration_reproduces_motion() -> None:
    omega = np.array([0.05, -0.02, 0.1])
    accel_G = np.array([0.3, -0.2, 0.1])
    R0 = so3.exp(np.array([0.1, 0.05, 1.0]))
    imu = _constant_motion_imu(omega, accel_G, R0, 2.0)
    params = preintegration_params(NOISE)
    pim = preintegrate(params, imu, 0.3, 1.3, gtsam.imuBias.ConstantBias())
    p0, v0 = np.array([1.0, 2.0, 3.0]), np.array([2.0, 0.0, -0.5])
    R_start = R0 @ so3.exp(omega * 0.3)
    state = pim.predict(gtsam.NavState(gtsam.Rot3(R_start), p0, v0), gtsam.imuBias.ConstantBias())
    T = 1.0
    np.testing.assert_allclose(state.attitude().matrix(), R_start @ so3.exp(omega * T), atol=1e-9)
    np.testing.assert_allclose(state.velocity(), v0 + accel_G * T, atol=1e-3)
    np.testing.assert_allclose(state.position(), p0 + v0 * T + 0.5 * accel_G * T * T, atol=1e-3)
    assert abs(pim.deltaTij() - 1.0) < 1e-12


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_combined_imu_jacobians_match_numerical(seed: int) -> None:
    rng = np.random.default_rng(seed)
    imu = ImuSeries(np.arange(0, 0.5, 0.005), rng.normal(0, 0.2, (100, 3)), rng.normal([0, 0, GRAVITY], 0.5, (100, 3)))
    pim = preintegrate(preintegration_params(NOISE), imu, 0.0, 0.3, gtsam.imuBias.ConstantBias(rng.normal(0, 0.01, 3), rng.normal(0, 0.001, 3)))
    values = gtsam.Values()
    keys = [10, 11, 20, 21, 30, 31]  # pose0, vel0, pose1, vel1, bias0, bias1
    pose0 = random_pose(rng)
    values.insert(keys[0], pose0)
    values.insert(keys[1], rng.normal(0, 2, 3))
    values.insert(keys[2], pose0.compose(gtsam.Pose3(gtsam.Rot3(so3.exp(rng.normal(0, 0.05, 3))), rng.normal(0, 0.5, 3))))
    values.insert(keys[3], rng.normal(0, 2, 3))
    values.insert(keys[4], gtsam.imuBias.ConstantBias(rng.normal(0, 0.01, 3), rng.normal(0, 0.001, 3)))
    values.insert(keys[5], gtsam.imuBias.ConstantBias(rng.normal(0, 0.01, 3), rng.normal(0, 0.001, 3)))
    factor = combined_imu_factor(*keys[:4], keys[4], keys[5], pim)
    analytic, numerical = analytic_jacobians(factor, values), numerical_jacobians(factor, values, step=1e-7)
    assert np.abs(analytic - numerical).max() < 1e-4 * max(1.0, np.abs(numerical).max())


def test_random_walk_factors() -> None:
    values = gtsam.Values()
    values.insert(1, 7.0)
    values.insert(2, 7.1)
    values.insert(3, np.array([0.1, 0.2, 0.3]))
    values.insert(4, np.array([0.1, 0.25, 0.3]))
    sigma = walk_sigma(0.01, 4.0)
    assert np.isclose(sigma, 0.02)
    length = scalar_walk_factor(1, 2, sigma)
    point = point_walk_factor(3, 4, sigma)
    assert np.isclose(length.error(values), 0.5 * (0.1 / 0.02) ** 2)
    assert np.isclose(point.error(values), 0.5 * (0.05 / 0.02) ** 2)
    for factor in (length, point):
        np.testing.assert_allclose(analytic_jacobians(factor, values), numerical_jacobians(factor, values), atol=1e-6)
    assert walk_sigma(0.0, 1.0) > 0.0
