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

from fgloc.errors import GeometryError
from fgloc.geometry.conics import EllipseParameters, conic_to_ellipse, is_ellipse, normalize_conic, sample_ellipse
from fgloc.geometry.conics import fit_ellipse, sampson_distances
from vision.ellipse.sampling import ImageData, bilinear
from vision.ellipse.types import DetectorConfig, Polarity

_STEP = 0.5  # px between profile samples
_MIN_INLIER_THRESHOLD = 0.2  # px: never reject points closer than this to the fit
_ROBUST_PASSES = 3
_FIRST_PASS_PROFILES = 96
_BROAD_LOBE = 3  # samples above half maximum from which the centroid replaces the parabola
_STEP_RANGE = (0.65, 1.5)  # accepted edge step heights, relative to the ellipse's median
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


@lru_cache(maxsize=256)
def _profile_grid(half_width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offsets along a profile, the mask of the searched window and the sample indices (cached per
    half width, of which a refinement uses a handful)."""
    offsets = np.arange(-half_width - 1.0, half_width + 1.0 + 1e-9, _STEP)
    inner = np.abs(offsets) <= half_width
    index = np.arange(len(offsets))[None, :]
    for array in (offsets, inner, index):
        array.flags.writeable = False
    return offsets, inner, index


def edge_points_along_normals(
    data: ImageData, conic: np.ndarray, polarity: Polarity, half_width: float, contrast_threshold: float, max_misalignment: float,
    max_profiles: int = _MAX_SAMPLES, ellipse: EllipseParameters | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Subpixel gradient-maximum edge points along the normals of an ellipse: (points (K, 2),
    parametric angles (K,), contrast (K,), peak derivative (K,), number of profiles sampled inside
    the image, number of profiles in all). ``ellipse``: the parameters of ``conic`` when the caller
    has them already (saves converting again)."""
    if ellipse is None:
        ellipse = conic_to_ellipse(conic)
    return _edge_points_batch(data, [(conic, ellipse, polarity)], half_width, contrast_threshold, max_misalignment, max_profiles)[0]


def _edge_points_batch(
    data: ImageData, seeds: list[tuple[np.ndarray, EllipseParameters, Polarity]], half_width: float, contrast_threshold: float,
    max_misalignment: float, max_profiles: int,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]]:
    """:func:`edge_points_along_normals` of several ellipses with one profile window: the profiles of
    all are stacked and processed together (each row exactly as alone; numpy's per-call overhead
    is most of the cost for one ellipse), the results split per ellipse."""
    counts, thetas, bases, normals, signs = [], [], [], [], []
    for conic, ellipse, polarity in seeds:
        count = min(max(int(round(perimeter(ellipse))), 24), max_profiles)
        theta = profile_angles(count)
        base = sample_ellipse(ellipse, theta)
        C = normalize_conic(conic)
        normal = base @ C[:2, :2].T + C[:2, 2]  # gradient of the quadratic form: outward (inside < 0)
        normal /= np.sqrt(normal[:, 0] * normal[:, 0] + normal[:, 1] * normal[:, 1])[:, None]
        counts.append(count)
        thetas.append(theta)
        bases.append(base)
        normals.append(normal)
        signs.append(1.0 if polarity is Polarity.DARK_INSIDE else -1.0)
    if len(seeds) == 1:
        base, normal, sign = bases[0], normals[0], signs[0]
    else:
        base, normal = np.concatenate(bases), np.concatenate(normals)
        sign = np.repeat(np.array(signs), counts)[:, None]
    offsets, inner, index = _profile_grid(float(half_width))
    px = base[:, None, 0] + offsets[None, :] * normal[:, None, 0]
    py = base[:, None, 1] + offsets[None, :] * normal[:, None, 1]
    profile = sign * bilinear(data.gray, px, py).astype(np.float64)
    derivative = np.zeros_like(profile)
    derivative[:, 1:-1] = (profile[:, 2:] - profile[:, :-2]) / (2 * _STEP)
    masked = np.where(inner[None, :], derivative, -np.inf)
    k = np.argmax(masked, axis=1)
    rows = np.arange(len(k))
    lo = np.maximum(k - 1, 0)  # (np.clip is slow on small arrays)
    hi = np.minimum(k + 1, len(offsets) - 1)
    d0, d1, d2 = derivative[rows, lo], derivative[rows, k], derivative[rows, hi]
    curvature = d0 - 2 * d1 + d2
    interior = (k > 0) & (k < len(offsets) - 1) & inner[lo] & inner[hi] & (curvature < 0)
    delta = np.where(interior, 0.5 * (d0 - d2) / np.where(curvature < 0, curvature, -1.0), 0.0)
    t = offsets[k] + np.minimum(np.maximum(delta, -0.5), 0.5) * _STEP
    # A blurred edge has a broad derivative peak that three samples locate poorly: take the
    # centroid of the derivative above half its maximum over the peak's own (contiguous) lobe,
    # which is the edge itself for any symmetric blur and averages the noise over the lobe.
    half = 0.5 * d1[:, None]
    below = (derivative < half) | ~inner[None, :]
    left = np.where(below & (index < k[:, None]), index, -1).max(axis=1)
    right = np.where(below & (index > k[:, None]), index, len(offsets)).min(axis=1)
    lobe = (index > left[:, None]) & (index < right[:, None])
    weight = np.where(lobe, derivative - half, 0.0)
    total = weight.sum(axis=1)
    broad = (right - left - 1 >= _BROAD_LOBE) & (total > 0)
    t = np.where(broad, (weight * offsets[None, :]).sum(axis=1) / np.where(total > 0, total, 1.0), t)
    # step height across the profile, each side averaged over three samples (1 px) against noise
    contrast = (profile[:, -3] + profile[:, -2] + profile[:, -1]) / 3.0 - (profile[:, 0] + profile[:, 1] + profile[:, 2]) / 3.0
    points = base + t[:, None] * normal
    gx = bilinear(data.gx, points[:, 0], points[:, 1])
    gy = bilinear(data.gy, points[:, 0], points[:, 1])
    along = (sign if len(seeds) == 1 else sign[:, 0]) * (gx * normal[:, 0] + gy * normal[:, 1])
    magnitude = np.hypot(gx, gy)
    aligned = along >= np.cos(max_misalignment) * magnitude
    # A profile that leaves the image measures the replicated border, not an edge.
    h, w = data.shape
    # (a profile is a straight segment: its extremes are its two ends)
    ends_x, ends_y = px[:, [0, -1]], py[:, [0, -1]]
    inside = (ends_x.min(axis=1) >= 0) & (ends_y.min(axis=1) >= 0) & (ends_x.max(axis=1) <= w - 1) & (ends_y.max(axis=1) <= h - 1)
    keep = inside & interior & (d1 > 0) & (contrast >= contrast_threshold) & aligned & (magnitude > 0)
    results = []
    first = 0
    for count, theta in zip(counts, thetas):
        rows = slice(first, first + count)
        kept = keep[rows]
        results.append((points[rows][kept], theta[kept], contrast[rows][kept], d1[rows][kept], int(np.count_nonzero(inside[rows])), count))
        first += count
    return results


def _robust_fit(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Fit, drop points beyond 2.5 robust sigmas (never closer than the floor), refit, a few times;
    (conic, inlier mask). Edge points where a rope or a gap meets the ring lie pixels off the
    ellipse and go in the first passes."""
    inliers = np.ones(len(points), bool)
    conic = None
    for _ in range(_ROBUST_PASSES):
        if inliers.sum() < 6:
            return None
        try:
            conic = fit_ellipse(points[inliers])
        except GeometryError:
            return None
        if not is_ellipse(conic):
            return None
        residual = sampson_distances(conic, points)
        sigma = 1.4826 * float(np.median(residual[inliers]))
        new = residual <= max(2.5 * sigma, _MIN_INLIER_THRESHOLD)
        if np.array_equal(new, inliers):
            break
        inliers = new
    return conic, inliers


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
) -> list[RefinedEllipse | None]:
    """:func:`refine_ellipse` of several ellipses (conic, its parameters, polarity) at once: each
    goes through exactly its own passes, but the profiles of all ellipses in the same pass with the
    same window are sampled and searched together."""
    conics = [seed[0] for seed in seeds]
    ellipses = [seed[1] for seed in seeds]
    last: list[tuple | None] = [None] * len(seeds)  # each one's latest fit; records are built at the end
    alive = [True] * len(seeds)  # False once refinement failed (the result is None)
    running = list(range(len(seeds)))
    for iteration in range(config.refine_iterations):
        if not running:
            break
        # Wide first (the initial fit may be off by a pixel or two), narrower once converged; never
        # so wide that the ring's other edge enters the window.
        nominal = config.profile_half_width if iteration == 0 else config.profile_half_width / (1.0 + iteration)
        windows: dict[float, list[int]] = {}
        for i in running:
            half_width = float(min(max(min(nominal, 0.3 * ellipses[i].minor), 1.0), config.profile_half_width))
            windows.setdefault(half_width, []).append(i)
        passes = {}
        for half_width, members in windows.items():
            # The first, wide pass only has to bring the ellipse within the narrow window: fewer profiles.
            found = _edge_points_batch(
                data, [(conics[i], ellipses[i], seeds[i][2]) for i in members], half_width, contrast_threshold,
                config.max_gradient_misalignment, _FIRST_PASS_PROFILES if iteration == 0 else _MAX_SAMPLES,
            )
            passes.update(zip(members, found))
        still = []
        for i in running:
            points, angles, contrast, peak, count, profiles = passes[i]
            # One ring edge has one step height (black to white, slowly shaded); a rope or body edge
            # next to it has another, and is dropped here before it can bias the fit.
            typical = float(np.median(contrast)) if len(contrast) else 0.0
            same_step = (contrast >= _STEP_RANGE[0] * typical) & (contrast <= _STEP_RANGE[1] * typical)
            points, angles, contrast, peak = points[same_step], angles[same_step], contrast[same_step], peak[same_step]
            if len(points) < max(6, config.min_support * count):
                alive[i] = False  # cannot pass validation: do not spend more passes on it
                continue
            fit = _robust_fit(points)
            if fit is None:
                alive[i] = False
                continue
            new_conic, inliers = fit
            try:
                new_ellipse = conic_to_ellipse(new_conic)
            except GeometryError:
                alive[i] = False
                continue
            last[i] = (new_conic, new_ellipse, points[inliers], count, profiles, angles[inliers], contrast[inliers], peak[inliers])
            ellipse = ellipses[i]
            moved = np.hypot(new_ellipse.center[0] - ellipse.center[0], new_ellipse.center[1] - ellipse.center[1])
            conics[i], ellipses[i] = new_conic, new_ellipse
            if not (iteration > 0 and moved < 0.02):  # else converged: a next pass would move the centre by far less than its noise
                still.append(i)
        running = still
    results: list[RefinedEllipse | None] = []
    for i in range(len(seeds)):
        if not alive[i] or last[i] is None:
            results.append(None)
            continue
        new_conic, new_ellipse, inlier_points, count, profiles, inlier_angles, contrast, peak = last[i]
        residual = sampson_distances(new_conic, inlier_points)
        results.append(RefinedEllipse(
            new_conic, new_ellipse, inlier_points, count, profiles, inlier_angles,
            float(np.sqrt(np.mean(residual**2))), float(np.median(contrast)), float(np.median(peak)),
        ))
    return results
