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

from dataclasses import dataclass

import numpy as np

from fgloc.base.geometry.conics import EllipseParameters
from vision.ellipse.arcs import ArcSet
from vision.ellipse.kernels import group_arcs, region_row
from vision.ellipse.types import DetectorConfig, Polarity

_REGION_TOLERANCE = 1.0  # px: ridge noise at the arc ends
_COVERAGE_BINS = 72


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


def mutual_region_matrix(arcs: ArcSet, tolerance: float = _REGION_TOLERANCE) -> np.ndarray:
    """Boolean (n, n): arcs i and j have the same polarity and each lies in the other's region (the
    rows :func:`group_and_fit` computes on demand)."""
    ends, normals, side = arcs.ends, arcs.normals, arcs.side
    matrix = np.zeros((len(arcs), len(arcs)), bool)
    for i in range(len(arcs)):
        region_row(i, ends, normals, side, float(tolerance), matrix[i])
    return matrix


def group_and_fit(arcs: ArcSet, config: DetectorConfig, shape: tuple[int, int]) -> list[Candidate]:
    """Candidate ellipses from arcs: grouping by the mutual region constraint, largest span first,
    direct fitting and on-the-fly pruning with salient ellipses. One call of the compiled kernel
    :func:`vision.ellipse.kernels.group_arcs` (its oracle, one query arc at a time, is
    tests/oracles/ellipse.py: the same groups, fits to rounding)."""
    n = len(arcs)
    if n == 0:
        return []
    spans = arcs.span
    order = np.argsort(-spans)
    max_queries, _ = config.caps(shape)
    queries = np.array([int(q) for q in order[:max_queries] if spans[q] >= config.min_query_span], dtype=np.int64)
    if len(queries) == 0:
        return []
    h, w = shape
    found, query, conic, params, coverage, rms, size, members = group_arcs(
        arcs.ends, arcs.normals, arcs.side, arcs.points, arcs.bounds, spans,
        order.astype(np.int64), queries, _REGION_TOLERANCE, float(config.min_group_span), float(config.salient_span),
        float(config.max_group_rms), float(config.prune_distance), int(config.max_candidates_per_arc), float(config.min_semi_minor),
        float(config.min_semi_major), float(config.min_axis_ratio), float(h), float(w), _COVERAGE_BINS,
    )
    candidates = []
    for c in range(found):
        group = tuple(members[c, : size[c]].tolist())
        cx, cy, major, minor, angle = params[c].tolist()
        candidates.append(Candidate(
            conic[c], EllipseParameters((cx, cy), major, minor, angle), arcs.polarity(int(query[c])), group,
            np.concatenate([arcs.arc_points(g) for g in group]), float(coverage[c]), float(rms[c]),
        ))
    return candidates
