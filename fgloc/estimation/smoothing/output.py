"""Graph values and marginal covariances to a :class:`fgloc.base.flight.Trajectory` (estimate.csv).

Columns, as the filter writes them: t, east/north/up, qw..qz, ve/vn/vu, rope_length, time_offset
(the estimated residual camera time offset, s; not a column of the filter), dt_x..z,
tf<id>_x..z, bg_x..z, ba_x..z, and ``std_<column>`` one-sigma columns (plus std_roll/pitch/yaw of
the rotation's tangent in G) and gnss_x..z, the estimated error of the UAV's reported position.
"""

from __future__ import annotations

import gtsam
import numpy as np

from fgloc.base.flight import Trajectory
from fgloc.base.geometry import so3
from fgloc.estimation.smoothing.graph import Keys

AXES = "xyz"


def values_to_trajectory(
    times: np.ndarray,
    indices: list[int],
    values: gtsam.Values,
    keys: Keys,
    covariances: dict[int, np.ndarray] | None = None,
) -> Trajectory:
    """A Trajectory of the keyframes ``indices`` (at ``times``) from ``values``; ``covariances`` (key ->
    tangent covariance) fills the std columns where present."""
    rows = TrajectoryRows(times, keys.marker_ids, covariances is not None)
    for row, k in enumerate(indices):
        rows.set(row, values, keys, k, covariances)
    return rows.trajectory()


class TrajectoryRows:
    """A Trajectory's arrays, filled row by row as estimates come (the fixed-lag smoother's outputs:
    a row per keyframe as it leaves the window, so nothing per keyframe is kept as Python objects)."""

    def __init__(self, times: np.ndarray, marker_ids, with_std: bool):
        n = len(times)
        self.times = np.asarray(times, dtype=float)
        self.position = np.empty((n, 3))
        self.quaternion = np.empty((n, 4))
        self.velocity = np.empty((n, 3))
        self.marker_ids = tuple(marker_ids)
        columns: dict[str, np.ndarray] = {"rope_length": np.empty(n), "time_offset": np.empty(n)}
        for a in AXES:
            columns[f"dt_{a}"] = np.empty(n)
        for m in self.marker_ids:
            for a in AXES:
                columns[f"tf{m}_{a}"] = np.empty(n)
        for name in ("bg", "ba", "gnss"):
            for a in AXES:
                columns[f"{name}_{a}"] = np.empty(n)
        self.columns = columns
        self.std: dict[str, np.ndarray] = {}
        if with_std:
            for name in ["east", "north", "up", "roll", "pitch", "yaw", "ve", "vn", "vu", *columns]:
                self.std[name] = np.full(n, np.nan)

    def set(self, row: int, values, keys: Keys, k: int, covariances: dict[int, np.ndarray] | None = None) -> None:
        """Row ``row`` from keyframe k's variables in ``values`` (anything with gtsam.Values' getters)
        and, where given, their covariances (key -> tangent covariance)."""
        columns = self.columns
        pose = values.atPose3(keys.pose(k))
        R = pose.rotation().matrix()
        self.position[row] = pose.translation()
        self.quaternion[row] = so3.matrix_to_quaternion(R)
        self.velocity[row] = values.atVector(keys.velocity(k))
        bias = values.atConstantBias(keys.bias(k))
        columns["rope_length"][row] = values.atDouble(keys.rope(k))
        columns["time_offset"][row] = values.atDouble(keys.time_offset(k))
        offset = values.atPoint3(keys.offset(k))
        gnss = values.atPoint3(keys.gnss(k))
        gyro, accel = bias.gyroscope(), bias.accelerometer()
        markers = [values.atPoint3(keys.marker(k, m)) for m in keys.marker_ids]  # each read once, not per axis
        for i, a in enumerate(AXES):
            columns[f"dt_{a}"][row] = offset[i]
            columns[f"bg_{a}"][row] = gyro[i]
            columns[f"ba_{a}"][row] = accel[i]
            columns[f"gnss_{a}"][row] = gnss[i]
            for m, marker in zip(keys.marker_ids, markers):
                columns[f"tf{m}_{a}"][row] = marker[i]
        if covariances is not None and self.std:
            _fill_std(self.std, row, k, R, keys, covariances)

    def trajectory(self) -> Trajectory:
        return Trajectory(self.times, self.position, self.quaternion, self.velocity, self.columns, self.std)


def _sigma(covariance: np.ndarray) -> np.ndarray:
    return np.sqrt(np.maximum(np.diagonal(np.atleast_2d(covariance)), 0.0))


def _fill_std(std, row, k, R, keys: Keys, covariances) -> None:
    pose_cov = covariances.get(keys.pose(k))
    if pose_cov is not None:
        # Tangent (omega, nu) in the body: position covariance in G is R S_nu R^T, rotation R S_w R^T.
        position_cov = R @ pose_cov[3:, 3:] @ R.T
        for name, value in zip(("east", "north", "up"), _sigma(position_cov)):
            std[name][row] = value
        for name, value in zip(("roll", "pitch", "yaw"), _sigma(R @ pose_cov[:3, :3] @ R.T)):
            std[name][row] = value
    velocity_cov = covariances.get(keys.velocity(k))
    if velocity_cov is not None:
        for name, value in zip(("ve", "vn", "vu"), _sigma(velocity_cov)):
            std[name][row] = value
    bias_cov = covariances.get(keys.bias(k))
    if bias_cov is not None:
        sigma = _sigma(bias_cov)  # ConstantBias tangent: accelerometer first, then gyroscope
        for i, a in enumerate(AXES):
            std[f"ba_{a}"][row], std[f"bg_{a}"][row] = sigma[i], sigma[3 + i]
    for name, key in (("rope_length", keys.rope(k)), ("time_offset", keys.time_offset(k))):
        scalar_cov = covariances.get(key)
        if scalar_cov is not None:
            std[name][row] = float(_sigma(scalar_cov)[0])
    for prefix, key in (("dt", keys.offset(k)), ("gnss", keys.gnss(k))):
        vector_cov = covariances.get(key)
        if vector_cov is not None:
            sigma = _sigma(vector_cov)
            for i, a in enumerate(AXES):
                std[f"{prefix}_{a}"][row] = sigma[i]
    for m in keys.marker_ids:
        marker_cov = covariances.get(keys.marker(k, m))
        if marker_cov is not None:
            sigma = _sigma(marker_cov)
            for i, a in enumerate(AXES):
                std[f"tf{m}_{a}"][row] = sigma[i]
