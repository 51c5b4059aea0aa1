"""Grouping arcs under the mutual region constraint, direct ellipse fitting and on-the-fly pruning.

Arcs are visited by decreasing span angle. Two arcs may belong to one ellipse only if each lies in
the other's region: on the inner side of the tangent lines at both ends of the other (paper
III-A-2, ``n_i . v_j >= 0`` for all four end combinations, checked both ways; a one-way check lets
through arcs such as the paper's arc 6). The query arc collects compatible arcs, largest span
first, while the joint direct least-squares fit (Halir-Flusser) stays consistent. A fitted ellipse
whose span recomputed about its own centre exceeds ``salient_span`` is salient: every ungrouped arc
of the same polarity whose mean distance to it is small is absorbed (pruned from the queue) and the
ellipse refitted, which removes most of the combinatorial trials.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fgloc.base.errors import GeometryError
from fgloc.base.geometry.conics import (
    EllipseParameters, are_ellipses, conic_to_ellipse, conics_to_ellipses, fit_ellipse, fit_ellipses_batched, is_ellipse,
    sampson_distances, sampson_distances_batched,
)
from vision.ellipse.arcs import Arc
from vision.ellipse.kernels import group_arcs
from vision.ellipse.types import DetectorConfig, Polarity

_REGION_TOLERANCE = 1.0  # px: ridge noise at the arc ends
_COVERAGE_BINS = 72
_BATCHED_REGION_ENTRIES = 20000  # (query, arc) pairs up to which the region rows are computed in one go


@dataclass(frozen=True)
class Candidate:
    """A fitted ellipse candidate (patch pixel coordinates) with the arcs and points it came from."""

    conic: np.ndarray
    ellipse: EllipseParameters
    polarity: Polarity
    arcs: tuple[int, ...]
    points: np.ndarray
    coverage: float
    rms: float


@dataclass(frozen=True)
class _ArcTable:
    """Arc ends, inward end normals, sides and points of all arcs as arrays (owner per point)."""

    ends: np.ndarray  # (n, 2, 2)
    normals: np.ndarray  # (n, 2, 2)
    side: np.ndarray
    points: np.ndarray
    owner: np.ndarray
    counts: np.ndarray

    @staticmethod
    def of(arcs: list[Arc]) -> "_ArcTable":
        counts = np.array([len(a.points) for a in arcs])
        return _ArcTable(
            np.array([[a.start, a.end] for a in arcs]),
            np.array([[a.inward0, a.inward1] for a in arcs]),
            np.array([a.side for a in arcs]),
            np.concatenate([a.points for a in arcs]),
            np.repeat(np.arange(len(arcs)), counts),
            counts,
        )

    def compatible_with(self, i: int, tolerance: float = _REGION_TOLERANCE) -> np.ndarray:
        """Boolean (n,): the mutual region constraint between arc i and every arc."""
        # arc j's ends on the inner side of arc i's end tangents ...
        v = self.ends[None, :, :, :] - self.ends[i][:, None, None, :]  # (k, n, l, 2)
        inside_i = np.all(np.einsum("kd,knld->knl", self.normals[i], v) >= -tolerance, axis=(0, 2))
        # ... and arc i's ends on the inner side of arc j's end tangents
        w = self.ends[i][None, None, :, :] - self.ends[:, :, None, :]  # (n, k, l, 2)
        inside_j = np.all(np.einsum("nkd,nkld->nkl", self.normals, w) >= -tolerance, axis=(1, 2))
        ok = inside_i & inside_j & (self.side == self.side[i])
        ok[i] = False
        return ok

    def region_rows(self, rows: np.ndarray, tolerance: float = _REGION_TOLERANCE) -> np.ndarray:
        """Boolean (len(rows), n): :meth:`compatible_with` of several arcs, in one go (the same
        products)."""
        rows = np.asarray(rows, dtype=int)
        ends_i = self.ends[rows]
        # arc j's ends on the inner side of arc i's end tangents ...
        v = self.ends[None, :, None, :, :] - ends_i[:, None, :, None, :]  # (i, j, k, l, 2)
        inside_i = np.all(np.einsum("ikd,ijkld->ijkl", self.normals[rows], v) >= -tolerance, axis=(2, 3))
        # ... and arc i's ends on the inner side of arc j's end tangents
        w = ends_i[:, None, None, :, :] - self.ends[None, :, :, None, :]  # (i, j, k, l, 2)
        inside_j = np.all(np.einsum("jkd,ijkld->ijkl", self.normals, w) >= -tolerance, axis=(2, 3))
        ok = inside_i & inside_j & (self.side[rows][:, None] == self.side[None, :])
        ok[np.arange(len(rows)), rows] = False
        return ok

    def mean_distances(self, conic: np.ndarray, arcs: np.ndarray | None = None) -> np.ndarray:
        """Mean Sampson distance of each arc's points to a conic, (n,); with a boolean ``arcs``
        mask, measured for those arcs only (the others NaN; the same values for those measured)."""
        if arcs is None:
            d = sampson_distances(conic, self.points)
            return np.bincount(self.owner, weights=d, minlength=len(self.counts)) / self.counts
        result = np.full(len(self.counts), np.nan)
        if not arcs.any():
            return result
        rows = arcs[self.owner]
        d = sampson_distances(conic, self.points[rows])
        result[arcs] = (np.bincount(self.owner[rows], weights=d, minlength=len(self.counts)) / self.counts)[arcs]
        return result


def mutual_region_matrix(arcs: list[Arc], tolerance: float = _REGION_TOLERANCE) -> np.ndarray:
    """Boolean (n, n): arcs i and j have the same polarity and each lies in the other's region."""
    if not arcs:
        return np.zeros((0, 0), bool)
    return _ArcTable.of(arcs).region_rows(np.arange(len(arcs)), tolerance)


def _mean(values: np.ndarray) -> float:
    """``float(np.mean(values))`` of a non-empty 1-D array (the same sum and division, without its
    dispatch, which costs more than the sum at these sizes)."""
    return float(np.add.reduce(values) / len(values))


def angular_coverage(ellipse: EllipseParameters, points: np.ndarray) -> float:
    """Angle (rad) of the ellipse covered by points, in its parametric angle, in 5-degree bins."""
    if len(points) == 0:
        return 0.0
    ca, sa = math.cos(ellipse.angle), math.sin(ellipse.angle)
    dx = points[:, 0] - ellipse.center[0]
    dy = points[:, 1] - ellipse.center[1]
    x = (ca * dx + sa * dy) / ellipse.major
    y = (-sa * dx + ca * dy) / ellipse.minor
    bins = ((np.arctan2(y, x) + np.pi) / (2 * np.pi) * _COVERAGE_BINS).astype(int) % _COVERAGE_BINS
    # (the number of distinct bins, counted without np.unique's sort)
    return float(np.count_nonzero(np.bincount(bins, minlength=_COVERAGE_BINS)) * 2 * np.pi / _COVERAGE_BINS)


def _plausible(ellipse: EllipseParameters, config: DetectorConfig, shape: tuple[int, int]) -> bool:
    """The shape checks of :func:`fit_checked`: an ellipse a patch of this shape can hold."""
    h, w = shape
    return not (
        ellipse.minor < config.min_semi_minor
        or ellipse.major < config.min_semi_major
        or ellipse.minor < config.min_axis_ratio * ellipse.major
        or ellipse.major > 1.5 * np.hypot(h, w)
        or not (-ellipse.major <= ellipse.center[0] <= w + ellipse.major)
        or not (-ellipse.major <= ellipse.center[1] <= h + ellipse.major)
    )


def _fit_with_distances(points: np.ndarray, config: DetectorConfig, shape: tuple[int, int]) -> tuple[tuple[np.ndarray, EllipseParameters, float], np.ndarray] | None:
    """:func:`fit_checked` and the Sampson distance of every point (the grouping reuses those of a
    trial's new arc instead of measuring them again)."""
    if len(points) < 6:
        return None
    try:
        conic = fit_ellipse(points)
        if not is_ellipse(conic):
            return None
        ellipse = conic_to_ellipse(conic)
    except GeometryError:
        return None
    if not _plausible(ellipse, config, shape):
        return None
    distances = sampson_distances(conic, points)
    return (conic, ellipse, math.sqrt(_mean(distances * distances))), distances


def fit_checked(points: np.ndarray, config: DetectorConfig, shape: tuple[int, int]) -> tuple[np.ndarray, EllipseParameters, float] | None:
    """Direct fit with shape checks: conic, parameters and RMS Sampson distance, or None when the
    points give no plausible ellipse for a patch of this shape."""
    fit = _fit_with_distances(points, config, shape)
    return None if fit is None else fit[0]


def fit_checked_batch(point_sets: list[np.ndarray], config: DetectorConfig, shape: tuple[int, int]) -> list[tuple[np.ndarray, EllipseParameters, float] | None]:
    """:func:`fit_checked` of several point sets, fitted together (fgloc.base.geometry.conics'
    batched Halir-Flusser fit, stacked conversions and one Sampson pass)."""
    results: list[tuple[np.ndarray, EllipseParameters, float] | None] = [None] * len(point_sets)
    usable = [i for i, p in enumerate(point_sets) if len(p) >= 6]
    if not usable:
        return results
    conics, ok = fit_ellipses_batched([point_sets[i] for i in usable])
    ok &= are_ellipses(conics)
    fitted = [m for m in range(len(usable)) if ok[m]]
    ellipses = conics_to_ellipses(conics[fitted])
    kept = [(m, e) for m, e in zip(fitted, ellipses) if e is not None and _plausible(e, config, shape)]
    if not kept:
        return results
    sizes = [len(point_sets[usable[m]]) for m, _ in kept]
    owner = np.repeat(np.arange(len(kept)), sizes)
    distances = sampson_distances_batched(conics[[m for m, _ in kept]], np.concatenate([point_sets[usable[m]] for m, _ in kept]), owner)
    rms = np.sqrt(np.bincount(owner, weights=distances * distances, minlength=len(kept)) / np.array(sizes))
    for (m, ellipse), value in zip(kept, rms):
        results[usable[m]] = (conics[m], ellipse, float(value))
    return results


def _far_arcs(conic: np.ndarray, point_sets: list[np.ndarray], keys: list[int], limit: float) -> dict[int, bool]:
    """For each arc (points, key): whether its mean Sampson distance to the conic exceeds ``limit``,
    measured for all arcs in one pass."""
    sizes = [len(p) for p in point_sets]
    distances = sampson_distances(conic, np.concatenate(point_sets))
    bounds = np.concatenate([[0], np.cumsum(sizes)]).tolist()
    return {k: _mean(distances[bounds[m] : bounds[m + 1]]) > limit for m, k in enumerate(keys)}


def group_and_fit(arcs: list[Arc], config: DetectorConfig, shape: tuple[int, int]) -> list[Candidate]:
    """Candidate ellipses from arcs: grouping by the mutual region constraint, largest span first,
    direct fitting and on-the-fly pruning with salient ellipses. One call of the compiled kernel
    :func:`vision.ellipse.kernels.group_arcs`, the arithmetic of :func:`group_and_fit_reference`
    element by element (the same groups, fits to rounding)."""
    n = len(arcs)
    if n == 0:
        return []
    spans = np.array([a.span for a in arcs], dtype=float)
    order = np.argsort(-spans)
    queries = np.array([int(q) for q in order[: config.max_queries] if spans[q] >= config.min_query_span], dtype=np.int64)
    if len(queries) == 0:
        return []
    counts = np.array([len(a.points) for a in arcs])
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    h, w = shape
    found, query, conic, params, coverage, rms, size, members = group_arcs(
        np.array([[a.start, a.end] for a in arcs], dtype=float), np.array([[a.inward0, a.inward1] for a in arcs], dtype=float),
        np.array([a.side for a in arcs], dtype=np.int64), np.concatenate([a.points for a in arcs]).astype(float), starts, spans,
        order.astype(np.int64), queries, _REGION_TOLERANCE, float(config.min_group_span), float(config.salient_span),
        float(config.max_group_rms), float(config.prune_distance), int(config.max_candidates_per_arc), float(config.min_semi_minor),
        float(config.min_semi_major), float(config.min_axis_ratio), float(h), float(w), _COVERAGE_BINS,
    )
    candidates = []
    for c in range(found):
        group = tuple(members[c, : size[c]].tolist())
        cx, cy, major, minor, angle = params[c].tolist()
        candidates.append(Candidate(
            conic[c], EllipseParameters((cx, cy), major, minor, angle), arcs[int(query[c])].polarity, group,
            np.concatenate([arcs[g].points for g in group]), float(coverage[c]), float(rms[c]),
        ))
    return candidates


def group_and_fit_reference(arcs: list[Arc], config: DetectorConfig, shape: tuple[int, int]) -> list[Candidate]:
    """The numpy formulation of :func:`group_and_fit` (the reference the compiled kernel is tested
    against)."""
    n = len(arcs)
    if n == 0:
        return []
    table = _ArcTable.of(arcs)
    spans = np.array([a.span for a in arcs])
    order = np.argsort(-spans)
    rank = np.empty(n, int)
    rank[order] = np.arange(n)
    consumed = np.zeros(n, bool)
    queries = [int(q) for q in order[: config.max_queries] if spans[q] >= config.min_query_span]
    # rows of the mutual region matrix: the queries' all at once when that is a small array (a patch's
    # few dozen arcs), else (whole frames, thousands of arcs) each row when needed
    compatible: dict[int, np.ndarray] = {}
    if queries and len(queries) * n <= _BATCHED_REGION_ENTRIES:
        compatible = dict(zip(queries, table.region_rows(np.array(queries, int))))

    def row(i: int) -> np.ndarray:
        if i not in compatible:
            compatible[i] = table.compatible_with(i)
        return compatible[i]

    # The fit of each query arc alone depends on that arc only: all fitted together up front (the
    # few arcs consumed before their turn are fitted in vain, far cheaper than one call each).
    alone = [q for q in queries if spans[q] >= config.min_group_span]
    first_fits = dict(zip(alone, fit_checked_batch([arcs[q].points for q in alone], config, shape)))

    candidates: list[Candidate] = []
    for query in queries:
        if consumed[query]:
            continue
        group = [query]
        points = arcs[query].points
        fit = first_fits.get(query)
        if fit is not None and fit[2] > config.max_group_rms:
            fit = None
        partners = [int(j) for j in np.flatnonzero(row(query) & ~consumed)]
        partners.sort(key=lambda j: rank[j])
        partners = partners[: config.max_candidates_per_arc]
        far: dict[int, bool] | None = None  # partner -> far from the current fit (measured when needed)
        for j in partners:
            if not all(row(g)[j] for g in group[1:]):
                continue
            # with a usable ellipse already, an arc far from it is not worth a trial fit
            if fit is not None:
                if far is None:
                    far = _far_arcs(fit[0], [arcs[p].points for p in partners], partners, 4.0 * config.prune_distance)
                if far[j]:
                    continue
            trial_points = np.concatenate([points, arcs[j].points])
            measured = _fit_with_distances(trial_points, config, shape)
            if measured is None or measured[0][2] > config.max_group_rms:
                continue
            trial, distances = measured
            # the new arc must itself lie on the joint ellipse, not only the group on average
            if _mean(distances[len(points) :]) > config.prune_distance:
                continue
            group.append(j)
            points, fit, far = trial_points, trial, None
        if fit is None:
            continue
        conic, ellipse, rms = fit
        coverage = angular_coverage(ellipse, points)
        if coverage < config.min_group_span:
            continue
        if coverage >= config.salient_span:
            eligible = ~consumed & (table.side == arcs[query].side)
            eligible[group] = False
            absorb = eligible & (table.mean_distances(conic, eligible) <= config.prune_distance)
            extra = [int(j) for j in np.flatnonzero(absorb)]
            if extra:
                group.extend(extra)
                points = np.concatenate([points] + [arcs[j].points for j in extra])
                refit = fit_checked(points, config, shape)
                if refit is not None:
                    conic, ellipse, rms = refit
                    coverage = angular_coverage(ellipse, points)
            consumed[group] = True
        candidates.append(Candidate(conic, ellipse, arcs[query].polarity, tuple(group), points, coverage, rms))
    return candidates
