"""Oracles of the ellipse detector's compiled kernels (:mod:`vision.ellipse.kernels`).

- :func:`analyse_segments`: ridge points, PCA straightness and parabola of each LSD segment
  (kernel ``segment_ridges``, behind :func:`vision.ellipse.segments.analyse_segments`).
- :func:`group_and_fit`: the grouping of arcs, one query arc at a time (kernel ``group_arcs``,
  behind :func:`vision.ellipse.grouping.group_and_fit`).
- :func:`scale_responses`: the partner search's response of scaled ellipses (kernel
  ``scaled_ellipse_responses``, behind :func:`vision.ellipse.partner.scale_responses`).
- :func:`refine_ellipses`: the iterated subpixel refinement, one ellipse at a time (kernel
  ``refine_all``, behind :func:`vision.ellipse.refine.refine_ellipses`).
- :func:`span_angles`: Yuen's span angle of arcs in Python floats (kernel ``arc_spans``, behind
  :func:`vision.ellipse.span.span_angles`).
- :func:`chain_segments`: Canny chains by raster scans of every pixel (kernel ``chain_segments``).
- :func:`quick_supports`: the fast validation before refinement, numpy over all points (kernel
  ``quick_support_counts``, behind :func:`vision.ellipse.validation.quick_supports`).
- :func:`mean_shift`: the candidates' mean shift in numpy, with a KD-tree above 64 points (kernel
  ``mean_shift_labels``, behind :func:`vision.ellipse.clustering.mean_shift`).

Every fit is :func:`fgloc.base.geometry.conics.fit_ellipse`, the one reference Halir-Flusser fit.
The constants below are the definition: a kernel that changes one must change it here too.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from fgloc.base.errors import GeometryError
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, ellipse_to_conic, fit_ellipse, is_ellipse, normalize_conic, sample_ellipse, sampson_distances
from vision.ellipse.arcs import Arc, ArcSet
from vision.ellipse.grouping import Candidate
from vision.ellipse.refine import RefinedEllipse, perimeter
from vision.ellipse.sampling import ImageData, bilinear, bilinear_many
from vision.ellipse.segments import ACROSS, F_CRIT, SegmentSet, bending, empty_segments, orient_segments
from vision.ellipse.types import DetectorConfig, Polarity

# Grouping
REGION_TOLERANCE = 1.0  # px: ridge noise at the arc ends
COVERAGE_BINS = 72
# Refinement
STEP = 0.5  # px between profile samples
FIRST_PASS_PROFILES = 96
MAX_PROFILES = 400
BROAD_LOBE = 3  # samples above half maximum from which the lobe centroid replaces the parabola
STEP_RANGE = (0.65, 1.5)  # accepted edge step heights, relative to the ellipse's median
ROBUST_PASSES = 3
MIN_INLIER_THRESHOLD = 0.2  # px


# --------------------------------------------------------------------------------------------
# Segments


def analyse_segments(lines: np.ndarray, data: ImageData, config: DetectorConfig, min_strength: float = 0.0) -> SegmentSet:
    """:func:`vision.ellipse.segments.analyse_segments`, one segment at a time."""
    oriented = orient_segments(lines, data, config)
    if oriented is None:
        return empty_segments()
    rows = zip(oriented.p0, oriented.p1, oriented.direction, oriented.length, oriented.right)
    kept = [one for one in (_segment(*row, data, config, min_strength) for row in rows) if one is not None]
    if not kept:
        return empty_segments()
    columns = list(zip(*kept))
    points = columns.pop(4)
    p0, p1, direction, length, strength, ratio, ratio_limit, a, tangent0, tangent1 = (np.array(column) for column in columns)
    counts = [len(p) for p in points]
    curved, side, curvature = bending(ratio, ratio_limit, a)
    return SegmentSet(
        p0, p1, direction, length, ratio, ratio_limit, curved, side, curvature, tangent0, tangent1, strength,
        np.concatenate(points), np.repeat(np.arange(len(kept)), counts), np.concatenate([[0], np.cumsum(counts)]),
    )


def _segment(p0, p1, direction, length, right, data: ImageData, config: DetectorConfig, min_strength: float):
    """One oriented segment's ridge and statistics, or None when it is weaker than ``min_strength``."""
    # Ridge: at ~1 px steps along the segment, the squared positive gradient across it weights a
    # centroid of the offsets.
    count = max(math.ceil(length) + 1, 3)
    s = np.arange(count) / (count - 1.0) * length
    base = p0 + s[:, None] * direction
    px = base[:, None, 0] + ACROSS[None, :] * right[0]
    py = base[:, None, 1] + ACROSS[None, :] * right[1]
    gx, gy = bilinear_many((data.gx, data.gy), px, py)
    g = gx * right[0] + gy * right[1]
    strength = _sum(g.max(axis=1)) / count  # mean peak gradient across the segment
    if min_strength > 0.0 and not strength >= min_strength:
        return None
    w = np.maximum(g, 0.0) ** 2
    wsum = w.sum(axis=1)
    valid = wsum > 1e-9
    offset = np.where(valid, (w * ACROSS).sum(axis=1) / np.maximum(wsum, 1e-12), 0.0)
    weight = np.where(valid, np.sqrt(wsum), 0.0)
    points = base + offset[:, None] * right

    # Weighted covariance in the segment's own frame (sc along from its middle, offset across).
    sc = s - 0.5 * length
    W = max(_sum(weight), 1e-12)
    ms, mo = _sum(weight * sc) / W, _sum(weight * offset) / W
    ds, do = sc - ms, offset - mo
    css, coo, cso = _sum(weight * ds * ds) / W, _sum(weight * do * do) / W, _sum(weight * ds * do) / W
    half_trace = 0.5 * (css + coo)
    root = math.sqrt(max(0.25 * (css - coo) ** 2 + cso * cso, 0.0))
    l1, l2 = half_trace + root, max(half_trace - root, 1e-12)

    # Weighted parabola offset = a sc^2 + b sc + c: curvature, end tangents and the edge noise.
    S = [_sum(weight * sc**k) for k in range(5)]
    T = [_sum(weight * offset * sc**k) for k in range(3)]
    A = np.array([[S[4], S[3], S[2]], [S[3], S[2], S[1]], [S[2], S[1], S[0]]]) + np.eye(3) * 1e-9 * max(S[0], 1.0)
    a, b, c = np.linalg.solve(A, [T[2], T[1], T[0]])
    residual = offset - (a * sc * sc + b * sc + c)
    sigma2 = _sum(weight * residual * residual) / W
    ratio_limit = l1 / (sigma2 * (1.0 + F_CRIT / max(count - 3.0, 1.0)) + 4.0 * config.min_sagitta**2 / 45.0)

    def tangent(at: float) -> np.ndarray:
        t = direction + (2.0 * a * at + b) * right
        return t / np.linalg.norm(t)

    return p0, p1, direction, length, points, strength, l1 / l2, ratio_limit, a, tangent(-0.5 * length), tangent(0.5 * length)


def _sum(values: np.ndarray) -> float:
    """Sum in index order, products associated as written: the kernel's arithmetic (numpy's
    pairwise sum rounds differently, and the ratio's small eigenvalue is a difference)."""
    return float(np.add.accumulate(values)[-1])


# --------------------------------------------------------------------------------------------
# Grouping


def group_and_fit(arc_set: ArcSet, config: DetectorConfig, shape: tuple[int, int]) -> list[Candidate]:
    """:func:`vision.ellipse.grouping.group_and_fit`, one query arc at a time: arcs by decreasing
    span start groups; a group takes compatible arcs (mutual region constraint), largest span
    first, while the joint fit stays consistent; a salient ellipse absorbs every free arc of its
    polarity lying on it. (On the arcs as records, one per arc.)"""
    arcs = list(arc_set)
    n = len(arcs)
    spans = np.array([a.span for a in arcs])
    order = [int(k) for k in np.argsort(-spans)]
    rank = {arc: r for r, arc in enumerate(order)}
    queries = [q for q in order[: config.max_queries] if spans[q] >= config.min_query_span]
    consumed = [False] * n
    candidates: list[Candidate] = []
    for query in queries:
        if consumed[query]:
            continue
        group = [query]
        points = arcs[query].points
        fit = _fit_checked(points, config, shape) if spans[query] >= config.min_group_span else None
        if fit is not None and fit[2] > config.max_group_rms:
            fit = None
        partners = sorted((j for j in range(n) if _compatible(arcs, query, j) and not consumed[j]), key=rank.get)[: config.max_candidates_per_arc]
        far = None  # partner -> far from the current fit, measured once per fit
        for j in partners:
            if not all(_compatible(arcs, g, j) for g in group[1:]):
                continue
            if fit is not None:  # with a usable ellipse, an arc far from it is not worth a trial fit
                if far is None:
                    far = {p: _mean_distance(fit[0], arcs[p].points) > 4.0 * config.prune_distance for p in partners}
                if far[j]:
                    continue
            trial_points = np.concatenate([points, arcs[j].points])
            trial = _fit_checked(trial_points, config, shape)
            if trial is None or trial[2] > config.max_group_rms:
                continue
            if _mean_distance(trial[0], arcs[j].points) > config.prune_distance:
                continue  # the new arc must itself lie on the joint ellipse
            group.append(j)
            points, fit, far = trial_points, trial, None
        if fit is None:
            continue
        conic, ellipse, rms = fit
        coverage = _coverage(ellipse, points)
        if coverage < config.min_group_span:
            continue
        if coverage >= config.salient_span:
            extra = [
                a for a in range(n)
                if not consumed[a] and arcs[a].side == arcs[query].side and a not in group
                and _mean_distance(conic, arcs[a].points) <= config.prune_distance
            ]
            if extra:
                group += extra
                points = np.concatenate([points] + [arcs[a].points for a in extra])
                refit = _fit_checked(points, config, shape)
                if refit is not None:
                    conic, ellipse, rms = refit
                    coverage = _coverage(ellipse, points)
            for a in group:
                consumed[a] = True
        candidates.append(Candidate(conic, ellipse, arcs[query].polarity, tuple(group), points, coverage, rms))
    return candidates


def _in_region(arcs: list[Arc], i: int, j: int) -> bool:
    """Both ends of arc j on the inner side of the tangent lines at both ends of arc i."""
    a, b = arcs[i], arcs[j]
    return all(
        normal[0] * (end[0] - origin[0]) + normal[1] * (end[1] - origin[1]) >= -REGION_TOLERANCE
        for origin, normal in ((a.start, a.inward0), (a.end, a.inward1))
        for end in (b.start, b.end)
    )


def _compatible(arcs: list[Arc], i: int, j: int) -> bool:
    """The mutual region constraint: same polarity, each arc in the other's region."""
    return i != j and arcs[i].side == arcs[j].side and _in_region(arcs, i, j) and _in_region(arcs, j, i)


def _mean_distance(conic: np.ndarray, points: np.ndarray) -> float:
    return float(np.mean(sampson_distances(conic, points)))


def _fit_checked(points: np.ndarray, config: DetectorConfig, shape: tuple[int, int]):
    """(conic, parameters, RMS Sampson distance) of the direct fit, or None when the points give no
    ellipse a patch of this shape can hold."""
    if len(points) < 6:
        return None
    try:
        conic = fit_ellipse(points)
        if not is_ellipse(conic):
            return None
        e = conic_to_ellipse(conic)
    except GeometryError:
        return None
    h, w = shape
    if (
        e.minor < config.min_semi_minor or e.major < config.min_semi_major or e.minor < config.min_axis_ratio * e.major
        or e.major > 1.5 * np.hypot(h, w) or not -e.major <= e.center[0] <= w + e.major or not -e.major <= e.center[1] <= h + e.major
    ):
        return None
    return conic, e, math.sqrt(np.mean(sampson_distances(conic, points) ** 2))


def _coverage(ellipse: EllipseParameters, points: np.ndarray) -> float:
    """Angle (rad) of the ellipse covered by the points, in its parametric angle, in 5-degree bins."""
    ca, sa = math.cos(ellipse.angle), math.sin(ellipse.angle)
    dx, dy = points[:, 0] - ellipse.center[0], points[:, 1] - ellipse.center[1]
    x = (ca * dx + sa * dy) / ellipse.major
    y = (-sa * dx + ca * dy) / ellipse.minor
    bins = ((np.arctan2(y, x) + np.pi) / (2 * np.pi) * COVERAGE_BINS).astype(int) % COVERAGE_BINS
    return len(np.unique(bins)) * 2 * np.pi / COVERAGE_BINS


# --------------------------------------------------------------------------------------------
# Refinement


def refine_ellipses(
    data: ImageData, seeds: list[tuple[np.ndarray, EllipseParameters, Polarity]], config: DetectorConfig, contrast_threshold: float,
    min_inside_fraction: float = 0.0,
) -> list[RefinedEllipse | None]:
    """:func:`vision.ellipse.refine.refine_ellipses`, one ellipse at a time."""
    return [_refine(data, conic, ellipse, polarity, config, contrast_threshold, min_inside_fraction) for conic, ellipse, polarity in seeds]


def _refine(data: ImageData, conic, ellipse: EllipseParameters, polarity: Polarity, config: DetectorConfig, contrast_threshold: float,
            min_inside_fraction: float) -> RefinedEllipse | None:
    """Edge points along the normals, the edges of the ring's own step height, a robust fit; again
    with a narrower window until the centre stops moving; None when the support is too small, the
    fit fails, or (``min_inside_fraction``) the ellipse is mostly outside the image."""
    last = None
    for iteration in range(config.refine_iterations):
        # Wide first (the seed may be off by a pixel or two), then narrower; never so wide that the
        # ring's other edge enters the window. The first pass needs fewer profiles.
        nominal = config.profile_half_width if iteration == 0 else config.profile_half_width / (1.0 + iteration)
        half_width = min(max(min(nominal, 0.3 * ellipse.minor), 1.0), config.profile_half_width)
        count = _profile_count(ellipse, FIRST_PASS_PROFILES if iteration == 0 else MAX_PROFILES)
        points, angles, contrast, peak, inside = _edge_points(data, conic, ellipse, polarity, half_width, count, contrast_threshold, config)
        typical = np.median(contrast) if len(contrast) else 0.0
        same = (contrast >= STEP_RANGE[0] * typical) & (contrast <= STEP_RANGE[1] * typical)
        if np.count_nonzero(same) < max(6, config.min_support * inside):
            return None
        points, angles, contrast, peak = points[same], angles[same], contrast[same], peak[same]
        fit = _robust_fit(points)
        if fit is None:
            return None
        new_conic, inliers = fit
        try:
            new_ellipse = conic_to_ellipse(new_conic)
        except GeometryError:
            return None
        last = (points[inliers], angles[inliers], contrast[inliers], peak[inliers], inside, count)
        moved = math.hypot(new_ellipse.center[0] - ellipse.center[0], new_ellipse.center[1] - ellipse.center[1])
        conic, ellipse = new_conic, new_ellipse
        if iteration > 0 and moved < 0.02:
            break  # converged
        if min_inside_fraction > 0.0 and iteration + 1 < config.refine_iterations and _inside_fraction(ellipse, data.shape) < min_inside_fraction:
            return None
    if last is None:
        return None
    points, angles, contrast, peak, inside, count = last
    rms = math.sqrt(np.mean(sampson_distances(conic, points) ** 2)) if len(points) else 0.0
    median = lambda values: float(np.median(values)) if len(values) else 0.0  # noqa: E731
    return RefinedEllipse(conic, ellipse, points, inside, count, angles, rms, median(contrast), median(peak))


def _profile_count(ellipse: EllipseParameters, most: int) -> int:
    """About one profile per pixel of perimeter."""
    return min(max(int(round(perimeter(ellipse))), 24), most)


def _edge_points(data: ImageData, conic, ellipse: EllipseParameters, polarity: Polarity, half_width: float, count: int,
                 contrast_threshold: float, config: DetectorConfig):
    """Gradient-maximum edge points along ``count`` normals of one ellipse: (points, parametric
    angles, contrasts, peak derivatives) of the profiles kept, and the number of profiles lying
    inside the image."""
    sign = 1.0 if polarity is Polarity.DARK_INSIDE else -1.0
    theta = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    ca, sa = math.cos(ellipse.angle), math.sin(ellipse.angle)
    x, y = ellipse.major * np.cos(theta), ellipse.minor * np.sin(theta)
    base = np.column_stack([ellipse.center[0] + ca * x - sa * y, ellipse.center[1] + sa * x + ca * y])
    C = normalize_conic(conic)
    normal = base @ C[:2, :2].T + C[:2, 2]
    normal /= np.sqrt(normal[:, 0] ** 2 + normal[:, 1] ** 2)[:, None]
    offsets = np.arange(-half_width - 1.0, half_width + 1.0 + 1e-9, STEP)
    window = np.abs(offsets) <= half_width + 1e-9  # (the 1e-9: the end samples are in, whatever the rounding)
    last = len(offsets) - 1
    px = base[:, None, 0] + offsets * normal[:, None, 0]
    py = base[:, None, 1] + offsets * normal[:, None, 1]
    profiles = sign * bilinear(data.gray, px, py).astype(np.float64)
    h, w = data.shape
    kept, inside_count = [], 0
    for r in range(count):
        if not (0 <= min(px[r, 0], px[r, last]) and max(px[r, 0], px[r, last]) <= w - 1
                and 0 <= min(py[r, 0], py[r, last]) and max(py[r, 0], py[r, last]) <= h - 1):
            continue  # a profile leaving the image measures the replicated border
        inside_count += 1
        profile = profiles[r]
        derivative = np.zeros(len(offsets))
        derivative[1:-1] = (profile[2:] - profile[:-2]) / (2 * STEP)
        k = int(np.argmax(np.where(window, derivative, -np.inf)))
        if not (0 < k < last and window[k - 1] and window[k + 1]):
            continue
        d0, d1, d2 = derivative[k - 1], derivative[k], derivative[k + 1]
        curvature = d0 - 2 * d1 + d2
        if not (curvature < 0 and d1 > 0):
            continue
        contrast = (profile[last - 2] + profile[last - 1] + profile[last]) / 3.0 - (profile[0] + profile[1] + profile[2]) / 3.0
        if not contrast >= contrast_threshold:
            continue
        t = offsets[k] + min(max(0.5 * (d0 - d2) / curvature, -0.5), 0.5) * STEP  # parabola through the peak
        # A blurred edge has a broad peak: the centroid of the derivative above half maximum over
        # the peak's own lobe locates it better.
        below = (derivative < 0.5 * d1) | ~window
        left = max([j for j in range(k) if below[j]], default=-1)
        right = min([j for j in range(k + 1, len(offsets)) if below[j]], default=len(offsets))
        lobe = slice(left + 1, right)
        weight = derivative[lobe] - 0.5 * d1
        if right - left - 1 >= BROAD_LOBE and weight.sum() > 0:
            t = float((weight * offsets[lobe]).sum() / weight.sum())
        point = base[r] + t * normal[r]
        gx, gy = (float(v[0]) for v in bilinear_many((data.gx, data.gy), point[:1], point[1:]))
        along = sign * (gx * normal[r, 0] + gy * normal[r, 1])
        magnitude = float(np.float32(math.hypot(gx, gy)))
        if not (magnitude > 0 and along >= float(np.cos(config.max_gradient_misalignment)) * magnitude):
            continue  # the 2D gradient disagrees with the normal: a rope or a gap
        kept.append((point, theta[r], contrast, d1))
    if not kept:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0), inside_count
    points, angles, contrasts, peaks = zip(*kept)
    return np.array(points), np.array(angles), np.array(contrasts), np.array(peaks), inside_count


def _robust_fit(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Fit, keep the points within 2.5 robust sigmas of Sampson distance (never closer than the
    floor), refit, until the inliers stop changing or the passes are used up; (conic, inlier
    mask) or None. The edge points where a rope or a gap meets the ring go in the first passes."""
    inliers = np.ones(len(points), bool)
    conic = None
    for _ in range(ROBUST_PASSES):
        if np.count_nonzero(inliers) < 6:
            return None
        try:
            conic = fit_ellipse(points[inliers])
        except GeometryError:
            return None
        if not is_ellipse(conic):
            return None
        residual = sampson_distances(conic, points)
        limit = max(2.5 * (1.4826 * np.median(residual[inliers])), MIN_INLIER_THRESHOLD)
        new = residual <= limit
        if np.array_equal(new, inliers):
            break
        inliers = new
    return conic, inliers


def _inside_fraction(ellipse: EllipseParameters, shape: tuple[int, int]) -> float:
    """Fraction of the ellipse's profile points (at a full pass's count) inside the image."""
    count = _profile_count(ellipse, MAX_PROFILES)
    theta = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    ca, sa = math.cos(ellipse.angle), math.sin(ellipse.angle)
    x, y = ellipse.major * np.cos(theta), ellipse.minor * np.sin(theta)
    u, v = ellipse.center[0] + ca * x - sa * y, ellipse.center[1] + sa * x + ca * y
    h, w = shape
    return float(np.mean((u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)))


# --------------------------------------------------------------------------------------------
# Partner search

PARTNER_POINTS = 64


def scale_responses(data: ImageData, requests: list[tuple[EllipseParameters, np.ndarray, Polarity]]) -> list[np.ndarray]:
    """:func:`vision.ellipse.partner.scale_responses` (kernel ``scaled_ellipse_responses``) in numpy, one
    request at a time (the image sampled once for all)."""
    theta = np.linspace(0.0, 2 * np.pi, PARTNER_POINTS, endpoint=False)
    geometry = []
    for ellipse, scales, polarity in requests:
        unit = sample_ellipse(EllipseParameters((0.0, 0.0), ellipse.major, ellipse.minor, ellipse.angle), theta)
        # normal of the scaled ellipse at the same parametric angle: the gradient of the unit quadratic
        C = ellipse_to_conic(EllipseParameters((0.0, 0.0), ellipse.major, ellipse.minor, ellipse.angle))
        normal = unit @ normalize_conic(C)[:2, :2].T
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        points = np.array(ellipse.center)[None, None, :] + scales[:, None, None] * unit[None, :, :]
        geometry.append((normal, points, 1.0 if polarity is Polarity.DARK_INSIDE else -1.0))
    if not geometry:
        return []
    gx_all, gy_all = bilinear_many(
        (data.gx, data.gy), np.concatenate([p[..., 0].ravel() for _, p, _ in geometry]), np.concatenate([p[..., 1].ravel() for _, p, _ in geometry])
    )
    h, w = data.shape
    out, at = [], 0
    for normal, points, sign in geometry:
        size = points.shape[0] * points.shape[1]
        gx = gx_all[at : at + size].reshape(points.shape[:2])
        gy = gy_all[at : at + size].reshape(points.shape[:2])
        at += size
        along = sign * (gx * normal[None, :, 0] + gy * normal[None, :, 1])
        inside = (points[..., 0] >= 0) & (points[..., 0] <= w - 1) & (points[..., 1] >= 0) & (points[..., 1] <= h - 1)
        out.append(np.where(inside.mean(axis=1) > 0.5, np.mean(np.maximum(along, 0.0) * inside, axis=1), 0.0))
    return out


QUICK_OFFSETS = np.array([-1.0, 0.0, 1.0])  # px along the normal searched by the fast validation


def quick_supports(data: ImageData, candidates: list, config: DetectorConfig, gradient_threshold: float) -> list[float]:
    """The fast validation as numpy over all sampled points (kernel ``quick_support_counts``,
    behind :func:`vision.ellipse.validation.quick_supports`): the fraction of points around each
    candidate with, within one pixel along the normal, a strong gradient of the expected polarity
    aligned with the normal."""
    from vision.ellipse.refine import profile_points

    seeds = [(c.conic, c.ellipse, c.polarity) for c in candidates]
    if not seeds:
        return []
    counts = [min(max(int(round(perimeter(ellipse))), 16), 96) for _, ellipse, _ in seeds]
    base, normal = profile_points(seeds, counts)
    sign = np.repeat(np.array([1.0 if polarity is Polarity.DARK_INSIDE else -1.0 for _, _, polarity in seeds]), counts)[:, None]
    px = base[:, None, 0] + QUICK_OFFSETS[None, :] * normal[:, None, 0]
    py = base[:, None, 1] + QUICK_OFFSETS[None, :] * normal[:, None, 1]
    gx, gy = bilinear_many((data.gx, data.gy), px, py)
    along = sign * (gx * normal[:, None, 0] + gy * normal[:, None, 1])
    good = np.any((along >= np.cos(config.max_gradient_misalignment) * np.hypot(gx, gy)) & (along >= gradient_threshold), axis=1)
    supported = np.add.reduceat(good.astype(np.int64), np.concatenate([[0], np.cumsum(counts)[:-1]]))
    return [int(k) / n for k, n in zip(supported, counts)]


def span_angles(first: np.ndarray, middle: np.ndarray, last: np.ndarray, tangents: tuple[np.ndarray, np.ndarray, np.ndarray], inward: np.ndarray) -> list[float]:
    """Yuen's span angle of each arc in plain Python floats, one arc at a time (kernel
    ``arc_spans``, behind :func:`vision.ellipse.span.span_angles`)."""

    def cross(a, b):
        return a[0] * b[1] - a[1] * b[0]

    def intersect(p, d, q, e):
        denominator = cross(d, e)
        if abs(denominator) < 1e-6 * math.hypot(*d) * math.hypot(*e):
            return None
        s = cross((q[0] - p[0], q[1] - p[1]), e) / denominator
        return (p[0] + s * d[0], p[1] + s * d[1])

    def angle(a, b):
        return abs(math.atan2(cross(a, b), a[0] * b[0] + a[1] * b[1]))

    def span(p1, p2, p3, t1, t2, t3, n):
        turn = angle(t1, t2) + angle(t2, t3)
        q12, q23 = intersect(p1, t1, p2, t2), intersect(p2, t2, p3, t3)
        if q12 is None or q23 is None:
            return turn
        m12 = (0.5 * (p1[0] + p2[0]), 0.5 * (p1[1] + p2[1]))
        m23 = (0.5 * (p2[0] + p3[0]), 0.5 * (p2[1] + p3[1]))
        center = intersect(m12, (q12[0] - m12[0], q12[1] - m12[1]), m23, (q23[0] - m23[0], q23[1] - m23[1]))
        if center is None or (center[0] - p2[0]) * n[0] + (center[1] - p2[1]) * n[1] <= 0.0:
            return turn
        r1, r2, r3 = ((p[0] - center[0], p[1] - center[1]) for p in (p1, p2, p3))
        value = angle(r1, r2) + angle(r2, r3)
        return value if value < 2.0 * turn + 0.5 else turn

    rows = zip(*(map(tuple, np.asarray(a, dtype=float).reshape(-1, 2).tolist()) for a in (first, middle, last, *tangents, inward)))
    return [span(*row) for row in rows]


def chain_segments(edges: np.ndarray, tolerance: float) -> np.ndarray:
    """Chains of an edge map by two raster scans of every pixel (kernel ``chain_segments``, which
    visits only the listed edge pixels): open chains from their ends, then closed ones, each
    traced and split by the kernel's own ``_trace_chain`` / ``_split_chain``."""
    from vision.ellipse import kernels

    h, w = edges.shape
    total = max(int(np.count_nonzero(edges)), 1)
    out, chain, stack = np.empty((total, 4)), np.empty((total, 2), np.int64), np.empty((total + 2, 2), np.int64)
    visited = np.zeros((h, w), np.uint8)
    count = 0
    for sweep in range(2):
        for y in range(h):
            for x in range(w):
                if edges[y, x] == 0 or visited[y, x]:
                    continue
                if sweep == 0:
                    window = edges[max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2]
                    if np.count_nonzero(window) - 1 != 1:
                        continue
                n = kernels._trace_chain(edges, visited, x, y, chain)
                if n >= 2:
                    count = kernels._split_chain(chain, n, tolerance, out, count, stack)
    return out[:count]


# --------------------------------------------------------------------------------------------
# Clustering

MEAN_SHIFT_ITERATIONS = 30
MEAN_SHIFT_DENSE_UP_TO = 64  # points for which mean_shift compares all distances instead of querying a KD-tree


def mean_shift(points: np.ndarray, bandwidth: float = 1.0) -> np.ndarray:
    """Flat-kernel mean shift: every point climbs to the mean of the original points within
    ``bandwidth`` until it stops moving; modes closer than half a bandwidth merge. Returns a label
    per point."""
    points = np.asarray(points, dtype=float)
    if len(points) == 0:
        return np.zeros(0, int)
    tree = cKDTree(points) if len(points) > MEAN_SHIFT_DENSE_UP_TO else None
    modes = points.copy()
    # A point with no other point within the bandwidth is its own mode from the start (the mean of
    # itself): only the others climb (in a whole image most candidates are alone), the same modes.
    if tree is None:
        moving = np.arange(len(points))
    else:
        moving = np.flatnonzero(tree.query_ball_point(points, bandwidth, return_length=True) > 1)
    for _ in range(MEAN_SHIFT_ITERATIONS):
        if len(moving) == 0:
            break
        if tree is None:  # a handful of candidates: all distances at once beat the tree's queries (same sets, sorted)
            difference = modes[:, None, :] - points[None, :, :]
            within = np.sum(difference * difference, axis=2) <= bandwidth * bandwidth
            neighbours = [np.flatnonzero(row).tolist() for row in within]
        else:
            neighbours = tree.query_ball_point(modes[moving], bandwidth)
        shifted = np.array([points[idx].mean(axis=0) if idx else m for idx, m in zip(neighbours, modes[moving])])
        moved = np.max(np.linalg.norm(shifted - modes[moving], axis=1))
        modes[moving] = shifted
        if moved < 1e-3 * bandwidth:
            break
    labels = -np.ones(len(points), int)
    # modes closer than half a bandwidth: the pairs from a tree (a margin over its rounding), the
    # distance itself as before
    close_to = [[] for _ in range(len(points))]
    if len(points) > MEAN_SHIFT_DENSE_UP_TO:
        for i, j in cKDTree(modes).query_pairs(0.5 * bandwidth * (1.0 + 1e-9) + 1e-12, output_type="ndarray").tolist():
            close_to[i].append(j)
            close_to[j].append(i)
    next_label = 0
    for i in range(len(points)):
        if labels[i] >= 0:
            continue
        if len(points) > MEAN_SHIFT_DENSE_UP_TO:
            others = np.array(sorted(close_to[i]), dtype=int)
            members = others[np.linalg.norm(modes[others] - modes[i], axis=1) < 0.5 * bandwidth] if len(others) else others
            members = np.concatenate([[i], members[labels[members] < 0]]).astype(int)
            labels[members] = next_label
        else:
            close = np.linalg.norm(modes - modes[i], axis=1) < 0.5 * bandwidth
            labels[close & (labels < 0)] = next_label
        next_label += 1
    return labels
