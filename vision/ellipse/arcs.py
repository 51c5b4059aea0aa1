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

from vision.ellipse.segments import SegmentSet, cross2
from vision.ellipse.kernels import link_greedy, pairs_within, split_chains
from vision.ellipse.span import span_angles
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


@dataclass(frozen=True)
class ArcSet:
    """All arcs of an image as arrays, one row per arc (the fields of :class:`Arc`): built and
    handed to grouping without one Python record per arc (hundreds in a whole image). Arc ``k``
    holds the segments ``segments[segment_bounds[k]:segment_bounds[k + 1]]`` and the points
    ``points[bounds[k]:bounds[k + 1]]``; ``arcs[k]`` gives it as an :class:`Arc`."""

    segments: np.ndarray
    segment_bounds: np.ndarray
    side: np.ndarray
    points: np.ndarray
    bounds: np.ndarray
    tangent0: np.ndarray
    tangent1: np.ndarray
    inward0: np.ndarray
    inward1: np.ndarray
    span: np.ndarray
    length: np.ndarray

    @classmethod
    def of(cls, arcs: list[Arc]) -> ArcSet:
        """The set of the given records (their start and end must be their first and last point)."""
        if not arcs:
            return empty_arcs()
        counts = [len(a.segments) for a in arcs]
        sizes = [len(a.points) for a in arcs]
        return cls(
            np.array([s for a in arcs for s in a.segments], dtype=np.int64), np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            np.array([a.side for a in arcs], dtype=np.int64), np.concatenate([a.points for a in arcs]).astype(float),
            np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64), *(np.array([getattr(a, f) for a in arcs], dtype=float)
            for f in ("tangent0", "tangent1", "inward0", "inward1", "span", "length")),
        )

    def __len__(self) -> int:
        return len(self.side)

    def __getitem__(self, k: int) -> Arc:
        if not -len(self) <= k < len(self):
            raise IndexError(k)
        k %= len(self)
        arc_points = self.arc_points(k)
        return Arc(
            tuple(self.segments[self.segment_bounds[k] : self.segment_bounds[k + 1]].tolist()), int(self.side[k]), arc_points, arc_points[0],
            arc_points[-1], self.tangent0[k], self.tangent1[k], self.inward0[k], self.inward1[k], float(self.span[k]), float(self.length[k]),
        )

    def __iter__(self):
        return (self[k] for k in range(len(self)))

    def arc_points(self, k: int) -> np.ndarray:
        return self.points[self.bounds[k] : self.bounds[k + 1]]

    @property
    def ends(self) -> np.ndarray:
        """(n, 2, 2): each arc's first and last point."""
        return np.stack([self.points[self.bounds[:-1]], self.points[self.bounds[1:] - 1]], axis=1)

    @property
    def normals(self) -> np.ndarray:
        """(n, 2, 2): the inward unit normals at the two ends."""
        return np.stack([self.inward0, self.inward1], axis=1)

    def polarity(self, k: int) -> Polarity:
        return Polarity.DARK_INSIDE if self.side[k] > 0 else Polarity.BRIGHT_INSIDE


def empty_arcs() -> ArcSet:
    """No arcs."""
    none, pairs = np.zeros(0, np.int64), np.zeros((0, 2))
    return ArcSet(none, np.zeros(1, np.int64), none, pairs, np.zeros(1, np.int64), pairs, pairs, pairs, pairs, np.zeros(0), np.zeros(0))


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed angle from directions a to b (positive toward the left normal)."""
    return np.arctan2(cross2(a, b), np.sum(a * b, axis=-1))


def link_arcs(segments: SegmentSet, config: DetectorConfig, min_strength: float = 0.0) -> ArcSet:
    """Link curved segments whose edge strength reaches ``min_strength`` into arcs and estimate
    each arc's span angle."""
    candidates = np.flatnonzero(segments.curved & (segments.strength >= min_strength))
    if len(candidates) == 0:
        return empty_arcs()
    p0, p1 = segments.p0[candidates], segments.p1[candidates]
    d = segments.direction[candidates]
    side = segments.side[candidates]
    length = segments.length[candidates]
    n = len(candidates)
    # Candidate links: starts near ends, then the proximity / convexity / curvature tests. (A
    # link's gap is at most max(max_link_gap, a quarter of the shorter segment), so each end is
    # looked up with its own segment's reach, widened by a billionth against rounding: every pair
    # the exact test below keeps, from a grid in one compiled call, in (i, j) order; the sort by
    # cost below is stable, so ties keep that order.)
    own_reach = np.maximum(config.max_link_gap, 0.25 * length)
    i, j = pairs_within(np.ascontiguousarray(p1), np.ascontiguousarray(p0), own_reach * (1.0 + 1e-9), float(config.max_link_gap))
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
    order = np.argsort(cost, kind="stable")
    # the greedy linking, cheapest first, and the chains split before they close: compiled loops
    # over single elements (thousands of candidate links in a whole image)
    successor, predecessor = link_greedy(i[order], j[order], n)
    # turn from each linked segment to its successor, for all links at once
    linked = np.flatnonzero(successor >= 0)
    step_to_next = np.zeros(n)
    step_to_next[linked] = np.abs(_turn(d[linked], d[successor[linked]]))
    pieces, starts = split_chains(successor, predecessor, step_to_next, 2.0 * np.pi - 0.3)
    return _make_arcs(segments, candidates[pieces], starts)


def _make_arcs(segments: SegmentSet, chained: np.ndarray, starts: np.ndarray) -> ArcSet:
    """The arcs whose segments are ``chained[starts[k]:starts[k + 1]]``: their ridge points
    gathered for all arcs at once, the span angles from the first, middle and last point."""
    counts = segments.first[chained + 1] - segments.first[chained]
    ends = np.cumsum(counts)
    # ridge points of every arc's segments, in chain order, as one array
    points = segments.points[np.arange(int(ends[-1])) - np.repeat(ends - counts - segments.first[chained], counts)]
    bounds = np.concatenate([[0], ends])[starts]
    owner = np.repeat(chained, counts)
    middle = bounds[:-1] + (bounds[1:] - bounds[:-1]) // 2
    head, tail = chained[starts[:-1]], chained[starts[1:] - 1]
    side = segments.side[head]
    t0, t1 = segments.tangent0[head], segments.tangent1[tail]
    inward0, inward1, inward_m = (np.column_stack([-side * t[:, 1], side * t[:, 0]]) for t in (t0, t1, segments.direction[owner[middle]]))
    spans = span_angles(points[bounds[:-1]], points[middle], points[bounds[1:] - 1], (t0, segments.direction[owner[middle]], t1), inward_m)
    lengths = np.add.reduceat(segments.length[chained], starts[:-1])
    return ArcSet(chained, starts, side.astype(np.int64), points, bounds, t0, t1, inward0, inward1, np.asarray(spans, dtype=float), lengths.astype(float))
