"""Geometry of a rendered frame: poses over the readout, rolling-shutter projection, outlines and
sub-pixel rasterization.

Rolling shutter: image row ``v`` is exposed at ``World.exposure_time(t_frame, v)``. The poses of the
camera and of the bird are evaluated at a handful of sample times spanning the readout (plus the
exposure, for motion blur), every point is expressed in the camera frame at each sample, and a point's
row is found by fixed-point iteration ``v <- project(X_C(t(v)))`` with ``X_C`` interpolated linearly
between samples (the motion is smooth over the ~2 ms between samples; the error is far below 1e-3 px).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fgloc.base.geometry.camera import Camera
from fgloc.sim.world import World

# Fixed-point bits of cv2.fillPoly vertex coordinates (1/256 px).
SHIFT = 8
# Points closer than this to the camera plane (m) are not drawn.
NEAR = 0.05


@dataclass(frozen=True)
class FramePoses:
    """Camera and bird poses at sample ``times`` covering one frame's exposure.

    ``R_CG``, ``p_C``: camera orientation (G to C) and centre in G; ``R_CL``, ``t_CL``: bird frame in
    the camera frame (``X_C = R_CL x_L + t_CL``); ``A_C``: the rope attach point in C (rigid on the
    UAV, so constant); ``camera``: the true pinhole model; ``t_frame`` the frame stamp; ``world``."""

    t_frame: float
    times: np.ndarray
    R_CG: np.ndarray
    p_C: np.ndarray
    R_CL: np.ndarray
    t_CL: np.ndarray
    A_C: np.ndarray
    camera: Camera
    world: World

    def row_times(self, rows: np.ndarray) -> np.ndarray:
        """True exposure time of image rows."""
        return np.asarray(self.world.exposure_time(self.t_frame, np.asarray(rows, float)), float)

    def _weights(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if len(self.times) == 1:
            return np.zeros(len(times), int), np.zeros(len(times))
        position = np.interp(times, self.times, np.arange(len(self.times), dtype=float))
        k = np.clip(np.floor(position).astype(int), 0, len(self.times) - 2)
        return k, position - k

    def bird_points(self, x_L: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Bird-frame points (N, 3) in the camera frame at per-point ``times`` (N,)."""
        k, w = self._weights(times)
        if len(self.times) == 1:
            return x_L @ self.R_CL[0].T + self.t_CL[0]
        a = np.einsum("nij,nj->ni", self.R_CL[k], x_L) + self.t_CL[k]
        b = np.einsum("nij,nj->ni", self.R_CL[k + 1], x_L) + self.t_CL[k + 1]
        return a + w[:, None] * (b - a)

    def rope_points(self, fraction: np.ndarray, top_L: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Points of the straight rope from the attach point (``fraction`` 0) to the bird point
        ``top_L`` (``fraction`` 1, where the rope meets the bird's top surface), in C at ``times``."""
        end = self.bird_points(np.repeat(top_L[None, :], len(fraction), 0), times)
        return (1.0 - fraction)[:, None] * self.A_C + fraction[:, None] * end

    def ground_to_camera(self, times: np.ndarray, points_G: np.ndarray) -> np.ndarray:
        """G points (N, 3) in the camera frame at ``times`` (N,)."""
        k, w = self._weights(times)
        if len(self.times) == 1:
            return (points_G - self.p_C[0]) @ self.R_CG[0].T
        a = np.einsum("nij,nj->ni", self.R_CG[k], points_G - self.p_C[k])
        b = np.einsum("nij,nj->ni", self.R_CG[k + 1], points_G - self.p_C[k + 1])
        return a + w[:, None] * (b - a)


def frame_poses(world: World, t_frame: float, exposure: float, samples: int = 9) -> FramePoses:
    """Poses at ``samples`` times from the first row's exposure start to the last row's end."""
    camera = world.config.camera
    height = camera.model.height
    t_first = world.exposure_time(t_frame, 0.0) - 0.5 * exposure - 1e-3
    t_last = world.exposure_time(t_frame, float(height - 1)) + 0.5 * exposure + 1e-3
    times = np.linspace(t_first, t_last, samples)
    R_GC, p_C = world.camera_poses(times)
    R_GL, p_L = world.bird_poses(times)
    R_CG = np.transpose(R_GC, (0, 2, 1))
    R_CL = R_CG @ R_GL
    t_CL = np.einsum("nij,nj->ni", R_CG, p_L - p_C)
    A_C = world.R_BC.T @ (true_attach_point(world) - world.p_BC)
    return FramePoses(t_frame, times, R_CG, p_C, R_CL, t_CL, A_C, camera.model, world)


def true_attach_point(world: World) -> np.ndarray:
    """The true rope attach point in B (the configured one when the world does not say)."""
    return np.asarray(world.config.rope.p_BA if world.p_BA is None else world.p_BA, float)


def distortion_limit(camera: Camera) -> float:
    """Normalized radius up to which the distortion model is trusted: a little beyond the image
    corners (the polynomial folds back further out, which would draw far-away points inside)."""
    corners = np.array([[0.0, 0.0], [camera.width - 1.0, 0.0], [0.0, camera.height - 1.0], [camera.width - 1.0, camera.height - 1.0]])
    normalized = camera.undistort_normalized(camera.pixels_to_normalized(corners))
    return 1.15 * float(np.max(np.hypot(normalized[:, 0], normalized[:, 1])))


@dataclass(frozen=True)
class Projection:
    """Rolling-shutter projection of N points: raw (distorted) pixels ``uv``, camera-frame points
    ``X`` at their row's exposure time, that ``time``, and ``valid`` (in front, within the lens model)."""

    uv: np.ndarray
    X: np.ndarray
    time: np.ndarray
    valid: np.ndarray


def project_rolling(poses: FramePoses, points_at, count: int, limit: float, iterations: int = 3) -> Projection:
    """Project ``count`` points given by ``points_at(times) -> (count, 3)`` camera-frame points with
    the rolling shutter: each point is taken at the exposure time of the row it lands on."""
    camera = poses.camera
    rows = np.full(count, 0.5 * (camera.height - 1))
    for _ in range(iterations + 1):
        times = poses.row_times(rows)
        X = points_at(times)
        z = X[:, 2]
        safe = np.where(z > NEAR, z, NEAR)
        normalized = X[:, :2] / safe[:, None]
        valid = (z > NEAR) & (np.hypot(normalized[:, 0], normalized[:, 1]) < limit)
        uv = camera.normalized_to_pixels(camera.distort(np.where(valid[:, None], normalized, 0.0)))
        rows = np.clip(np.where(valid, uv[:, 1], rows), 0.0, camera.height - 1.0)
    return Projection(uv, X, times, valid)


def circle_outline(center: np.ndarray, radius: float, count: int) -> np.ndarray:
    """(count, 3) points of a circle in the bird's xy plane around ``center`` (counter-clockwise)."""
    angles = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    return center + radius * np.column_stack([np.cos(angles), np.sin(angles), np.zeros(count)])


def capsule_outline(center: np.ndarray, axis: np.ndarray, length: float, width: float, count: int) -> np.ndarray:
    """(N, 3) outline of a stadium (capsule) in the bird's xy plane: total ``length`` along the unit
    ``axis`` (xy), ``width`` across, semicircular ends."""
    axis = np.array([axis[0], axis[1], 0.0]) / np.hypot(axis[0], axis[1])
    side = np.array([-axis[1], axis[0], 0.0])
    radius = 0.5 * width
    half = max(0.5 * length - radius, 0.0)
    half_count = max(count // 2, 8)
    angles = np.linspace(-0.5 * np.pi, 0.5 * np.pi, half_count)
    front = [center + half * axis + radius * (np.cos(a) * axis + np.sin(a) * side) for a in angles]
    back = [center - half * axis + radius * (-np.cos(a) * axis - np.sin(a) * side) for a in angles]
    return np.array(front + back)


def offset_polygon(polygon: np.ndarray, distance: float) -> np.ndarray:
    """Move the vertices of a closed 2D polygon ``distance`` px outward (inward when negative) along
    their vertex normals (mean of the adjacent edge normals), for either orientation."""
    p = np.asarray(polygon, float)
    edges = np.roll(p, -1, axis=0) - p
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    normals = np.column_stack([edges[:, 1], -edges[:, 0]]) * (1.0 if area > 0 else -1.0)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    vertex = normals + np.roll(normals, 1, axis=0)
    vertex /= np.maximum(np.linalg.norm(vertex, axis=1, keepdims=True), 1e-12)
    return p + distance * vertex


def fixed_point(points: np.ndarray) -> np.ndarray:
    """Pixel coordinates to cv2 drawing vertices with :data:`SHIFT` fractional bits."""
    return np.rint(np.asarray(points) * (1 << SHIFT)).astype(np.int32)


def draw_supersampled(image: np.ndarray, box: tuple[int, int, int, int], shapes: list[tuple[np.ndarray, tuple]], factor: int) -> None:
    """Paint opaque polygons (raw pixel coordinates, painter's order) into ``image[box]`` in place with
    ``factor`` x ``factor`` supersampling: the patch is upsampled (nearest), the polygons filled at the
    high resolution and the patch box-averaged back (INTER_AREA), which is exact area coverage up to
    the 1/``factor`` px grid. cv2.fillPoly fills pixels whose centres lie on the boundary as well,
    which makes shapes 0.5 high-resolution px too large; the outlines are moved inward by that much."""
    x0, y0, x1, y1 = box
    patch = image[y0:y1, x0:x1]
    high = cv2.resize(patch, None, fx=factor, fy=factor, interpolation=cv2.INTER_NEAREST)
    # Low-resolution pixel centre i covers high-resolution centres factor*i .. factor*i + factor-1.
    shift = np.array([x0, y0], float)
    for polygon, color in shapes:
        high_polygon = (polygon - shift) * factor + 0.5 * (factor - 1)
        cv2.fillPoly(high, [fixed_point(offset_polygon(high_polygon, -0.5))], color, cv2.LINE_8, SHIFT)
    image[y0:y1, x0:x1] = cv2.resize(high, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)


def blur_kernel(displacement: np.ndarray, samples: int = 33) -> np.ndarray | None:
    """Normalized linear motion-blur kernel for an image displacement (px) during the exposure,
    centred (so edges stay at the mid-exposure position); None when shorter than 0.25 px."""
    length = float(np.hypot(*displacement))
    if length < 0.25:
        return None
    radius = int(np.ceil(0.5 * length)) + 1
    size = 2 * radius + 1
    kernel = np.zeros((size, size), np.float32)
    for s in np.linspace(-0.5, 0.5, max(samples, int(4 * length))):
        x, y = radius + s * displacement[0], radius + s * displacement[1]
        ix, iy = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - ix, y - iy
        kernel[iy, ix] += (1 - fx) * (1 - fy)
        kernel[iy, ix + 1] += fx * (1 - fy)
        kernel[iy + 1, ix] += (1 - fx) * fy
        kernel[iy + 1, ix + 1] += fx * fy
    return kernel / kernel.sum()
