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
    tangent covariance) fills the std columns where present. Each variable is read once, and the
    columns are formed for all keyframes at once (a 180 s window has 5,400 keyframes)."""
    n = len(indices)
    poses = list(map(values.atPose3, [keys.pose(k) for k in indices]))
    R = np.array([pose.rotation().matrix() for pose in poses]).reshape(n, 3, 3)
    position = np.array([pose.translation() for pose in poses], dtype=float).reshape(n, 3)
    quaternion = so3.matrix_to_quaternion(R) if n else np.empty((0, 4))
    velocity = np.array(list(map(values.atVector, [keys.velocity(k) for k in indices])), dtype=float).reshape(n, 3)
    biases = np.array([b.vector() for b in map(values.atConstantBias, [keys.bias(k) for k in indices])], dtype=float).reshape(n, 6)
    point = values.atPoint3
    offset = np.array(list(map(point, [keys.offset(k) for k in indices])), dtype=float).reshape(n, 3)
    gnss = np.array(list(map(point, [keys.gnss(k) for k in indices])), dtype=float).reshape(n, 3)
    columns: dict[str, np.ndarray] = {
        "rope_length": np.fromiter(map(values.atDouble, [keys.rope(k) for k in indices]), float, n),
        "time_offset": np.fromiter(map(values.atDouble, [keys.time_offset(k) for k in indices]), float, n),
    }
    for i, a in enumerate(AXES):
        columns[f"dt_{a}"] = offset[:, i].copy()
    for m in keys.marker_ids:
        centre = np.array(list(map(point, [keys.marker(k, m) for k in indices])), dtype=float).reshape(n, 3)
        for i, a in enumerate(AXES):
            columns[f"tf{m}_{a}"] = centre[:, i].copy()
    for m in keys.marker_ids if keys.radius_scale else ():
        columns[f"radius_scale{m}"] = np.fromiter(map(values.atDouble, [keys.scale(k, m) for k in indices]), float, n)
    for name, block in (("bg", biases[:, 3:]), ("ba", biases[:, :3]), ("gnss", gnss)):  # ConstantBias vector: accelerometer, gyroscope
        for i, a in enumerate(AXES):
            columns[f"{name}_{a}"] = block[:, i].copy()
    std: dict[str, np.ndarray] = {}
    if covariances is not None:
        for name in ["east", "north", "up", "roll", "pitch", "yaw", "ve", "vn", "vu", *columns]:
            std[name] = np.full(n, np.nan)
        _fill_std(std, indices, R, keys, covariances)
    return Trajectory(np.asarray(times, dtype=float), position, quaternion, velocity, columns, std)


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
            one = {name: np.full(1, np.nan) for name in self.std}
            _fill_std(one, [k], R[None], keys, covariances)
            for name, value in one.items():
                self.std[name][row] = value[0]

    def trajectory(self) -> Trajectory:
        return Trajectory(self.times, self.position, self.quaternion, self.velocity, self.columns, self.std)


def _sigmas(covariances: dict[int, np.ndarray], key_list: list[int], dim: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows that have a covariance and their one-sigmas ``(rows, dim)``."""
    rows = [row for row, key in enumerate(key_list) if key in covariances]
    if not rows:
        return np.array([], dtype=int), np.empty((0, dim))
    blocks = np.array([np.atleast_2d(covariances[key_list[row]]) for row in rows])
    return np.array(rows), np.sqrt(np.maximum(np.diagonal(blocks, axis1=1, axis2=2), 0.0))


def _fill_std(std, indices, R, keys: Keys, covariances) -> None:
    pose_keys = [keys.pose(k) for k in indices]
    rows = [row for row, key in enumerate(pose_keys) if key in covariances]
    if rows:
        # Tangent (omega, nu) in the body: position covariance in G is R S_nu R^T, rotation R S_w R^T.
        blocks = np.array([covariances[pose_keys[row]] for row in rows])
        Rr = R[rows]
        for names, part in ((("roll", "pitch", "yaw"), slice(0, 3)), (("east", "north", "up"), slice(3, 6))):
            rotated = np.einsum("nij,njk,nlk->nil", Rr, blocks[:, part, part], Rr)
            sigma = np.sqrt(np.maximum(np.diagonal(rotated, axis1=1, axis2=2), 0.0))
            for i, name in enumerate(names):
                std[name][rows] = sigma[:, i]
    found, sigma = _sigmas(covariances, [keys.velocity(k) for k in indices], 3)
    for i, name in enumerate(("ve", "vn", "vu")):
        std[name][found] = sigma[:, i]
    found, sigma = _sigmas(covariances, [keys.bias(k) for k in indices], 6)  # ConstantBias tangent: accelerometer first, then gyroscope
    for i, a in enumerate(AXES):
        std[f"ba_{a}"][found], std[f"bg_{a}"][found] = sigma[:, i], sigma[:, 3 + i]
    for name, make in (("rope_length", keys.rope), ("time_offset", keys.time_offset)):
        found, sigma = _sigmas(covariances, [make(k) for k in indices], 1)
        std[name][found] = sigma[:, 0]
    for prefix, make in (("dt", keys.offset), ("gnss", keys.gnss)):
        found, sigma = _sigmas(covariances, [make(k) for k in indices], 3)
        for i, a in enumerate(AXES):
            std[f"{prefix}_{a}"][found] = sigma[:, i]
    for m in keys.marker_ids:
        found, sigma = _sigmas(covariances, [keys.marker(k, m) for k in indices], 3)
        for i, a in enumerate(AXES):
            std[f"tf{m}_{a}"][found] = sigma[:, i]
        if keys.radius_scale:
            found, sigma = _sigmas(covariances, [keys.scale(k, m) for k in indices], 1)
            std[f"radius_scale{m}"][found] = sigma[:, 0]
