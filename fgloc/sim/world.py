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

from dataclasses import dataclass

import numpy as np

from fgloc.flight import FlightConfig, PoseSeries, Ring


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

    def exposure_time(self, t_frame: float, row: float | None = None) -> float:
        """True exposure time of a frame stamp, at an image row (centre row when None)."""
        camera = self.config.camera
        fraction = 0.0 if row is None else row / (camera.model.height - 1) - 0.5
        return t_frame + self.time_offset + camera.readout * fraction

    def camera_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """True ``R_GC`` and camera centre ``p_C`` in G at true time ``t``."""
        R_GB, p_B = self.uav.interpolate(t)
        return R_GB[0] @ self.R_BC, p_B[0] + R_GB[0] @ self.p_BC

    def bird_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """True ``R_GL`` and ``p_L`` at true time ``t``."""
        R_GL, p_L = self.bird.interpolate(t)
        return R_GL[0], p_L[0]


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
