"""Graph values and marginal covariances to a :class:`fgloc.base.flight.Trajectory` (estimate.csv).

Columns, as the filter writes them: t, east/north/up, qw..qz, ve/vn/vu, rope_length, time_offset
(the estimated residual camera time offset, s; not a column of the filter), dt_x..z,
tf<id>_x..z, bg_x..z, ba_x..z, and ``std_<column>`` one-sigma columns (plus std_roll/pitch/yaw of
the rotation's tangent in G) and gnss_x..z, the estimated error of the UAV's reported position.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numba import njit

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
    a row per keyframe as it leaves the window, so nothing per keyframe is kept as Python objects).
    A row is written from the solver's arrays (:meth:`set_state`, :meth:`set_std`): the columns
    and sigmas are rows of two tables, the rotations kept as matrices and turned into quaternions
    for all rows at once in :meth:`trajectory` (per row, numpy's call overhead was most of the
    fixed lag's output cost)."""

    def __init__(self, times: np.ndarray, marker_ids, with_std: bool):
        n = len(times)
        self.times = np.asarray(times, dtype=float)
        self.position = np.empty((n, 3))
        self.rotation = np.empty((n, 3, 3))
        self.velocity = np.empty((n, 3))
        self.marker_ids = tuple(marker_ids)
        # Column order of the table: rope, time offset, dt, each marker, gyro bias, accelerometer bias, UAV error.
        self.names = ["rope_length", "time_offset", *(f"dt_{a}" for a in AXES),
                      *(f"tf{m}_{a}" for m in self.marker_ids for a in AXES),
                      *(f"{name}_{a}" for name in ("bg", "ba", "gnss") for a in AXES)]
        # Column-major: each column is a contiguous view the Trajectory takes without a copy.
        self.table = np.empty((n, len(self.names)), order="F")
        self.std_names = ["east", "north", "up", "roll", "pitch", "yaw", "ve", "vn", "vu", *self.names] if with_std else []
        self.std_table = np.full((n, len(self.std_names)), np.nan, order="F") if with_std else None

    def set_state(self, row: int, R: np.ndarray, p: np.ndarray, v: np.ndarray, accel_bias: np.ndarray, gyro_bias: np.ndarray,
                  gnss: np.ndarray, rope: float, tau: float, offset: np.ndarray, markers: np.ndarray) -> None:
        """Row ``row``: the bird's rotation ``R`` (3x3), position, velocity, IMU biases, UAV
        position error, and the parameters (rope length, time offset, dt, marker centres (m, 3))."""
        self.rotation[row] = R
        self.position[row] = p
        self.velocity[row] = v
        m = len(self.marker_ids)
        values = self.table[row]
        values[0], values[1] = rope, tau
        values[2:5] = offset
        values[5 : 5 + 3 * m] = markers.reshape(-1)
        values[5 + 3 * m : 8 + 3 * m] = gyro_bias
        values[8 + 3 * m : 11 + 3 * m] = accel_bias
        values[11 + 3 * m : 14 + 3 * m] = gnss

    def set_std(self, row: int, R: np.ndarray, states: np.ndarray, parameters: np.ndarray | None) -> None:
        """Row ``row``'s one-sigmas from the marginal covariance of the keyframe's tangent
        ``states`` (pose rotation and translation in the body, velocity, then, when it is 18x18,
        bias (accelerometer, gyroscope) and UAV position error; a 9x9 gives the pose and velocity
        only) and, when given, the parameters' (rope, dt, time offset, markers, in the graph's
        order); ``R`` turns the pose's body-frame blocks into G."""
        if self.std_table is None:
            return
        empty = np.empty((0, 0))
        _std_row(R, np.ascontiguousarray(states), empty if parameters is None else np.ascontiguousarray(parameters),
                 len(self.marker_ids), self.std_table[row])

    def trajectory(self) -> Trajectory:
        quaternion = so3.matrix_to_quaternion(self.rotation) if len(self.times) else np.empty((0, 4))
        columns = {name: self.table[:, j] for j, name in enumerate(self.names)}
        std = {name: self.std_table[:, j] for j, name in enumerate(self.std_names)}
        return Trajectory(self.times, self.position, quaternion, self.velocity, columns, std)


@njit(cache=True)
def _std_row(R, states, parameters, n_markers, out):
    """:meth:`TrajectoryRows.set_std` into ``out`` (the std table's row, in its column order)."""
    for i in range(3):  # position and rotation: diag(R S R^T) of the translation and rotation blocks
        pos = 0.0
        rot = 0.0
        for j in range(3):
            for k in range(3):
                pos += R[i, j] * states[3 + j, 3 + k] * R[i, k]
                rot += R[i, j] * states[j, k] * R[i, k]
        out[i] = np.sqrt(max(pos, 0.0))
        out[3 + i] = np.sqrt(max(rot, 0.0))
        out[6 + i] = np.sqrt(max(states[6 + i, 6 + i], 0.0))
    m3 = 3 * n_markers
    if states.shape[0] >= 18:
        for i in range(3):
            out[9 + 5 + m3 + i] = np.sqrt(max(states[12 + i, 12 + i], 0.0))  # bg
            out[9 + 8 + m3 + i] = np.sqrt(max(states[9 + i, 9 + i], 0.0))  # ba
            out[9 + 11 + m3 + i] = np.sqrt(max(states[15 + i, 15 + i], 0.0))  # gnss
    if parameters.shape[0] > 0:  # rope 0, dt 1-3, time offset 4, markers 5...
        out[9] = np.sqrt(max(parameters[0, 0], 0.0))
        out[10] = np.sqrt(max(parameters[4, 4], 0.0))
        for i in range(3):
            out[11 + i] = np.sqrt(max(parameters[1 + i, 1 + i], 0.0))
        for i in range(m3):
            out[14 + i] = np.sqrt(max(parameters[5 + i, 5 + i], 0.0))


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
