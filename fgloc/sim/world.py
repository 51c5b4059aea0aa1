"""The simulated world's ground truth, shared by the conic simulator and the renderer.

``World`` holds what really happened (dense true poses of UAV and bird, the true camera mounting
with its misalignment, the true residual time offset, the true marker positions), while
``World.config`` is what the estimators are told through flight.yaml. Nothing here is written to
the flight directory except through the sensor models.

Timing: a frame stamped ``t`` (frames.csv, centre row) is really exposed at
``t + time_offset``; with a rolling shutter, row ``v`` is exposed at
``t + time_offset + readout * (v / (height - 1) - 0.5)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fgloc.base.flight import FlightConfig, PoseSeries, Ring
from fgloc.base.geometry.so3 import quaternion_to_matrix


def interpolate_poses(series: PoseSeries, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Vectorized pose interpolation: (M, 3, 3) rotations by normalized quaternion interpolation
    between neighbouring samples and (M, 3) positions linearly; times are clamped to the series.

    For the simulator's dense (1 kHz) series the quaternion step is ~1e-3 rad, where nlerp and slerp
    differ by ~1e-10 rad, and linear position interpolation errs by ~a dt^2 / 8 ~ 1e-6 m. Much
    faster than :meth:`PoseSeries.interpolate` (which builds a scipy Slerp on every call)."""
    times = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), series.t[0], series.t[-1])
    index = np.clip(np.searchsorted(series.t, times, side="right") - 1, 0, len(series.t) - 2)
    t0, t1 = series.t[index], series.t[index + 1]
    fraction = ((times - t0) / (t1 - t0))[:, None]
    q0, q1 = series.quaternion[index], series.quaternion[index + 1]
    q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0.0, -q1, q1)
    q = (1.0 - fraction) * q0 + fraction * q1
    position = (1.0 - fraction) * series.position[index] + fraction * series.position[index + 1]
    return quaternion_to_matrix(q), position


@dataclass(frozen=True)
class RingCircle:
    """One ring edge of one marker as a 3D circle in the camera frame C (m)."""

    marker: int
    ring: Ring
    center: np.ndarray
    normal: np.ndarray
    radius: float


@dataclass
class World:
    """Ground truth of a simulated flight."""

    config: FlightConfig
    uav: PoseSeries  # true R_GB, p_B
    bird: PoseSeries  # true R_GL, p_L
    R_BC: np.ndarray  # true camera rotation (nominal with misalignment)
    p_BC: np.ndarray  # true camera centre in B
    time_offset: float  # true residual offset: exposure time = frame stamp + time_offset
    t_LF: dict[int, np.ndarray]  # true marker centres in L
    # Optional truth added by the simulator (None: the nominal values of ``config`` apply).
    rope_length: float | None = None  # true rope length (m), attach point to bird origin
    p_BA: np.ndarray | None = None  # true rope attach point in B (m)
    bird_top_height: float = 0.07  # height of the bird's top surface above its origin along z_L (m)
    metadata: dict = field(default_factory=dict)  # e.g. scenario name, seed, wind

    def exposure_time(self, t_frame: float | np.ndarray, row: float | np.ndarray | None = None) -> float | np.ndarray:
        """True exposure time of a frame stamp, at an image row (centre row when None). Works on
        floats or numpy arrays (broadcast)."""
        camera = self.config.camera
        fraction = 0.0 if row is None else np.asarray(row) / (camera.model.height - 1) - 0.5
        result = t_frame + self.time_offset + camera.readout * fraction
        return float(result) if np.ndim(result) == 0 else result

    def camera_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """True ``R_GC`` and camera centre ``p_C`` in G at true time ``t``."""
        R_GC, p_C = self.camera_poses(np.array([t]))
        return R_GC[0], p_C[0]

    def bird_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """True ``R_GL`` and ``p_L`` at true time ``t``."""
        R_GL, p_L = interpolate_poses(self.bird, t)
        return R_GL[0], p_L[0]

    def camera_poses(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorized :meth:`camera_pose`: (M, 3, 3) ``R_GC`` and (M, 3) ``p_C``."""
        R_GB, p_B = interpolate_poses(self.uav, t)
        return R_GB @ self.R_BC, p_B + R_GB @ self.p_BC

    def bird_poses(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorized :meth:`bird_pose`: (M, 3, 3) ``R_GL`` and (M, 3) ``p_L``."""
        return interpolate_poses(self.bird, t)

    def rope_segments(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) rope ends in G at true times ``t``: the UAV attach point ``p_A`` and the point where
        the rope enters the bird's top surface (on the rope line, since ``z_L`` follows the rope)."""
        R_GB, p_B = interpolate_poses(self.uav, t)
        R_GL, p_L = interpolate_poses(self.bird, t)
        p_BA = self.config.rope.p_BA if self.p_BA is None else self.p_BA
        return p_B + R_GB @ np.asarray(p_BA, float), p_L + R_GL[:, :, 2] * self.bird_top_height


def circles_in_camera(world: World, t: float) -> list[RingCircle]:
    """Every ring circle of every marker in the camera frame at true time ``t`` (no visibility test)."""
    R_GC, p_C = world.camera_pose(t)
    R_GL, p_L = world.bird_pose(t)
    R_CG = R_GC.T
    circles = []
    normal = R_CG @ R_GL[:, 2]  # circle normal is +z_L
    for marker in world.config.markers:
        center = R_CG @ (p_L + R_GL @ world.t_LF[marker.id] - p_C)
        for ring in Ring:
            circles.append(RingCircle(marker.id, ring, center, normal, marker.radius(ring)))
    return circles
