"""Initial values of the graph: from a previous estimate (the UKF's) or from vision plus the AHRS.

Vision plus AHRS ("dead reckoning plus vision"): at each keyframe with fixes, the bird position is
``p_F - R_GL t_LF`` averaged over its markers, with ``p_F`` the fix carried to G through the UAV's
camera pose and ``R_GL`` the AHRS; keyframes without vision are hung below the attach point by the
rope length, shifted by vision's offset from that point interpolated in time (the plain hanging
point when the flight has no vision at all). Velocities are the time
derivative of a smoothed position track. Biases and dt start at zero, rope length and marker
centres at flight.yaml's values.
"""

from __future__ import annotations

import gtsam
import numpy as np
from scipy.ndimage import uniform_filter1d

from fgloc.base.flight import Trajectory
from fgloc.base.geometry import so3
from fgloc.estimation.smoothing.graph import FlightGraph
from fgloc.estimation.smoothing.keyframes import camera_poses

# Seconds of the moving average applied to vision positions before differentiating them.
_VELOCITY_SMOOTHING = 0.5


def vision_initial_values(graph: FlightGraph) -> gtsam.Values:
    """Initial values from the fiducial fixes and the AHRS (see the module docstring)."""
    config = graph.flight.config
    keyframes = graph.keyframes
    t = np.array([kf.t for kf in keyframes])
    R_ahrs = np.array([kf.R_ahrs for kf in keyframes])
    sums = np.zeros((len(t), 3))
    counts = np.zeros(len(t))
    fixes = graph.fixes
    if fixes:
        fix_t = np.array([f.t for f in fixes])
        R_CG, p_C = camera_poses(graph.flight, fix_t)
        index = np.clip(np.searchsorted(t, fix_t), 0, len(t) - 1)
        index = np.where((index > 0) & (np.abs(fix_t - t[np.maximum(index - 1, 0)]) < np.abs(fix_t - t[index])), index - 1, index)
        for i, fix in enumerate(fixes):
            p_F = p_C[i] + R_CG[i].T @ fix.position_C
            k = index[i]
            sums[k] += p_F - R_ahrs[k] @ config.marker(fix.marker).t_LF
            counts[k] += 1
    seen = counts > 0
    # The bird hanging straight below the attach point, and vision's offset from it interpolated
    # over the keyframes without vision (held at the ends): across a long outage the bird follows
    # the UAV (a position interpolated by itself would stand still for the outage, tens to
    # hundreds of metres from the truth, beyond where Levenberg-Marquardt recovers).
    hanging = np.array([kf.p_A for kf in keyframes]) - np.array([0.0, 0.0, config.rope.length])
    position = hanging.copy()
    if seen.sum() >= 2:
        offset = sums[seen] / counts[seen, None] - hanging[seen]
        for axis in range(3):
            position[:, axis] += np.interp(t, t[seen], offset[:, axis])
    window = max(int(round(_VELOCITY_SMOOTHING / max(np.median(np.diff(t)), 1e-6))), 1)
    smooth = uniform_filter1d(position, size=window, axis=0, mode="nearest")
    velocity = np.gradient(smooth, t, axis=0)
    return _values(graph, position, R_ahrs, velocity, None)


def trajectory_initial_values(graph: FlightGraph, estimate: Trajectory) -> gtsam.Values:
    """Initial values interpolated from a previous estimate (e.g. the UKF's) at the keyframes; columns
    it lacks (velocity, rope length, dt, marker centres, biases) fall back to the defaults."""
    t = np.array([kf.t for kf in graph.keyframes])
    position = np.column_stack([np.interp(t, estimate.t, estimate.position[:, k]) for k in range(3)])
    rotations = _slerp(estimate, t)
    if estimate.velocity is not None:
        velocity = np.column_stack([np.interp(t, estimate.t, estimate.velocity[:, k]) for k in range(3)])
    else:
        velocity = np.gradient(position, t, axis=0)
    columns = {name: np.interp(t, estimate.t, values) for name, values in estimate.columns.items()}
    return _values(graph, position, rotations, velocity, columns)


def truth_values(graph: FlightGraph, truth: Trajectory) -> gtsam.Values:
    """The true state at the keyframes (for the Cramer-Rao bound): like
    :func:`trajectory_initial_values` on truth.csv."""
    return trajectory_initial_values(graph, truth)


def _slerp(trajectory: Trajectory, t: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    times = np.clip(t, trajectory.t[0], trajectory.t[-1])
    return Slerp(trajectory.t, Rotation.from_quat(so3.wxyz_to_xyzw(trajectory.quaternion)))(times).as_matrix()


def _column(columns: dict[str, np.ndarray] | None, name: str, n: int, default: float) -> np.ndarray:
    """Column ``name`` at the n keyframes, its non-finite values (and a missing column) at ``default``."""
    if columns is None or name not in columns:
        return np.full(n, float(default))
    values = np.asarray(columns[name], dtype=float)
    return np.where(np.isfinite(values), values, float(default))


def _vectors(columns, names: list[str], n: int, defaults) -> np.ndarray:
    return np.column_stack([_column(columns, name, n, d) for name, d in zip(names, defaults)])


def _values(graph: FlightGraph, position: np.ndarray, rotations: np.ndarray, velocity: np.ndarray, columns) -> gtsam.Values:
    """The Values of every keyframe; the defaults and projections are formed for all keyframes at
    once, so what is left per keyframe is gtsam's inserts."""
    config, keys = graph.flight.config, graph.keys
    n = len(graph.keyframes)
    R = so3.project_to_so3(np.asarray(rotations, dtype=float))
    position = np.asarray(position, dtype=float)
    velocity = np.asarray(velocity, dtype=float)
    accel = _vectors(columns, [f"ba_{a}" for a in "xyz"], n, [0.0] * 3)
    gyro = _vectors(columns, [f"bg_{a}" for a in "xyz"], n, [0.0] * 3)
    gnss = _vectors(columns, [f"gnss_{a}" for a in "xyz"], n, [0.0] * 3)
    rope = _column(columns, "rope_length", n, config.rope.length)
    offset = _vectors(columns, [f"dt_{a}" for a in "xyz"], n, [0.0] * 3)
    tau = _column(columns, "time_offset", n, 0.0)
    markers = [_vectors(columns, [f"tf{marker.id}_{a}" for a in "xyz"], n, marker.t_LF) for marker in config.markers]
    values = gtsam.Values()
    insert = values.insert
    for k in range(n):
        insert(keys.pose(k), gtsam.Pose3(gtsam.Rot3(R[k]), position[k]))
        insert(keys.velocity(k), velocity[k])
        insert(keys.bias(k), gtsam.imuBias.ConstantBias(accel[k], gyro[k]))
        insert(keys.gnss(k), gnss[k])
        if values.exists(keys.rope(k)):
            continue  # parameters shared with the previous keyframe (parameter segments)
        insert(keys.rope(k), float(rope[k]))
        insert(keys.offset(k), offset[k])
        insert(keys.time_offset(k), float(tau[k]))
        for marker, centre in zip(config.markers, markers):
            insert(keys.marker(k, marker.id), centre[k])
    return values
