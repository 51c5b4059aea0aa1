"""Rendered calibration boards: images of a planar chessboard or circle grid seen by a camera whose intrinsics are
known exactly (pinhole with OpenCV's radial-tangential distortion, or the equidistant fisheye model
of ``cv2.fisheye``), with defocus blur and sensor noise; the ground truth the camera calibration is
scored against (tests/test_calibration.py, benchmarks/bench_calibration.py).

Each pixel is traced backwards: its ray (distortion undone by fgloc.base.geometry.camera, whose
models the tests check against OpenCV's) meets the board plane through the inverse homography, and
the board there is box filtered over the pixel's footprint (the
anti-aliasing a sensor gives, without the edge quantization of sub-pixel sampling).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.base.geometry.camera import Camera, LensModel



@dataclass(frozen=True)
class TrueCamera:
    """The camera the boards are seen through: lens model, ``K``, distortion, image size. Its
    rays and projection are :class:`fgloc.base.geometry.camera.Camera`'s, while the calibration
    fits with OpenCV's models (``cv2.calibrateCamera``, ``cv2.fisheye.projectPoints``): the two
    implementations check each other."""

    model: LensModel
    K: np.ndarray
    distortion: np.ndarray
    width: int
    height: int

    @property
    def camera(self) -> Camera:
        return Camera(np.asarray(self.K, float), np.asarray(self.distortion, float), self.width, self.height, self.model)

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) raw pixels to normalized undistorted coordinates (N, 2)."""
        camera = self.camera
        return camera.undistort_normalized(camera.pixels_to_normalized(np.asarray(pixels, float).reshape(-1, 2)))

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points to raw pixels (N, 2)."""
        return self.camera.project(np.asarray(points, float).reshape(-1, 3))


@dataclass(frozen=True)
class Chessboard:
    """``columns`` x ``rows`` inner corners, ``square`` (m); a white margin of one square around."""

    columns: int
    rows: int
    square: float

    def corners(self) -> np.ndarray:
        """(rows*columns, 3) inner corners in the board frame, row by row (OpenCV's order)."""
        x, y = np.meshgrid(np.arange(1, self.columns + 1), np.arange(1, self.rows + 1))
        return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]) * self.square

    def shade(self, xy: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """Grey level (0..1) of pixels whose centres see board coordinates ``xy`` (N, 2) and whose
        area covers ``footprint`` (N, 2) board units along x and y: black and white squares, box
        filtered over the pixel (a linear ramp across each edge, symmetric, so no edge moves), a
        white margin of one square, grey beyond."""
        x, y = xy[:, 0], xy[:, 1]
        q = self.square
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = np.clip(np.sin(np.pi * x / q) * q / (np.pi * footprint[:, 0]), -1.0, 1.0)
            sy = np.clip(np.sin(np.pi * y / q) * q / (np.pi * footprint[:, 1]), -1.0, 1.0)
        inside = (x >= 0) & (x <= (self.columns + 1) * q) & (y >= 0) & (y <= (self.rows + 1) * q)
        margin = (x >= -q) & (x <= (self.columns + 2) * q) & (y >= -q) & (y <= (self.rows + 2) * q)
        return np.where(inside, 0.5 - 0.45 * sx * sy, np.where(margin, 0.95, 0.45))


@dataclass(frozen=True)
class CircleGrid:
    """A symmetric grid of ``columns`` x ``rows`` black discs (diameter ``diameter`` times the
    centre spacing ``square``, m) on white, a margin of one spacing around; with ``hole`` > 0 each
    disc has a white hole of that diameter (times ``square``): a ring grid. The centres are the
    points ``cv2.findCirclesGrid`` finds as the blobs' centroids (which perspective shifts slightly
    off the projected centres: part of what the calibration test measures), and the ring grid's
    detector (vision.calibration) from its two ellipses."""

    columns: int
    rows: int
    square: float
    diameter: float = 0.5
    hole: float = 0.0

    def corners(self) -> np.ndarray:
        """(rows*columns, 3) disc centres in the board frame, row by row (OpenCV's order)."""
        x, y = np.meshgrid(np.arange(1, self.columns + 1), np.arange(1, self.rows + 1))
        return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]) * self.square

    def shade(self, xy: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """Grey level (0..1) as :meth:`Chessboard.shade`: each disc's edge a linear ramp over the
        pixel's footprint (symmetric, so the disc keeps its size), white margin, grey beyond."""
        q = self.square
        x, y = xy[:, 0] / q, xy[:, 1] / q
        i = np.clip(np.rint(x), 1, self.columns)
        j = np.clip(np.rint(y), 1, self.rows)
        distance = np.hypot(x - i, y - j) * q  # to the nearest disc centre (m)
        width = np.maximum(np.hypot(footprint[:, 0], footprint[:, 1]) / np.sqrt(2.0), 1e-12)
        coverage = np.clip(0.5 - (distance - 0.5 * self.diameter * q) / width, 0.0, 1.0)
        if self.hole > 0.0:
            coverage = coverage - np.clip(0.5 - (distance - 0.5 * self.hole * q) / width, 0.0, 1.0)
        inside = (xy[:, 0] >= 0) & (xy[:, 0] <= (self.columns + 1) * q) & (xy[:, 1] >= 0) & (xy[:, 1] <= (self.rows + 1) * q)
        margin = (xy[:, 0] >= -q) & (xy[:, 0] <= (self.columns + 2) * q) & (xy[:, 1] >= -q) & (xy[:, 1] <= (self.rows + 2) * q)
        return np.where(inside, 0.95 - 0.9 * coverage, np.where(margin, 0.95, 0.45))


class BoardRenderer:
    """Renders views of boards by one camera; the rays of its pixel centres are computed once,
    since undoing the distortion is the costly part."""

    def __init__(self, camera: TrueCamera):
        self.camera = camera
        u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
        rays = camera.rays(np.column_stack([u.ravel(), v.ravel()]))
        self.rays = np.column_stack([rays, np.ones(len(rays))])

    def render(self, board: Chessboard | CircleGrid, R_CW: np.ndarray, t_CW: np.ndarray, blur: float, noise: float, rng: np.random.Generator) -> np.ndarray:
        """8-bit grey image of the board at pose (R_CW, t_CW) (board frame W to camera C); ``blur``:
        Gaussian sigma (px), ``noise``: sigma of additive noise (grey levels)."""
        camera = self.camera
        H_inv = np.linalg.inv(np.column_stack([R_CW[:, 0], R_CW[:, 1], t_CW]))
        board_h = self.rays @ H_inv.T
        front = board_h[:, 2] > 0
        xy = board_h[:, :2] / np.where(front, board_h[:, 2], 1.0)[:, None]
        grid = xy.reshape(camera.height, camera.width, 2)
        d_du, d_dv = np.gradient(grid, axis=1), np.gradient(grid, axis=0)
        footprint = (np.abs(d_du) + np.abs(d_dv)).reshape(-1, 2)  # the pixel's extent along board x and y
        image = np.where(front, board.shade(xy, footprint), 0.45).reshape(camera.height, camera.width) * 255.0
        if blur > 0:
            image = cv2.GaussianBlur(image, (0, 0), blur)
        image = image + rng.normal(0.0, noise, image.shape)
        return np.clip(np.round(image), 0, 255).astype(np.uint8)


def spread_poses(camera: TrueCamera, board: Chessboard | CircleGrid, count: int, rng: np.random.Generator, fill: float = 0.35,
                 max_tilt_deg: float = 40.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` board poses whose corners lie inside the image, their centres spread over a grid
    of image cells (corners to centre) and tilted up to ``max_tilt_deg`` about random axes."""
    cells = int(np.ceil(np.sqrt(count)))
    poses = []
    centre = board.corners().mean(axis=0)
    width = board.square * (board.columns + 1)
    focal = camera.K[0, 0]
    distance = focal * width / (fill * camera.width)
    attempts = 0
    while len(poses) < count:
        attempts += 1
        if attempts > 200 * count:
            raise ValueError("cannot place the board inside the image: make it smaller (fill) or the tilt milder")
        k = len(poses)
        low, span = 0.5 * fill + 0.03, 1.0 - fill - 0.06
        cu = low + span * (k % cells + rng.uniform(0.1, 0.9)) / cells
        cv_ = low + span * ((k // cells) % cells + rng.uniform(0.1, 0.9)) / cells
        axis = rng.normal(size=3)
        axis[2] *= 0.3
        R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.radians(rng.uniform(10.0, max_tilt_deg))).as_matrix()
        R = R @ Rotation.from_euler("z", rng.uniform(-0.4, 0.4)).as_matrix()
        target = np.array([(cu * camera.width - camera.K[0, 2]) / focal, (cv_ * camera.height - camera.K[1, 2]) / focal, 1.0])
        depth = distance * rng.uniform(0.8, 1.2)
        t = target * depth - R @ centre
        points = board.corners() @ R.T + t
        if np.any(points[:, 2] < 0.05):
            continue
        pixels = camera.project(points)
        margin = 8.0
        if np.all((pixels[:, 0] > margin) & (pixels[:, 0] < camera.width - margin) & (pixels[:, 1] > margin) & (pixels[:, 1] < camera.height - margin)):
            poses.append((R, t))
    return poses
