"""Seeded ring refinement: re-measure a tracked marker's ellipses from their previous frame.

While a marker is tracked, its ring ellipses in the next frame are close to last frame's, moved by
the correlation tracker's displacement. Instead of searching the ROI for arcs from scratch, each
ring is re-measured directly: along the outward normals of the predicted ellipse (raw, distorted
pixels) the intensity profile is sampled, the edge of the expected polarity (outer ring: dark
inside, bright outside; inner ring: the reverse) is located to sub-pixel precision at the maximum
of the directional derivative, the edge points are undistorted, and an ellipse is fitted directly
(Halir-Flusser) with two rounds of outlier rejection (the rope, glare). The result is validated
(support, residual, size change) and otherwise rejected, in which case the caller falls back to the
full arc-based detector. This costs well under a millisecond per ring instead of the detector's
tens of milliseconds, which is what keeps the pipeline at video rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from fgloc.base.errors import GeometryError
from fgloc.base.geometry.camera import Camera, LensModel
from fgloc.base.geometry.conics import conic_to_ellipse, fit_ellipse, normalize_conic, sampson_distances, theta_fit_covariance
from vision.frames import LumaFrame, pixels_in


# Distance (px) from an edge at which its two sides' intensities are read.
_STEP_REACH_PX = 2.0


@dataclass(frozen=True)
class RefineConfig:
    """``points``: edge samples per ring; ``search``: half length of each profile in units of the
    ring's radius (at least ``min_search`` px); ``step`` (px) between profile samples;
    ``min_gradient``: weakest accepted edge (grey levels per px); ``min_support``: fraction of the
    samples that must end up on the fitted ellipse; ``max_rms`` (px); ``max_size_change``: allowed
    relative change of the semi-axes from the prediction; ``min_step``: weakest accepted intensity
    step across the edge, relative to the ring's median step. ``curvature``: move each edge point
    out by the blurred curved edge's shift (:func:`curvature_shift`)."""

    points: int = 48
    search: float = 0.25
    min_search: float = 4.0
    step: float = 0.5
    min_gradient: float = 6.0
    min_support: float = 0.6
    max_rms: float = 0.5
    max_size_change: float = 0.2
    min_step: float = 0.7
    curvature: bool = True


@dataclass(frozen=True)
class RefinedRing:
    """A re-measured ring: normalized conic (undistorted px), the fraction of samples supporting it,
    the RMS Sampson residual (px) of those samples and the conic's own covariance from them
    (:func:`ring_covariance`; None when it cannot be formed)."""

    conic: np.ndarray
    support: float
    rms: float
    covariance: np.ndarray | None = None


def ring_covariance(conic: np.ndarray, edges: np.ndarray) -> np.ndarray | None:
    """The (5, 5) covariance of a ring's theta from the undistorted edge points that support its fit
    (:func:`fgloc.base.geometry.conics.theta_fit_covariance`, in their order around the ring, so
    that noise spread over neighbouring samples counts once): their count, the arc they cover and
    their scatter about the ellipse. None when the points cannot constrain it."""
    try:
        covariance, _ = theta_fit_covariance(conic, edges, ordered=True)
    except GeometryError:
        return None
    return covariance if np.all(np.isfinite(covariance)) else None


_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-14)


def undistort_pixels(camera: Camera, pixels: np.ndarray) -> np.ndarray:
    """Raw (distorted) pixels (N, 2) to undistorted pixels of ``camera.K``: OpenCV's iterative
    undistortion (``cv2.fisheye``'s for a fisheye) run to convergence (same model and result as
    :meth:`Camera.undistort_pixels` to ~1e-12 px, about 8x faster on edge-point sets)."""
    points = np.ascontiguousarray(np.asarray(pixels, float).reshape(-1, 1, 2))
    distortion = np.asarray(camera.distortion, float)
    if camera.lens is LensModel.FISHEYE_EQUIDISTANT:
        return cv2.fisheye.undistortPoints(points, camera.K, distortion, P=camera.K, criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)
    return cv2.undistortPoints(points, camera.K, distortion, None, None, camera.K, _UNDISTORT_CRITERIA).reshape(-1, 2)


def _median(values: np.ndarray) -> float:
    """``float(np.median(values))`` of a finite 1-D array, to the bit (its partition, and for an
    even count the mean of the middle two in the array's precision), without np.median's generic
    machinery: three medians per ring were a tenth of a tracked frame's time."""
    n = len(values)
    if n % 2:
        return float(np.partition(values, n // 2)[n // 2])
    part = np.partition(values, (n // 2 - 1, n // 2))
    return float((part[n // 2 - 1] + part[n // 2]) / values.dtype.type(2))


def _outline(conic: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Points (N, 2), outward unit normals (N, 2) and radii of curvature (N,) of an ellipse conic,
    and its semi-axes."""
    ellipse = conic_to_ellipse(conic)
    theta = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    ca, sa = np.cos(ellipse.angle), np.sin(ellipse.angle)
    R = np.array([[ca, -sa], [sa, ca]])
    a, b = ellipse.major, ellipse.minor
    local = np.column_stack([a * np.cos(theta), b * np.sin(theta)])
    points = local @ R.T + np.asarray(ellipse.center)
    normals = np.column_stack([np.cos(theta) / a, np.sin(theta) / b]) @ R.T
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    curvature_radius = (a * a * np.sin(theta) ** 2 + b * b * np.cos(theta) ** 2) ** 1.5 / (a * b)
    return points, normals, curvature_radius, a, b


def curvature_shift(step: np.ndarray, peak: np.ndarray, curvature_radius: np.ndarray, reach: float) -> np.ndarray:
    """How far (px) inside the true edge a blurred curved edge's derivative maximum lies:
    s^2 / (2 rho) for a blur of variance s^2 and a radius of curvature rho (a blurred disk's profile
    is, to first order, a step at R - s^2 / (2R); on rendered rings the radius error times 2R
    grows with the lens blur's variance, and the correction takes it away: benchmarks/ring_edge_bias.py).
    The variance is the ring's own, from its edges: a Gaussian-blurred step of height h has a
    derivative peak h / (s sqrt(2 pi)), and read ``reach`` px to either side of the edge it shows
    h erf(reach / (s sqrt 2)) (solved by a few fixed-point steps); the median over the ring's
    samples gives one blur per ring (the lens and the motion are smooth over it)."""
    ratio = float(np.median(step / peak))  # = s sqrt(2 pi) erf(reach / (s sqrt 2))
    sigma = ratio / np.sqrt(2.0 * np.pi)
    for _ in range(4):
        sigma = ratio / (np.sqrt(2.0 * np.pi) * max(math.erf(reach / (sigma * np.sqrt(2.0))), 0.5))
    return sigma * sigma / (2.0 * curvature_radius)


def refine_ring(
    image: np.ndarray | LumaFrame,
    conic: np.ndarray,
    shift: tuple[float, float],
    dark_inside: bool,
    camera: Camera,
    config: RefineConfig = RefineConfig(),
) -> RefinedRing | None:
    """Re-measure one ring edge in a grey full-resolution raw ``image`` (an array, or a
    :class:`vision.frames.LumaFrame`, converted only along the search lines).

    ``conic``: the ring's previous conic (undistorted px); ``shift``: the marker's predicted raw
    pixel displacement since; ``dark_inside``: True for the outer edge of a ring marker. Returns
    None when the edge is not found convincingly (see module doc)."""
    try:
        points_u, normals, curvature_radius, major, minor = _outline(normalize_conic(conic), config.points)
    except GeometryError:
        return None
    # Move the outline to the raw image: distort the points (normals barely change under mild
    # distortion; a slightly tilted search line still crosses the edge on the edge).
    points = camera.distort_pixels(points_u) + np.asarray(shift, float)
    radius = np.sqrt(major * minor)
    half = max(config.min_search, config.search * radius)
    offsets = np.arange(-half, half + 1e-9, config.step)
    coordinates = points[:, None, :] + offsets[None, :, None] * normals[:, None, :]
    map_x, map_y = coordinates[..., 0].astype(np.float32), coordinates[..., 1].astype(np.float32)
    # (bilinear samples read the pixel below and the one after each coordinate)
    image = pixels_in(image, float(map_x.min()) - 1.0, float(map_y.min()) - 1.0, float(map_x.max()) + 2.0, float(map_y.max()) + 2.0)
    profiles = cv2.remap(
        image,
        map_x,
        map_y,
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    ).astype(np.float32)
    derivative = np.diff(profiles, axis=1) / config.step  # along the outward normal
    if not dark_inside:
        derivative = -derivative
    k = np.argmax(derivative, axis=1)
    peak = derivative[np.arange(len(k)), k]
    inner = (k > 0) & (k < derivative.shape[1] - 1)
    # Step height across the edge, 2 px to either side of it (the white plate around a marker is
    # only a few px wide, so the profile's ends may lie on the bird or the ground). Where the rope
    # (or glare) covers the ring, one side is neither ring black nor plate white and the step is
    # small, however sharp the rope's own edge is; such samples are dropped.
    reach = max(int(round(_STEP_REACH_PX / config.step)), 1)
    index = np.arange(len(k))
    outside = profiles[index, np.minimum(k + 1 + reach, profiles.shape[1] - 1)]
    inside = profiles[index, np.maximum(k - reach, 0)]
    step = (outside - inside) if dark_inside else (inside - outside)
    strong = inner & (peak >= max(config.min_gradient, 0.35 * _median(peak))) & (step >= config.min_step * _median(step))
    if strong.sum() < 6:
        return None
    rows = np.flatnonzero(strong)
    kk = k[rows]
    left, centre, right = derivative[rows, kk - 1], derivative[rows, kk], derivative[rows, kk + 1]
    denominator = left - 2.0 * centre + right
    delta = np.where(np.abs(denominator) > 1e-9, 0.5 * (left - right) / np.where(np.abs(denominator) > 1e-9, denominator, 1.0), 0.0)
    # Derivative sample j sits between profile samples j and j+1.
    position = offsets[0] + (kk + 0.5 + np.clip(delta, -0.5, 0.5)) * config.step
    if config.curvature:
        # The normals point away from the ring's centre for both polarities.
        position = position + curvature_shift(step[rows], peak[rows], curvature_radius[rows], (reach + 0.5) * config.step)
    edges = points[rows] + position[:, None] * normals[rows]
    edges = undistort_pixels(camera, edges)
    keep = np.ones(len(edges), bool)
    fitted = None
    for _ in range(2):
        if keep.sum() < 6:
            return None
        try:
            fitted = fit_ellipse(edges[keep])
        except GeometryError:
            return None
        distance = sampson_distances(fitted, edges)
        spread = 1.4826 * _median(distance[keep])
        keep = distance <= max(3.0 * spread, 0.35)
    try:
        fitted_ellipse = conic_to_ellipse(fitted)
    except GeometryError:
        return None
    support = float(keep.sum()) / config.points
    rms = float(np.sqrt(np.mean(sampson_distances(fitted, edges[keep]) ** 2)))
    change = max(abs(fitted_ellipse.major / major - 1.0), abs(fitted_ellipse.minor / minor - 1.0))
    if support < config.min_support or rms > config.max_rms or change > config.max_size_change:
        return None
    return RefinedRing(normalize_conic(fitted), support, rms, ring_covariance(fitted, edges[keep]))
