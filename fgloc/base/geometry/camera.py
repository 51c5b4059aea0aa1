"""Pinhole camera with OpenCV's radial-tangential distortion, in pure numpy.

Distortion coefficients are OpenCV's ``(k1, k2, p1, p2, k3)``. ``distort`` maps normalized
undistorted coordinates to normalized distorted ones; ``undistort_pixels`` inverts it by fixed-point
iteration (as ``cv2.undistortPoints`` does) refined by Newton steps, accurate to well below 1e-6 px
wherever the distortion model is invertible.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class LensModel(str, Enum):
    """Camera models of calibration: OpenCV's pinhole with ``(k1, k2, p1, p2, k3)`` (the flight
    format's, :class:`PinholeCamera`) and the equidistant fisheye of ``cv2.fisheye``
    ``(k1, k2, k3, k4)`` (calibration and rendering only so far; docs/real-flights.md)."""

    PINHOLE = "pinhole"
    FISHEYE = "fisheye"


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics ``K`` (3x3), distortion ``(k1, k2, p1, p2, k3)``, image size (px)."""

    K: np.ndarray
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    width: int = 2704
    height: int = 1520

    def distort(self, normalized: np.ndarray) -> np.ndarray:
        """Apply lens distortion to (N, 2) normalized undistorted coordinates."""
        k1, k2, p1, p2, k3 = np.asarray(self.distortion, dtype=float)
        x, y = normalized[:, 0], normalized[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.column_stack([xd, yd])

    def distortion_jacobian(self, normalized: np.ndarray) -> np.ndarray:
        """(N, 2, 2) Jacobian of :meth:`distort` at (N, 2) normalized undistorted coordinates."""
        k1, k2, p1, p2, k3 = np.asarray(self.distortion, dtype=float)
        x, y = normalized[:, 0], normalized[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        slope = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
        cross = 2.0 * x * y * slope + 2.0 * p1 * x + 2.0 * p2 * y
        J = np.empty((len(x), 2, 2))
        J[:, 0, 0] = radial + 2.0 * x * x * slope + 2.0 * p1 * y + 6.0 * p2 * x
        J[:, 0, 1] = cross
        J[:, 1, 0] = cross
        J[:, 1, 1] = radial + 2.0 * y * y * slope + 6.0 * p1 * y + 2.0 * p2 * x
        return J

    def undistort_normalized(self, distorted: np.ndarray, iterations: int = 20) -> np.ndarray:
        """Invert :meth:`distort` on (N, 2) normalized distorted coordinates: OpenCV's fixed-point
        iteration for a start, then Newton steps, which keep full precision toward the image corners
        where the fixed point converges slowly under stronger distortion. Where the model has no
        inverse (beyond the radius at which it folds back) the result is meaningless."""
        distorted = np.asarray(distorted, dtype=float)
        k1, k2, p1, p2, k3 = np.asarray(self.distortion, dtype=float)
        xd, yd = distorted[:, 0], distorted[:, 1]
        x, y = xd.copy(), yd.copy()
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x = (xd - dx) / radial
            y = (yd - dy) / radial
        estimate = np.column_stack([x, y])
        residual = self.distort(estimate) - distorted
        # Mild distortion converges in the fixed point already (1e-13); refine only the rest.
        pending = np.flatnonzero(np.sum(residual**2, axis=1) > 1e-26)
        if len(pending):
            estimate[pending] = self._newton_undistort(distorted[pending], estimate[pending], residual[pending])
        return estimate

    def _newton_undistort(self, distorted: np.ndarray, estimate: np.ndarray, residual: np.ndarray) -> np.ndarray:
        """Newton refinement of :meth:`undistort_normalized` for the points the fixed point left
        unconverged (strong distortion, image corners)."""
        # Under strong pincushion the fixed point can diverge; start from the better of it and xd.
        start_residual = self.distort(distorted) - distorted
        worse = ~(np.sum(residual**2, axis=1) <= np.sum(start_residual**2, axis=1))
        estimate = np.where(worse[:, None], distorted, estimate)
        residual = np.where(worse[:, None], start_residual, residual)
        for _ in range(12):
            J = self.distortion_jacobian(estimate)
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            usable = np.abs(det) > 1e-12
            safe = np.where(usable, det, 1.0)
            step = np.column_stack(
                [
                    (J[:, 1, 1] * residual[:, 0] - J[:, 0, 1] * residual[:, 1]) / safe,
                    (J[:, 0, 0] * residual[:, 1] - J[:, 1, 0] * residual[:, 0]) / safe,
                ]
            )
            step = np.where(usable[:, None], step, 0.0)
            improved = np.zeros(len(estimate), dtype=bool)
            # Backtracking: the longest of 1, 1/2, 1/4, 1/8 that lowers the residual, so a point
            # already solved stays put and a poor start still converges.
            for fraction in (1.0, 0.5, 0.25, 0.125):
                candidate = estimate - fraction * step
                candidate_residual = self.distort(candidate) - distorted
                better = ~improved & (np.sum(candidate_residual**2, axis=1) < np.sum(residual**2, axis=1))
                estimate = np.where(better[:, None], candidate, estimate)
                residual = np.where(better[:, None], candidate_residual, residual)
                improved |= better
            if not improved.any():
                break
        return estimate

    def pixels_to_normalized(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) pixels (no distortion involved) to normalized coordinates via ``K^-1``."""
        fx, fy, cx, cy, s = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2], self.K[0, 1]
        y = (pixels[:, 1] - cy) / fy
        x = (pixels[:, 0] - cx - s * y) / fx
        return np.column_stack([x, y])

    def normalized_to_pixels(self, normalized: np.ndarray) -> np.ndarray:
        """(N, 2) normalized coordinates to pixels via ``K``."""
        h = np.column_stack([normalized, np.ones(len(normalized))]) @ self.K.T
        return h[:, :2]

    def undistort_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted (raw image) pixels to undistorted pixels of the same ``K``."""
        pixels = np.atleast_2d(np.asarray(pixels, dtype=float))
        return self.normalized_to_pixels(self.undistort_normalized(self.pixels_to_normalized(pixels)))

    def distort_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """Undistorted pixels to distorted (raw image) pixels."""
        pixels = np.atleast_2d(np.asarray(pixels, dtype=float))
        return self.normalized_to_pixels(self.distort(self.pixels_to_normalized(pixels)))

    def project(self, points_camera: np.ndarray, distorted: bool = True) -> np.ndarray:
        """Project (N, 3) camera-frame points to (N, 2) pixels (raw image when ``distorted``)."""
        points_camera = np.atleast_2d(np.asarray(points_camera, dtype=float))
        normalized = points_camera[:, :2] / points_camera[:, 2:3]
        if distorted:
            normalized = self.distort(normalized)
        return self.normalized_to_pixels(normalized)

    def contains(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of (N, 2) pixels inside the image with a margin (px)."""
        return (
            (pixels[:, 0] >= margin)
            & (pixels[:, 0] <= self.width - 1 - margin)
            & (pixels[:, 1] >= margin)
            & (pixels[:, 1] <= self.height - 1 - margin)
        )


def intrinsics_from_fov(width: int, height: int, horizontal_fov: float) -> np.ndarray:
    """A square-pixel ``K`` with the principal point at the image centre and the given HFOV (rad)."""
    focal = 0.5 * width / np.tan(0.5 * horizontal_fov)
    return np.array([[focal, 0.0, 0.5 * (width - 1)], [0.0, focal, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])
