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

from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.ndimage import uniform_filter1d

from fgloc.base.flight import Trajectory
from fgloc.base.geometry import so3
from fgloc.estimation.smoothing.graph import FlightGraph
from fgloc.estimation.smoothing.keyframes import camera_poses

# Seconds of the moving average applied to vision positions before differentiating them.
_VELOCITY_SMOOTHING = 0.5


@dataclass
class InitialStates:
    """Initial values as arrays, one row per keyframe (rotations ``R_GL``, positions, velocities and,
    from a previous estimate, its columns); :meth:`keyframe` gives one keyframe's gtsam.Values,
    :meth:`values` the flight's. Why: a fixed-lag smoother needs one keyframe's at a time, and a
    30-minute flight's gtsam.Values (nine boxed values per keyframe) are tens of MB it never reads."""

    graph: FlightGraph
    position: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    columns: dict[str, np.ndarray] | None

    def __post_init__(self) -> None:
        # The defaults and projections for all keyframes at once, so that what is left per keyframe
        # is gtsam's inserts.
        config, columns, n = self.graph.flight.config, self.columns, len(self.position)
        self._R = so3.project_to_so3(np.asarray(self.rotation, dtype=float))
        self.position = np.asarray(self.position, dtype=float)
        self.velocity = np.asarray(self.velocity, dtype=float)
        self._accel = _vectors(columns, [f"ba_{a}" for a in "xyz"], n, [0.0] * 3)
        self._gyro = _vectors(columns, [f"bg_{a}" for a in "xyz"], n, [0.0] * 3)
        self._gnss = _vectors(columns, [f"gnss_{a}" for a in "xyz"], n, [0.0] * 3)
        self._rope = _column(columns, "rope_length", n, config.rope.length)
        self._offset = _vectors(columns, [f"dt_{a}" for a in "xyz"], n, [0.0] * 3)
        self._tau = _column(columns, "time_offset", n, 0.0)
        self._markers = [(m.id, _vectors(columns, [f"tf{m.id}_{a}" for a in "xyz"], n, m.t_LF)) for m in config.markers]
        self._scales = [(m.id, _column(columns, f"radius_scale{m.id}", n, 0.0)) for m in config.markers] if self.graph.keys.radius_scale else []

    def keyframe(self, k: int, values: gtsam.Values | None = None) -> gtsam.Values:
        """Keyframe k's initial values (its parameters too unless ``values`` already holds them:
        with parameter segments, keyframes of a segment share them), into ``values`` when given."""
        keys = self.graph.keys
        values = gtsam.Values() if values is None else values
        insert = values.insert
        insert(keys.pose(k), gtsam.Pose3(gtsam.Rot3(self._R[k]), self.position[k]))
        insert(keys.velocity(k), self.velocity[k])
        insert(keys.bias(k), gtsam.imuBias.ConstantBias(self._accel[k], self._gyro[k]))
        insert(keys.gnss(k), self._gnss[k])
        for marker_id, scale in self._scales:  # a process: one per keyframe, whatever the segments
            insert(keys.scale(k, marker_id), float(scale[k]))
        if values.exists(keys.rope(k)):
            return values  # parameters shared with the previous keyframe (parameter segments)
        insert(keys.rope(k), float(self._rope[k]))
        insert(keys.offset(k), self._offset[k])
        insert(keys.time_offset(k), float(self._tau[k]))
        for marker_id, centre in self._markers:
            insert(keys.marker(k, marker_id), centre[k])
        return values

    def values(self) -> gtsam.Values:
        """Every keyframe's initial values."""
        values = gtsam.Values()
        for k in range(len(self.graph.keyframes)):
            self.keyframe(k, values)
        return values


def vision_initial_values(graph: FlightGraph) -> gtsam.Values:
    """Initial values from the fiducial fixes and the AHRS (see the module docstring)."""
    return vision_initial_states(graph).values()


def vision_initial_states(graph: FlightGraph) -> InitialStates:
    """:func:`vision_initial_values` as arrays."""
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
    return InitialStates(graph, position, R_ahrs, velocity, None)


def trajectory_initial_values(graph: FlightGraph, estimate: Trajectory) -> gtsam.Values:
    """Initial values interpolated from a previous estimate (e.g. the UKF's) at the keyframes; columns
    it lacks (velocity, rope length, dt, marker centres, biases) fall back to the defaults."""
    return trajectory_initial_states(graph, estimate).values()


def trajectory_initial_states(graph: FlightGraph, estimate: Trajectory) -> InitialStates:
    """:func:`trajectory_initial_values` as arrays."""
    t = np.array([kf.t for kf in graph.keyframes])
    position = np.column_stack([np.interp(t, estimate.t, estimate.position[:, k]) for k in range(3)])
    rotations = _slerp(estimate, t)
    if estimate.velocity is not None:
        velocity = np.column_stack([np.interp(t, estimate.t, estimate.velocity[:, k]) for k in range(3)])
    else:
        velocity = np.gradient(position, t, axis=0)
    columns = {name: np.interp(t, estimate.t, values) for name, values in estimate.columns.items()}
    return InitialStates(graph, position, rotations, velocity, columns)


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
