"""Arcs: chains of consecutive curved line segments (after ELSDc, Patraucean et al. 2012).

Segment ``j`` follows ``i`` when ``j`` starts near where ``i`` ends (proximity), both bend the same
way (``side``: convexity, which with the enforced gradient orientation also means the same
polarity) and the turn from ``i`` to ``j`` is toward the centre of curvature and not larger than a
smooth curve allows (curvature). Links are made greedily, cheapest first, each segment having at
most one successor and one predecessor; chains stop before they close on themselves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vision.ellipse.segments import SegmentSet, cross2
from vision.ellipse.span import span_angle
from vision.ellipse.types import DetectorConfig, Polarity


@dataclass(frozen=True)
class Arc:
    """A chain of segments. ``side`` +1: centre of curvature on the left of the traversal (then the
    gradient points outward, so the inside is dark). ``inward0``/``inward1``: unit normals toward
    the inside at the two ends; ``span``: Yuen span-angle estimate (rad)."""

    segments: tuple[int, ...]
    side: int
    points: np.ndarray
    start: np.ndarray
    end: np.ndarray
    tangent0: np.ndarray
    tangent1: np.ndarray
    inward0: np.ndarray
    inward1: np.ndarray
    span: float
    length: float

    @property
    def polarity(self) -> Polarity:
        return Polarity.DARK_INSIDE if self.side > 0 else Polarity.BRIGHT_INSIDE


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed angle from directions a to b (positive toward the left normal)."""
    return np.arctan2(cross2(a, b), np.sum(a * b, axis=-1))


def link_arcs(segments: SegmentSet, config: DetectorConfig, min_strength: float = 0.0) -> list[Arc]:
    """Link curved segments whose edge strength reaches ``min_strength`` into arcs and estimate
    each arc's span angle."""
    candidates = np.flatnonzero(segments.curved & (segments.strength >= min_strength))
    if len(candidates) == 0:
        return []
    p0, p1 = segments.p0[candidates], segments.p1[candidates]
    d = segments.direction[candidates]
    side = segments.side[candidates]
    length = segments.length[candidates]
    n = len(candidates)
    # Candidate links: starts near ends (KD-tree), then the proximity / convexity / curvature tests.
    reach = max(config.max_link_gap, 0.25 * float(length.max()))
    near = cKDTree(p1).sparse_distance_matrix(cKDTree(p0), reach, output_type="ndarray")
    i, j = near["i"].astype(int), near["j"].astype(int)
    gap_vec = p0[j] - p1[i]  # from the end of i to the start of j
    gap = np.linalg.norm(gap_vec, axis=1)
    turn = _turn(d[i], d[j]) * side[i]
    shorter = np.minimum(length[i], length[j])
    max_gap = np.maximum(config.max_link_gap, 0.25 * shorter)
    # The join must move forward along i (no large overlap) and the turn must be toward the centre.
    forward = np.sum(gap_vec * d[i], axis=1) > -0.5 * shorter
    ok = (
        (i != j)
        & (side[i] == side[j])
        & (gap <= max_gap)
        & (turn > -np.deg2rad(8.0))
        & (turn < config.max_link_turn)
        & forward
    )
    i, j = i[ok], j[ok]
    cost = gap[ok] / max_gap[ok] + np.abs(turn[ok]) / config.max_link_turn
    order = np.argsort(cost)
    # (Python lists: the greedy loop below touches single elements, where numpy's indexing costs
    # more than the work; thousands of candidate links in a whole image)
    successor = [-1] * n
    predecessor = [-1] * n
    chain_id = list(range(n))  # union-find root, to refuse cycles

    def root(k: int) -> int:
        while chain_id[k] != k:
            chain_id[k] = chain_id[chain_id[k]]
            k = chain_id[k]
        return k

    for i, j in zip(i[order].tolist(), j[order].tolist()):
        if successor[i] >= 0 or predecessor[j] >= 0:
            continue
        ri, rj = root(i), root(j)
        if ri == rj:
            continue
        successor[i], predecessor[j] = j, i
        chain_id[rj] = ri

    # turn from each linked segment to its successor, for all links at once
    successor_array = np.array(successor)
    linked = np.flatnonzero(successor_array >= 0)
    step_to_next = np.zeros(n)
    step_to_next[linked] = np.abs(_turn(d[linked], d[successor_array[linked]]))
    step_to_next = step_to_next.tolist()
    candidates = candidates.tolist()
    arcs: list[Arc] = []
    for head in (k for k in range(n) if predecessor[k] < 0):
        chain = [head]
        while successor[chain[-1]] >= 0:
            chain.append(successor[chain[-1]])
        # An arc never turns a full circle: split a chain before it would close on itself.
        piece, total_turn = [chain[0]], 0.0
        for previous, nxt in zip(chain[:-1], chain[1:]):
            step = step_to_next[previous]
            if total_turn + step > 2.0 * np.pi - 0.3:
                arcs.append(_make_arc(segments, [int(candidates[k]) for k in piece]))
                piece, total_turn = [], 0.0
            else:
                total_turn += step
            piece.append(nxt)
        arcs.append(_make_arc(segments, [int(candidates[k]) for k in piece]))
    return arcs


def _inward(tangent: np.ndarray, side: int) -> np.ndarray:
    """``side * left_normal(tangent)`` for one tangent, without the stacking of the array version."""
    return np.array([-side * tangent[1], side * tangent[0]])


def _make_arc(segments: SegmentSet, chain: list[int]) -> Arc:
    points = np.concatenate([segments.segment_points(k) for k in chain]) if len(chain) > 1 else segments.segment_points(chain[0])
    side = int(segments.side[chain[0]])
    t0 = segments.tangent0[chain[0]]
    t1 = segments.tangent1[chain[-1]]
    middle = len(points) // 2
    if len(chain) > 1:
        ends = np.cumsum([int(segments.first[k + 1] - segments.first[k]) for k in chain])
        owner_of_middle = chain[int(np.searchsorted(ends, middle, side="right"))]
    else:
        owner_of_middle = chain[0]
    tm = segments.direction[owner_of_middle]
    inward_m = _inward(tm, side)
    span = span_angle(points, (t0, tm, t1), inward_m)
    return Arc(
        segments=tuple(chain),
        side=side,
        points=points,
        start=points[0],
        end=points[-1],
        tangent0=t0,
        tangent1=t1,
        inward0=_inward(t0, side),
        inward1=_inward(t1, side),
        span=float(span),
        length=float(np.sum(segments.length[chain])),
    )
