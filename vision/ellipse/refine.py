"""Subpixel refinement of a detected ellipse on edge points found along its normals.

The detector's first fit comes from LSD ridge points, good to a few tenths of a pixel. For the
~0.1 px the sensor fusion needs, the image is resampled (bilinear) along the normal of the current
ellipse at about one point per pixel of perimeter; along each profile the directional derivative
with the expected polarity is maximised and the maximum located by parabolic interpolation
(gradient-maximum edge, as Canny's non-maximum suppression but along the model's normal). Points
are kept only where the step across the profile has the contrast of a real edge and the 2D
gradient there agrees in direction with the normal, which drops profiles that hit a rope edge or a
gap. The ellipse is refitted (Halir-Flusser) with robust rejection of outliers by Sampson distance,
and the whole is iterated with a shrinking window.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fgloc.base.errors import GeometryError
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, normalize_conics
from vision.ellipse.kernels import ellipse_profile_points, refine_all
from vision.ellipse.sampling import ImageData
from vision.ellipse.types import DetectorConfig, Polarity

_FIRST_PASS_PROFILES = 96  # the first, wide pass only has to bring the ellipse within the narrow window
_MAX_SAMPLES = 400  # profiles around a large ellipse: its centre noise is far below 0.01 px then


@dataclass(frozen=True)
class RefinedEllipse:
    """The refined conic (patch pixel coordinates), its inlier edge points (same coordinates, as
    measured in the image, i.e. still distorted), the number of profiles sampled inside the image
    (the part of the ellipse that can be seen at all) and in all, the parametric
    angles of the inliers, the RMS Sampson residual of the inliers, the median edge contrast (gray
    levels across the profile) and the median peak directional derivative (gray levels / px)."""

    conic: np.ndarray
    ellipse: EllipseParameters
    points: np.ndarray
    samples: int
    profiles: int
    inlier_angles: np.ndarray
    rms: float
    contrast: float
    peak_gradient: float


def perimeter(ellipse: EllipseParameters) -> float:
    """Ramanujan's approximation of the perimeter (px)."""
    a, b = ellipse.major, ellipse.minor
    return float(np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b))))


@lru_cache(maxsize=512)
def profile_angles(count: int) -> np.ndarray:
    """Parametric angles of ``count`` profiles around an ellipse (cached: a few hundred counts occur)."""
    theta = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    theta.flags.writeable = False
    return theta


@lru_cache(maxsize=512)
def _profile_trig(count: int) -> tuple[np.ndarray, np.ndarray]:
    """``cos`` and ``sin`` of :func:`profile_angles` (cached with them)."""
    theta = profile_angles(count)
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    cos_t.flags.writeable = False
    sin_t.flags.writeable = False
    return cos_t, sin_t


def profile_points(seeds: list[tuple[np.ndarray, EllipseParameters, Polarity]], counts: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Points at :func:`profile_angles` (``counts[i]`` of them) around each seed's ellipse and the
    unit outward normals there, stacked: the arithmetic of ``sample_ellipse`` and of the conic's
    gradient ``x C[:2, :2]^T + C[:2, 2]``, for all ellipses in one compiled call
    (:func:`vision.ellipse.kernels.ellipse_profile_points`; the cosines and sines of the angles
    from numpy, as before)."""
    trig = [_profile_trig(c) for c in counts]
    cos_t = np.concatenate([t[0] for t in trig]) if len(seeds) > 1 else trig[0][0]
    sin_t = np.concatenate([t[1] for t in trig]) if len(seeds) > 1 else trig[0][1]
    params = np.array([[e.center[0], e.center[1], e.major, e.minor, e.angle] for _, e, _ in seeds])
    C, _ = normalize_conics(np.array([c for c, _, _ in seeds]).reshape(-1, 3, 3))
    starts = np.zeros(len(seeds) + 1, np.int64)
    np.cumsum(counts, out=starts[1:])
    return ellipse_profile_points(params, np.cos(params[:, 4]), np.sin(params[:, 4]), np.ascontiguousarray(C, dtype=np.float64), cos_t, sin_t, starts)


def refine_ellipse(
    data: ImageData, conic: np.ndarray, polarity: Polarity, config: DetectorConfig, contrast_threshold: float,
    ellipse: EllipseParameters | None = None,
) -> RefinedEllipse | None:
    """Iterated subpixel refinement of one ellipse; None when too few edge points support it.
    ``ellipse``: the parameters of ``conic`` when the caller has them already."""
    if ellipse is None:
        try:
            ellipse = conic_to_ellipse(conic)
        except GeometryError:
            return None
    return refine_ellipses(data, [(conic, ellipse, polarity)], config, contrast_threshold)[0]


def refine_ellipses(
    data: ImageData, seeds: list[tuple[np.ndarray, EllipseParameters, Polarity]], config: DetectorConfig, contrast_threshold: float,
    min_inside_fraction: float = 0.0,
) -> list[RefinedEllipse | None]:
    """:func:`refine_ellipse` of several ellipses (conic, its parameters, polarity) at once, each
    through exactly its own passes: the compiled kernel :func:`vision.ellipse.kernels.refine_all`
    (one call for all seeds; its oracle, one ellipse at a time, is tests/oracles/ellipse.py: the
    same edges and fits to rounding). ``min_inside_fraction``: an ellipse whose fit after a pass
    leaves less than this fraction of its perimeter inside the image is given up (None) instead of
    refined further (validation rejects such an ellipse: :attr:`DetectorConfig.min_inside_fraction`)."""
    if not seeds:
        return []
    conics = np.array([np.asarray(c, dtype=float) for c, _, _ in seeds]).reshape(-1, 3, 3)
    params = np.array([[e.center[0], e.center[1], e.major, e.minor, e.angle] for _, e, _ in seeds], dtype=float)
    signs = np.array([1.0 if p is Polarity.DARK_INSIDE else -1.0 for _, _, p in seeds])
    ok, conic, fitted, n_inliers, points, angles, counts, stats = refine_all(
        data.gray, data.gx, data.gy, conics, params, signs, int(config.refine_iterations), float(config.profile_half_width),
        float(contrast_threshold), float(np.cos(config.max_gradient_misalignment)), float(config.min_support),
        float(min_inside_fraction), _FIRST_PASS_PROFILES, _MAX_SAMPLES,
    )
    results: list[RefinedEllipse | None] = [None] * len(seeds)
    for i in np.flatnonzero(ok).tolist():
        n = int(n_inliers[i])
        cx, cy, major, minor, angle = fitted[i].tolist()
        rms, contrast, peak = stats[i].tolist()
        results[i] = RefinedEllipse(
            conic[i], EllipseParameters((cx, cy), major, minor, angle), points[i, :n], int(counts[i, 0]), int(counts[i, 1]),
            angles[i, :n], rms, contrast, peak,
        )
    return results
