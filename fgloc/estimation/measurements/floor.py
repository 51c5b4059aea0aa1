"""Self-calibration of the white noise the vision fixes' covariances do not describe.

The fixes' covariances (fgloc.estimation.measurements) propagate edge-point noise only; the UAV's solution
adds its own jitter (and the pose formula its model error), which the graph sees as fixes that
disagree with the IMU at 30 Hz. Left out, the fixes are over-trusted by factors of several and the
smoother bends the trajectory to follow them.

The floor is measured without any state estimate: for three consecutive fixes of a marker the
second divided difference of its position in G is its acceleration, which the bird's IMU knows
(``R_GL f + g``, AHRS attitude, biases negligible at this scale); the difference of the two is noise,
``sum_j w_j^2 (Sigma_fix,j + Sigma_floor)`` in covariance (``w_j`` the difference weights). Per
camera axis, the floor variance is the one that brings the median of the normalized squared
residuals to the chi-square(1) median: robust to outliers, no tuning constant.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation, Slerp

from fgloc.base.flight import Flight
from fgloc.base.geometry.so3 import wxyz_to_xyzw
from fgloc.estimation.measurements.arrays import chi_square_quantile
from fgloc.estimation.measurements.fixes import FiducialFix

GRAVITY = np.array([0.0, 0.0, -9.80665])
_CHI2_1_MEDIAN = chi_square_quantile(0.5, 1)
_MIN_TRIPLES = 30


def vision_noise_floor(flight: Flight, fixes: list[FiducialFix], R_CG: np.ndarray, p_C: np.ndarray) -> np.ndarray:
    """One-sigma (m) per camera axis of the white noise missing from the fixes' covariances.

    ``R_CG``/``p_C`` are the camera poses at the fixes' exposure times. Returns zeros when the flight
    has too few consecutive fixes to tell."""
    if len(fixes) < _MIN_TRIPLES:
        return np.zeros(3)
    t = np.array([f.t for f in fixes])
    p_G = p_C + np.einsum("nji,nj->ni", R_CG, np.array([f.position_C for f in fixes]))
    accel = _imu_acceleration(flight, t)
    period = 1.0 / flight.config.camera.fps
    covariance = np.array([f.covariance_C for f in fixes])
    markers = np.array([f.marker for f in fixes])
    z, s, wsum = [], [], []
    for marker in np.unique(markers):  # every marker's consecutive triples at once
        index = np.flatnonzero(markers == marker)
        a, b, c = index[:-2], index[1:-1], index[2:]
        h1, h2 = t[b] - t[a], t[c] - t[b]
        # a dropped frame in between: the difference would mix in real motion
        keep = (0.2 * period < h1) & (h1 < 1.6 * period) & (0.2 * period < h2) & (h2 < 1.6 * period)
        a, b, c, h1, h2 = a[keep], b[keep], c[keep], h1[keep], h2[keep]
        w = np.column_stack([2.0 / (h1 * (h1 + h2)), -2.0 / (h1 * h2), 2.0 / (h2 * (h1 + h2))])
        residual = w[:, 0:1] * p_G[a] + w[:, 1:2] * p_G[b] + w[:, 2:3] * p_G[c] - accel[b]
        R = R_CG[b]
        z.append(np.einsum("nij,nj->ni", R, residual))
        # each fix's covariance turned into the middle frame's camera axes: diag(T C T^T), T = R_b R_i^T
        variance = np.zeros((len(b), 3))
        for j, i in enumerate((a, b, c)):
            T = R @ np.transpose(R_CG[i], (0, 2, 1))
            variance += w[:, j : j + 1] ** 2 * np.einsum("nij,njk,nik->ni", T, covariance[i], T)
        s.append(variance)
        wsum.append(np.sum(w * w, axis=1))
    z, s, wsum = np.concatenate(z), np.concatenate(s), np.concatenate(wsum)
    if len(z) < _MIN_TRIPLES:
        return np.zeros(3)
    floor = np.zeros(3)
    for axis in range(3):
        ratio = lambda variance: np.median(z[:, axis] ** 2 / (s[:, axis] + wsum * variance)) - _CHI2_1_MEDIAN  # noqa: E731
        if ratio(0.0) <= 0.0:
            continue  # the fixes' own covariance already explains the scatter
        high = 1e-6
        while ratio(high) > 0.0 and high < 1.0:
            high *= 10.0
        floor[axis] = np.sqrt(brentq(ratio, 0.0, high, xtol=1e-14))
    return floor


def _imu_acceleration(flight: Flight, t: np.ndarray) -> np.ndarray:
    """The bird's acceleration in G at times ``t`` from the IMU's specific force and the AHRS."""
    imu, ahrs = flight.imu, flight.ahrs
    f_L = np.column_stack([np.interp(t, imu.t, imu.accel[:, k]) for k in range(3)])
    times = np.clip(t, ahrs.t[0], ahrs.t[-1])
    R_GL = Slerp(ahrs.t, Rotation.from_quat(wxyz_to_xyzw(ahrs.quaternion)))(times).as_matrix()
    return np.einsum("nij,nj->ni", R_GL, f_L) + GRAVITY
