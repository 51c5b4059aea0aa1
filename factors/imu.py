"""IMU preintegration between keyframes with bias states (gtsam CombinedImuFactor).

Noise densities come from flight.yaml's ``imu`` section (continuous time, as gtsam expects them);
gravity is ``-9.80665 z`` of ENU (``MakeSharedU``), which matches docs/design.md's specific-force model
``a = R_LG (dv/dt - g)``.
"""

from __future__ import annotations

import gtsam
import numpy as np

from fgloc.base.flight import ImuNoise, ImuSeries

GRAVITY = 9.80665


def preintegration_params(noise: ImuNoise, integration_sigma: float = 1e-4) -> gtsam.PreintegrationCombinedParams:
    """Combined preintegration parameters from the IMU noise densities; ``integration_sigma``
    (m/s/sqrt(Hz)-like, tiny) only keeps the position block of the covariance invertible."""
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(GRAVITY)
    I3 = np.eye(3)
    params.setGyroscopeCovariance(noise.gyro_noise_density**2 * I3)
    params.setAccelerometerCovariance(noise.accel_noise_density**2 * I3)
    params.setIntegrationCovariance(integration_sigma**2 * I3)
    # A zero random walk would make consecutive bias states infinitely tied (singular covariance).
    params.setBiasOmegaCovariance(max(noise.gyro_bias_random_walk, 1e-12) ** 2 * I3)
    params.setBiasAccCovariance(max(noise.accel_bias_random_walk, 1e-12) ** 2 * I3)
    return params


def preintegrate(
    params: gtsam.PreintegrationCombinedParams,
    imu: ImuSeries,
    t0: float,
    t1: float,
    bias: gtsam.imuBias.ConstantBias,
    start_index: int | None = None,
) -> gtsam.PreintegratedCombinedMeasurements:
    """Preintegrate the IMU from ``t0`` to ``t1`` (s) at ``bias``; a sample held over each interval
    (zero-order hold), the partial intervals at both ends included so keyframes need not fall on
    IMU samples. ``start_index`` (the first sample index with ``t >= t0``) skips a search."""
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    t = imu.t
    i = int(np.searchsorted(t, t0, side="right")) - 1 if start_index is None else start_index - 1
    i = max(i, 0)
    current = t0
    while current < t1 - 1e-12:
        following = t[i + 1] if i + 1 < len(t) else np.inf
        step_end = min(following, t1)
        if step_end > current:
            pim.integrateMeasurement(imu.accel[i], imu.gyro[i], step_end - current)
        current = step_end
        i += 1
        if i >= len(t):
            break
    return pim


def combined_imu_factor(
    pose0: int, velocity0: int, pose1: int, velocity1: int, bias0: int, bias1: int, pim: gtsam.PreintegratedCombinedMeasurements
) -> gtsam.CombinedImuFactor:
    """gtsam's CombinedImuFactor between two keyframes (pose, velocity, bias at each end)."""
    return gtsam.CombinedImuFactor(pose0, velocity0, pose1, velocity1, bias0, bias1, pim)
