"""Span angle of an arc from three points and their tangents (Yuen et al. 1989).

For two points on an ellipse, the line through the midpoint of their chord and the intersection of
their tangents passes through the ellipse centre. Two such lines (points 1-2 and 2-3) meet at an
estimate of the centre, from which the arc's span angle follows. The estimate is rough under noise
(Fornaciari et al. 2014) but ranks arcs well; when the construction degenerates (nearly parallel
lines, a centre on the convex side) the total turn of the tangent is used instead, which equals the
span for a circle.
"""

from __future__ import annotations

import numpy as np

from vision.ellipse.segments import cross2


def _intersect(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray | None:
    """Intersection of the lines ``p + s d`` and ``q + t e``; None when nearly parallel."""
    denominator = cross2(d, e)
    if abs(denominator) < 1e-6 * np.linalg.norm(d) * np.linalg.norm(e):
        return None
    s = cross2(q - p, e) / denominator
    return p + s * d


def _angle_between(a: np.ndarray, b: np.ndarray) -> float:
    return float(abs(np.arctan2(cross2(a, b), float(a @ b))))


def yuen_center(points: tuple[np.ndarray, np.ndarray, np.ndarray], tangents: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray | None:
    """Ellipse centre estimated from three points and their unit tangents, or None."""
    (p1, p2, p3), (t1, t2, t3) = points, tangents
    q12 = _intersect(p1, t1, p2, t2)
    q23 = _intersect(p2, t2, p3, t3)
    if q12 is None or q23 is None:
        return None
    m12, m23 = 0.5 * (p1 + p2), 0.5 * (p2 + p3)
    return _intersect(m12, q12 - m12, m23, q23 - m23)


def span_angle(points: np.ndarray, tangents: tuple[np.ndarray, np.ndarray, np.ndarray], inward: np.ndarray) -> float:
    """Span angle (rad) of an arc given its ordered ridge points (first, middle and last are used),
    the tangents there and the inward normal at the middle point."""
    p1, p2, p3 = points[0], points[len(points) // 2], points[-1]
    t1, t2, t3 = tangents
    turn = _angle_between(t1, t2) + _angle_between(t2, t3)
    center = yuen_center((p1, p2, p3), (t1, t2, t3))
    if center is None or float((center - p2) @ inward) <= 0.0:
        return turn
    span = _angle_between(p1 - center, p2 - center) + _angle_between(p2 - center, p3 - center)
    # A centre far outside the arc's plausible range is noise: keep the tangent turn then.
    return span if span < 2.0 * turn + 0.5 else turn
