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
from fgloc.base.geometry.conics import (
    EllipseParameters, are_ellipses, conic_to_ellipse, conics_to_ellipses, fit_ellipses_batched, normalize_conics,
    sampson_distances_batched,
)
from vision.ellipse.kernels import refine_all
from vision.ellipse.sampling import ImageData, bilinear, bilinear_many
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


@lru_cache(maxsize=512)
def _profile_trig(count: int) -> tuple[np.ndarray, np.ndarray]:
    """``cos`` and ``sin`` of :func:`profile_angles` (cached with them)."""
    theta = profile_angles(count)
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    cos_t.flags.writeable = False
    sin_t.flags.writeable = False
    return cos_t, sin_t


@lru_cache(maxsize=256)
def _profile_grid(half_width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offsets along a profile, the mask of the searched window and the sample indices (cached per
    half width, of which a refinement uses a handful)."""
    offsets = np.arange(-half_width - 1.0, half_width + 1.0 + 1e-9, _STEP)
    # (the sample at -half_width, -half_width - 1 + 2 * 0.5, is in the window whatever the rounding
    # of that sum: without the 1e-9 a last-bit change of a small ellipse's semi-minor axis, hence of
    # any arithmetic upstream, moved it in or out and changed the refined edge)
    inner = np.abs(offsets) <= half_width + 1e-9
    index = np.arange(len(offsets))[None, :]
    for array in (offsets, inner, index):
        array.flags.writeable = False
    return offsets, inner, index


def profile_points(seeds: list[tuple[np.ndarray, EllipseParameters, Polarity]], counts: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Points at :func:`profile_angles` (``counts[i]`` of them) around each seed's ellipse and the
    unit outward normals there, stacked: the arithmetic of ``sample_ellipse`` and of the conic's
    gradient ``x C[:2, :2]^T + C[:2, 2]`` (one small product per ellipse, as alone), for all
    ellipses at once."""
    trig = [_profile_trig(c) for c in counts]
    cos_t = np.concatenate([t[0] for t in trig]) if len(seeds) > 1 else trig[0][0]
    sin_t = np.concatenate([t[1] for t in trig]) if len(seeds) > 1 else trig[0][1]
    params = np.array([[e.center[0], e.center[1], e.major, e.minor, e.angle] for _, e, _ in seeds])
    C, _ = normalize_conics(np.array([c for c, _, _ in seeds]).reshape(-1, 3, 3))
    per = np.repeat(np.arange(len(seeds)), counts)
    angle = params[:, 4]
    ca, sa = np.cos(angle)[per], np.sin(angle)[per]
    x = params[per, 2] * cos_t
    y = params[per, 3] * sin_t
    base = np.column_stack([params[per, 0] + ca * x - sa * y, params[per, 1] + sa * x + ca * y])
    bounds = np.concatenate([[0], np.cumsum(counts)]).tolist()
    normal = np.empty_like(base)
    for i in range(len(seeds)):
        normal[bounds[i] : bounds[i + 1]] = base[bounds[i] : bounds[i + 1]] @ C[i, :2, :2].T + C[i, :2, 2]
    normal /= np.sqrt(normal[:, 0] * normal[:, 0] + normal[:, 1] * normal[:, 1])[:, None]
    return base, normal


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
    return _edge_points_batch(data, [(conic, ellipse, polarity)], [half_width], contrast_threshold, max_misalignment, max_profiles)[0]


def _edge_points_batch(
    data: ImageData, seeds: list[tuple[np.ndarray, EllipseParameters, Polarity]], half_widths: list[float], contrast_threshold: float,
    max_misalignment: float, max_profiles: int,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]]:
    """:func:`edge_points_along_normals` of several ellipses, each with its own profile window
    (``half_widths``): the profiles of all are stacked, padded to the longest window, and processed
    together (each row as alone: the padding lies outside every mask; numpy's per-call overhead is
    most of the cost for one ellipse), the results split per ellipse."""
    counts = [min(max(int(round(perimeter(e))), 24), max_profiles) for _, e, _ in seeds]
    thetas = [profile_angles(c) for c in counts]
    sign_of = np.array([1.0 if p is Polarity.DARK_INSIDE else -1.0 for _, _, p in seeds])
    grids = {w: _profile_grid(float(w)) for w in dict.fromkeys(half_widths)}
    width = max(len(g[0]) for g in grids.values())
    # padded offsets (the last offset repeated: finite, and never inside a window) and windows
    window_of = {w: k for k, w in enumerate(grids)}
    padded = np.array([np.concatenate([g[0], np.full(width - len(g[0]), g[0][-1])]) for g in grids.values()])
    padded_inner = np.array([np.concatenate([g[1], np.zeros(width - len(g[1]), bool)]) for g in grids.values()])
    lengths = np.array([len(g[0]) for g in grids.values()])
    per = np.repeat(np.arange(len(seeds)), counts)
    seed_window = np.array([window_of[w] for w in half_widths])
    window = seed_window[per]
    offsets, inner, length = padded[window], padded_inner[window], lengths[window]
    base, normal = profile_points(seeds, counts)
    sign = sign_of[per]
    rows = np.arange(len(per))
    index = np.arange(width)[None, :]
    last = length - 1
    px = base[:, None, 0] + offsets * normal[:, None, 0]
    py = base[:, None, 1] + offsets * normal[:, None, 1]
    profile = sign[:, None] * bilinear(data.gray, px, py).astype(np.float64)
    derivative = np.zeros_like(profile)
    derivative[:, 1:-1] = (profile[:, 2:] - profile[:, :-2]) / (2 * _STEP)
    derivative[index >= last[:, None]] = 0.0  # the end of a shorter window, as alone
    masked = np.where(inner, derivative, -np.inf)
    k = np.argmax(masked, axis=1)
    lo = np.maximum(k - 1, 0)  # (np.clip is slow on small arrays)
    hi = np.minimum(k + 1, last)
    d0, d1, d2 = derivative[rows, lo], derivative[rows, k], derivative[rows, hi]
    curvature = d0 - 2 * d1 + d2
    interior = (k > 0) & (k < last) & inner[rows, lo] & inner[rows, hi] & (curvature < 0)
    delta = np.where(interior, 0.5 * (d0 - d2) / np.where(curvature < 0, curvature, -1.0), 0.0)
    t = offsets[rows, k] + np.minimum(np.maximum(delta, -0.5), 0.5) * _STEP
    # A blurred edge has a broad derivative peak that three samples locate poorly: take the
    # centroid of the derivative above half its maximum over the peak's own (contiguous) lobe,
    # which is the edge itself for any symmetric blur and averages the noise over the lobe.
    half = 0.5 * d1[:, None]
    below = (derivative < half) | ~inner
    # nearest sample below half maximum on each side of the peak (1 <= k <= last - 1: the window's
    # ends lie outside it and count as below), by running extremes of the below-positions
    left = np.maximum.accumulate(np.where(below, index, -1), axis=1)[rows, k - 1]
    right = np.minimum.accumulate(np.where(below, index, width)[:, ::-1], axis=1)[rows, width - 2 - k]
    lobe = (index > left[:, None]) & (index < right[:, None])
    weight = np.where(lobe, derivative - half, 0.0)
    moment = weight * offsets
    if len(grids) == 1:
        total, moment = weight.sum(axis=1), moment.sum(axis=1)
    else:  # sums over each window's own length (numpy's pairwise sums then add as for one window)
        total, summed = np.empty(len(per)), np.empty(len(per))
        for k, g in enumerate(grids.values()):
            rows_k = window == k
            total[rows_k] = weight[rows_k, : len(g[0])].sum(axis=1)
            summed[rows_k] = moment[rows_k, : len(g[0])].sum(axis=1)
        moment = summed
    broad = (right - left - 1 >= _BROAD_LOBE) & (total > 0)
    t = np.where(broad, moment / np.where(total > 0, total, 1.0), t)
    # step height across the profile, each side averaged over three samples (1 px) against noise
    contrast = (profile[rows, last - 2] + profile[rows, last - 1] + profile[rows, last]) / 3.0 - (profile[:, 0] + profile[:, 1] + profile[:, 2]) / 3.0
    points = base + t[:, None] * normal
    gx, gy = bilinear_many((data.gx, data.gy), points[:, 0], points[:, 1])
    along = sign * (gx * normal[:, 0] + gy * normal[:, 1])
    magnitude = np.hypot(gx, gy)
    aligned = along >= np.cos(max_misalignment) * magnitude
    # A profile that leaves the image measures the replicated border, not an edge.
    h, w = data.shape
    # (a profile is a straight segment: inside when both its ends are)
    x0, x1, y0, y1 = px[:, 0], px[rows, last], py[:, 0], py[rows, last]
    inside = (x0 >= 0) & (x1 >= 0) & (y0 >= 0) & (y1 >= 0) & (x0 <= w - 1) & (x1 <= w - 1) & (y0 <= h - 1) & (y1 <= h - 1)
    keep = inside & interior & (d1 > 0) & (contrast >= contrast_threshold) & aligned & (magnitude > 0)
    results = []
    first = 0
    for count, angles in zip(counts, thetas):
        span = slice(first, first + count)
        kept = keep[span]
        results.append((points[span][kept], angles[kept], contrast[span][kept], d1[span][kept], int(np.count_nonzero(inside[span])), count))
        first += count
    return results


def segment_medians(values: np.ndarray, owner: np.ndarray, count: int) -> np.ndarray:
    """``np.median`` of ``values[owner == i]`` for every ``i < count`` (0 where a set is empty); the
    same values (the middle element, or the mean of the two middle ones), by a partition of each
    set when the sets are contiguous (``owner`` ascending, as the refinement builds them), else by
    one sort of all values."""
    result = np.zeros(count)
    if len(values) == 0:
        return result
    sizes = np.bincount(owner, minlength=count)
    if np.all(owner[1:] >= owner[:-1]):
        bounds = np.concatenate([[0], np.cumsum(sizes)]).tolist()
        for i, n in enumerate(sizes.tolist()):
            if n:
                lo, hi = (n - 1) // 2, n // 2
                part = np.partition(values[bounds[i] : bounds[i + 1]], [lo, hi] if lo != hi else lo)
                result[i] = (part[lo] + part[hi]) / 2.0
        return result
    order = np.lexsort((values, owner))
    ordered = values[order]
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    present = sizes > 0
    lo = (first + (sizes - 1) // 2)[present]
    hi = (first + sizes // 2)[present]
    result[present] = (ordered[lo] + ordered[hi]) / 2.0
    return result


def _robust_fits(point_sets: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Robust fit of each point set: fit, drop points beyond 2.5 robust sigmas (never closer than
    the floor), refit, a few times; (conic, inlier mask) or None. Edge points where a rope or a gap
    meets the ring lie pixels off the ellipse and go in the first passes. The sets still iterating
    are fitted together in each pass (each exactly through its own passes)."""
    results: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(point_sets)
    inliers = [np.ones(len(p), bool) for p in point_sets]
    conics: list[np.ndarray | None] = [None] * len(point_sets)
    active = list(range(len(point_sets)))
    for _ in range(_ROBUST_PASSES):
        active = [i for i in active if np.count_nonzero(inliers[i]) >= 6]
        if not active:
            break
        fitted, ok = fit_ellipses_batched([point_sets[i][inliers[i]] for i in active])
        ok &= are_ellipses(fitted)
        kept = [i for i, good in zip(active, ok) if good]
        if not kept:
            active = []
            break
        fitted = fitted[ok]
        sizes = [len(point_sets[i]) for i in kept]
        owner = np.repeat(np.arange(len(kept)), sizes)
        residual = sampson_distances_batched(fitted, np.concatenate([point_sets[i] for i in kept]), owner)
        old = np.concatenate([inliers[i] for i in kept])
        sigma = 1.4826 * segment_medians(residual[old], owner[old], len(kept))
        new = residual <= np.maximum(2.5 * sigma, _MIN_INLIER_THRESHOLD)[owner]
        changed = np.bincount(owner[new != old], minlength=len(kept)) > 0
        bounds = np.concatenate([[0], np.cumsum(sizes)]).tolist()
        active = []
        for m, i in enumerate(kept):
            conics[i] = fitted[m]
            if changed[m]:
                inliers[i] = new[bounds[m] : bounds[m + 1]]
                active.append(i)
            else:
                results[i] = (fitted[m], inliers[i])
    for i in active:  # passes used up: the last fit with the inliers it selected
        results[i] = (conics[i], inliers[i])
    return results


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


def _inside_fractions(ellipses: list[EllipseParameters], shape: tuple[int, int], max_profiles: int) -> np.ndarray:
    """Fraction of each ellipse's profile points (at the count of a full pass) inside the image. A
    profile counts as seen only when its whole window is inside, so this bounds the fraction of
    seen profiles from above for the same ellipse."""
    counts = [min(max(int(round(perimeter(e))), 24), max_profiles) for e in ellipses]
    trig = [_profile_trig(c) for c in counts]
    cos_t = np.concatenate([t[0] for t in trig])
    sin_t = np.concatenate([t[1] for t in trig])
    params = np.array([[e.center[0], e.center[1], e.major, e.minor, e.angle] for e in ellipses])
    per = np.repeat(np.arange(len(ellipses)), counts)
    ca, sa = np.cos(params[per, 4]), np.sin(params[per, 4])
    x = params[per, 2] * cos_t
    y = params[per, 3] * sin_t
    u = params[per, 0] + ca * x - sa * y
    v = params[per, 1] + sa * x + ca * y
    h, w = shape
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    return np.bincount(per, weights=inside, minlength=len(ellipses)) / np.asarray(counts)


def refine_ellipses(
    data: ImageData, seeds: list[tuple[np.ndarray, EllipseParameters, Polarity]], config: DetectorConfig, contrast_threshold: float,
    min_inside_fraction: float = 0.0,
) -> list[RefinedEllipse | None]:
    """:func:`refine_ellipse` of several ellipses (conic, its parameters, polarity) at once, each
    through exactly its own passes: the compiled kernel :func:`vision.ellipse.kernels.refine_all`
    (one call for all seeds), the arithmetic of :func:`refine_ellipses_reference` element by
    element (the same edges and fits to rounding). ``min_inside_fraction``: an ellipse whose fit
    after a pass leaves less than this fraction of its perimeter inside the image is given up
    (None) instead of refined further."""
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


def refine_ellipses_reference(
    data: ImageData, seeds: list[tuple[np.ndarray, EllipseParameters, Polarity]], config: DetectorConfig, contrast_threshold: float,
    min_inside_fraction: float = 0.0,
) -> list[RefinedEllipse | None]:
    """The numpy formulation of :func:`refine_ellipses` (the reference the compiled kernel is
    tested against): :func:`refine_ellipse` of several ellipses (conic, its parameters, polarity) at once: each
    goes through exactly its own passes, but the profiles of all ellipses in the same pass with the
    same window are sampled and searched together, and their robust fits run together.
    ``min_inside_fraction``: an ellipse whose fit after a pass leaves less than this fraction of
    its perimeter inside the image is given up (None) instead of refined further (validation
    rejects such an ellipse: :attr:`DetectorConfig.min_inside_fraction`)."""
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
        half_widths = [float(min(max(min(nominal, 0.3 * ellipses[i].minor), 1.0), config.profile_half_width)) for i in running]
        # The first, wide pass only has to bring the ellipse within the narrow window: fewer profiles.
        found = _edge_points_batch(
            data, [(conics[i], ellipses[i], seeds[i][2]) for i in running], half_widths, contrast_threshold,
            config.max_gradient_misalignment, _FIRST_PASS_PROFILES if iteration == 0 else _MAX_SAMPLES,
        )
        passes = dict(zip(running, found))
        # One ring edge has one step height (black to white, slowly shaded); a rope or body edge next
        # to it has another, and is dropped here before it can bias the fit.
        contrasts = [passes[i][2] for i in running]
        typical = segment_medians(np.concatenate(contrasts), np.repeat(np.arange(len(running)), [len(c) for c in contrasts]), len(running))
        candidates, point_sets, kept_data = [], [], []
        for m, i in enumerate(running):
            points, angles, contrast, peak, count, profiles = passes[i]
            same_step = (contrast >= _STEP_RANGE[0] * typical[m]) & (contrast <= _STEP_RANGE[1] * typical[m])
            if np.count_nonzero(same_step) < max(6, config.min_support * count):
                alive[i] = False  # cannot pass validation: do not spend more passes on it
                continue
            candidates.append(i)
            point_sets.append(points[same_step])
            kept_data.append((angles[same_step], contrast[same_step], peak[same_step], count, profiles))
        fits = _robust_fits(point_sets)
        good = [m for m, fit in enumerate(fits) if fit is not None]
        for m, fit in enumerate(fits):
            if fit is None:
                alive[candidates[m]] = False
        new_ellipses = conics_to_ellipses(np.array([fits[m][0] for m in good]).reshape(-1, 3, 3))
        still = []
        for m, new_ellipse in zip(good, new_ellipses):
            i = candidates[m]
            if new_ellipse is None:
                alive[i] = False
                continue
            new_conic, inliers = fits[m]
            angles, contrast, peak, count, profiles = kept_data[m]
            last[i] = (new_conic, new_ellipse, point_sets[m][inliers], count, profiles, angles[inliers], contrast[inliers], peak[inliers])
            ellipse = ellipses[i]
            moved = np.hypot(new_ellipse.center[0] - ellipse.center[0], new_ellipse.center[1] - ellipse.center[1])
            conics[i], ellipses[i] = new_conic, new_ellipse
            if not (iteration > 0 and moved < 0.02):  # else converged: a next pass would move the centre by far less than its noise
                still.append(i)
        if min_inside_fraction > 0.0 and still and iteration + 1 < config.refine_iterations:
            # Border-cut ellipses (a neighbour marker half outside a patch) would be refined in
            # full only to fail validation's visibility test; the fit after a pass is close to the
            # final one, and this bound ignores the profile windows (which validation's count
            # includes), so it gives up only on ellipses well outside.
            visible = _inside_fractions([ellipses[i] for i in still], data.shape, _MAX_SAMPLES)
            for i, fraction in zip(list(still), visible):
                if fraction < min_inside_fraction:
                    alive[i] = False
                    still.remove(i)
        running = sorted(still)
    done = [i for i in range(len(seeds)) if alive[i] and last[i] is not None]
    results: list[RefinedEllipse | None] = [None] * len(seeds)
    if not done:
        return results
    sizes = [len(last[i][2]) for i in done]
    owner = np.repeat(np.arange(len(done)), sizes)
    residual = sampson_distances_batched(np.array([last[i][0] for i in done]), np.concatenate([last[i][2] for i in done]), owner)
    rms = np.sqrt(np.bincount(owner, weights=residual**2, minlength=len(done)) / np.maximum(sizes, 1))
    contrast = segment_medians(np.concatenate([last[i][6] for i in done]), owner, len(done))
    peak = segment_medians(np.concatenate([last[i][7] for i in done]), owner, len(done))
    for m, i in enumerate(done):
        new_conic, new_ellipse, inlier_points, count, profiles, inlier_angles, _, _ = last[i]
        results[i] = RefinedEllipse(
            new_conic, new_ellipse, inlier_points, count, profiles, inlier_angles, float(rms[m]), float(contrast[m]), float(peak[m]),
        )
    return results
