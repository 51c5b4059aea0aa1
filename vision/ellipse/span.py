"""Span angle of an arc from three points and their tangents (Yuen et al. 1989).

For two points on an ellipse, the line through the midpoint of their chord and the intersection of
their tangents passes through the ellipse centre. Two such lines (points 1-2 and 2-3) meet at an
estimate of the centre, from which the arc's span angle follows. The estimate is rough under noise
(Fornaciari et al. 2014) but ranks arcs well; when the construction degenerates (nearly parallel
lines, a centre on the convex side) the total turn of the tangent is used instead, which equals the
span for a circle.
"""

from __future__ import annotations

import math

import numpy as np

# The arithmetic is on Python floats: an arc needs a dozen 2-vector operations, for which numpy's
# per-call overhead is most of the cost (this runs once per arc, dozens of arcs per patch).
_Vec = tuple[float, float]


def _cross(a: _Vec, b: _Vec) -> float:
    return a[0] * b[1] - a[1] * b[0]


def _intersect_f(p: _Vec, d: _Vec, q: _Vec, e: _Vec) -> _Vec | None:
    denominator = _cross(d, e)
    if abs(denominator) < 1e-6 * math.hypot(*d) * math.hypot(*e):
        return None
    s = _cross((q[0] - p[0], q[1] - p[1]), e) / denominator
    return (p[0] + s * d[0], p[1] + s * d[1])


def _angle_f(a: _Vec, b: _Vec) -> float:
    return abs(math.atan2(_cross(a, b), a[0] * b[0] + a[1] * b[1]))


def _yuen_f(points: tuple[_Vec, _Vec, _Vec], tangents: tuple[_Vec, _Vec, _Vec]) -> _Vec | None:
    (p1, p2, p3), (t1, t2, t3) = points, tangents
    q12 = _intersect_f(p1, t1, p2, t2)
    q23 = _intersect_f(p2, t2, p3, t3)
    if q12 is None or q23 is None:
        return None
    m12 = (0.5 * (p1[0] + p2[0]), 0.5 * (p1[1] + p2[1]))
    m23 = (0.5 * (p2[0] + p3[0]), 0.5 * (p2[1] + p3[1]))
    return _intersect_f(m12, (q12[0] - m12[0], q12[1] - m12[1]), m23, (q23[0] - m23[0], q23[1] - m23[1]))


def _vec(a: np.ndarray) -> _Vec:
    return (float(a[0]), float(a[1]))


def yuen_center(points: tuple[np.ndarray, np.ndarray, np.ndarray], tangents: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray | None:
    """Ellipse centre estimated from three points and their unit tangents, or None."""
    center = _yuen_f(tuple(_vec(p) for p in points), tuple(_vec(t) for t in tangents))
    return None if center is None else np.array(center)


def span_angle(points: np.ndarray, tangents: tuple[np.ndarray, np.ndarray, np.ndarray], inward: np.ndarray) -> float:
    """Span angle (rad) of an arc given its ordered ridge points (first, middle and last are used),
    the tangents there and the inward normal at the middle point."""
    p1, p2, p3 = _vec(points[0]), _vec(points[len(points) // 2]), _vec(points[-1])
    return _span_f((p1, p2, p3), tuple(_vec(t) for t in tangents), _vec(inward))


def span_angles(first: np.ndarray, middle: np.ndarray, last: np.ndarray, tangents: tuple[np.ndarray, np.ndarray, np.ndarray], inward: np.ndarray) -> list[float]:
    """:func:`span_angle` of many arcs from (n, 2) arrays: their first, middle and last ridge points,
    the tangents there and the inward normals at the middle points (the same values, one
    conversion to Python floats for all)."""
    rows = zip(*(map(tuple, a.tolist()) for a in (first, middle, last, *tangents, inward)))
    return [_span_f((p1, p2, p3), (t1, t2, t3), n) for p1, p2, p3, t1, t2, t3, n in rows]


def _span_f(points: tuple[_Vec, _Vec, _Vec], tangents: tuple[_Vec, _Vec, _Vec], inward: _Vec) -> float:
    (p1, p2, p3), (t1, t2, t3) = points, tangents
    turn = _angle_f(t1, t2) + _angle_f(t2, t3)
    center = _yuen_f((p1, p2, p3), (t1, t2, t3))
    if center is None or (center[0] - p2[0]) * inward[0] + (center[1] - p2[1]) * inward[1] <= 0.0:
        return turn
    r1 = (p1[0] - center[0], p1[1] - center[1])
    r2 = (p2[0] - center[0], p2[1] - center[1])
    r3 = (p3[0] - center[0], p3[1] - center[1])
    span = _angle_f(r1, r2) + _angle_f(r2, r3)
    # A centre far outside the arc's plausible range is noise: keep the tangent turn then.
    return span if span < 2.0 * turn + 0.5 else turn
