"""The camera of a flight: intrinsics ``K``, a lens model and its distortion, in pure numpy.

Two lens models (:class:`LensModel`), as OpenCV and Kalibr define them:

- ``PINHOLE_RADTAN``: OpenCV's ``(k1, k2, p1, p2, k3)`` radial-tangential model (Kalibr
  ``pinhole-radtan`` with ``k3 = 0``);
- ``FISHEYE_EQUIDISTANT``: ``cv2.fisheye``'s ``(k1, k2, k3, k4)``, Kalibr ``pinhole-equidistant``:
  a ray at angle ``theta`` from the axis lands at ``theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8)``.

``distort`` maps normalized undistorted coordinates (``x/z, y/z``) to normalized distorted ones;
``undistort_normalized`` inverts it (radtan: OpenCV's fixed point refined by Newton steps; fisheye:
Newton on the scalar ``theta_d(theta)``), accurate to well below 1e-6 px wherever the model is
invertible. Everything downstream of the camera (conics, fixes, factors) lives in undistorted
pixels of ``K``, so the lens model enters only where raw image pixels are met: the simulator,
the renderer, vision's edge points and the rolling-shutter row.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from fgloc.base.errors import GeometryError


class LensModel(str, Enum):
    """Lens model of a camera; the value is flight.yaml's ``camera.model`` (absent: pinhole)."""

    PINHOLE_RADTAN = "pinhole"
    FISHEYE_EQUIDISTANT = "fisheye"

    @property
    def coefficients(self) -> int:
        """Number of distortion coefficients of the model."""
        return 5 if self is LensModel.PINHOLE_RADTAN else 4


# Beyond this angle from the optical axis (rad) a ray has no undistorted (perspective) image.
_MAX_THETA = 0.5 * np.pi - 1e-6


@dataclass(frozen=True)
class Camera:
    """Intrinsics ``K`` (3x3), lens model and its distortion coefficients, image size (px)."""

    K: np.ndarray
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    width: int = 2704
    height: int = 1520
    lens: LensModel = LensModel.PINHOLE_RADTAN

    def __post_init__(self) -> None:
        if np.size(self.distortion) != self.lens.coefficients:
            raise GeometryError(f"the {self.lens.value} model has {self.lens.coefficients} distortion coefficients, not {np.size(self.distortion)}")

    def distort(self, normalized: np.ndarray) -> np.ndarray:
        """Apply lens distortion to (N, 2) normalized undistorted coordinates."""
        if self.lens is LensModel.FISHEYE_EQUIDISTANT:
            return _equidistant_distort(np.asarray(self.distortion, float), np.asarray(normalized, float))
        k1, k2, p1, p2, k3 = np.asarray(self.distortion, dtype=float)
        x, y = normalized[:, 0], normalized[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.column_stack([xd, yd])

    def distortion_jacobian(self, normalized: np.ndarray) -> np.ndarray:
        """(N, 2, 2) Jacobian of :meth:`distort` at (N, 2) normalized undistorted coordinates."""
        if self.lens is LensModel.FISHEYE_EQUIDISTANT:
            return _equidistant_jacobian(np.asarray(self.distortion, float), np.asarray(normalized, float))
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
        """Invert :meth:`distort` on (N, 2) normalized distorted coordinates. Radtan: OpenCV's
        fixed-point iteration for a start, then Newton steps, which keep full precision toward the
        image corners where the fixed point converges slowly under stronger distortion. Fisheye:
        Newton on ``theta_d(theta)``; NaN where no ray in front of the camera maps there. Where the
        model has no inverse (beyond the radius at which it folds back) the result is meaningless."""
        distorted = np.asarray(distorted, dtype=float)
        if self.lens is LensModel.FISHEYE_EQUIDISTANT:
            return _equidistant_undistort(np.asarray(self.distortion, float), distorted)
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


# The name of the record before it had a lens model; code written against it keeps importing.
PinholeCamera = Camera


def _theta_d(D: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Equidistant ``theta_d(theta)`` and its derivative ``d theta_d / d theta``."""
    t2 = theta * theta
    poly = 1.0 + t2 * (D[0] + t2 * (D[1] + t2 * (D[2] + t2 * D[3])))
    dpoly = 1.0 + t2 * (3.0 * D[0] + t2 * (5.0 * D[1] + t2 * (7.0 * D[2] + t2 * 9.0 * D[3])))
    return theta * poly, dpoly


def _equidistant_distort(D: np.ndarray, normalized: np.ndarray) -> np.ndarray:
    """``cv2.fisheye``'s distortion of normalized coordinates: scale ``theta_d / r`` along the ray."""
    r = np.hypot(normalized[:, 0], normalized[:, 1])
    theta = np.arctan(r)
    theta_d, _ = _theta_d(D, theta)
    scale = np.where(r > 1e-12, theta_d / np.where(r > 1e-12, r, 1.0), 1.0)
    return normalized * scale[:, None]


def _equidistant_jacobian(D: np.ndarray, normalized: np.ndarray) -> np.ndarray:
    """(N, 2, 2) Jacobian of the equidistant distortion ``s(r) x``: ``s I + (s'(r) / r) x x^T``."""
    r = np.hypot(normalized[:, 0], normalized[:, 1])
    theta = np.arctan(r)
    theta_d, dtheta_d = _theta_d(D, theta)
    small = r < 1e-8
    safe_r = np.where(small, 1.0, r)
    s = np.where(small, 1.0, theta_d / safe_r)
    # s'(r) = (theta_d'(theta) / (1 + r^2) - s) / r; near the axis s'(r) / r tends to
    # 2 k1 - 2/3 (the cancellation error above it is O(1e-16 / r^2), harmless times x x^T = O(r^2)).
    ds_over_r = np.where(small, 2.0 * D[0] - 2.0 / 3.0, (dtheta_d / (1.0 + r * r) - s) / (safe_r * safe_r))
    J = s[:, None, None] * np.eye(2)[None] + ds_over_r[:, None, None] * normalized[:, :, None] * normalized[:, None, :]
    return J


def _equidistant_undistort(D: np.ndarray, distorted: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_equidistant_distort`: Newton on ``theta_d(theta) = |x_d|`` from
    ``theta = theta_d``, then ``r = tan theta``. NaN where no angle below 90 deg maps to ``|x_d|``
    (outside the lens's image circle) or where ``theta_d`` is not monotonic up to the root."""
    rd = np.hypot(distorted[:, 0], distorted[:, 1])
    theta = np.minimum(rd, _MAX_THETA)
    for _ in range(30):
        value, slope = _theta_d(D, theta)
        step = (value - rd) / np.where(slope > 1e-12, slope, 1e-12)
        theta = np.clip(theta - step, 0.0, _MAX_THETA)
        if np.all(np.abs(step) < 1e-15):
            break
    value, slope = _theta_d(D, theta)
    ok = (np.abs(value - rd) <= 1e-12 * np.maximum(1.0, rd)) & (slope > 0.0) & (theta < _MAX_THETA)
    r = np.tan(theta)
    scale = np.where(rd > 1e-12, r / np.where(rd > 1e-12, rd, 1.0), 1.0)
    out = distorted * scale[:, None]
    out[~ok] = np.nan
    return out


def intrinsics_from_fov(
    width: int, height: int, horizontal_fov: float, lens: LensModel = LensModel.PINHOLE_RADTAN, distortion: np.ndarray | None = None
) -> np.ndarray:
    """A square-pixel ``K`` with the principal point at the image centre and the given HFOV (rad):
    the image's half width is ``f tan(hfov / 2)`` through a pinhole (distortion ignored, as the
    mild radtan terms barely move the edge) and ``f theta_d(hfov / 2)`` through an equidistant fisheye."""
    if lens is LensModel.FISHEYE_EQUIDISTANT:
        D = np.zeros(4) if distortion is None else np.asarray(distortion, float)
        focal = 0.5 * width / float(_theta_d(D, np.array([0.5 * horizontal_fov]))[0][0])
    else:
        focal = 0.5 * width / np.tan(0.5 * horizontal_fov)
    return np.array([[focal, 0.0, 0.5 * (width - 1)], [0.0, focal, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])
