"""Span angle of an arc from three points and their tangents (Yuen et al. 1989).

For two points on an ellipse, the line through the midpoint of their chord and the intersection of
their tangents passes through the ellipse centre. Two such lines (points 1-2 and 2-3) meet at an
estimate of the centre, from which the arc's span angle follows. The estimate is rough under noise
(Fornaciari et al. 2014) but ranks arcs well; when the construction degenerates (nearly parallel
lines, a centre on the convex side) the total turn of the tangent is used instead, which equals the
span for a circle. The arithmetic is the compiled :func:`vision.ellipse.kernels.arc_spans` (all
arcs of an image in one call; its oracle, plain Python floats, is tests/oracles/ellipse.py).
"""

from __future__ import annotations

import numpy as np

from vision.ellipse.kernels import arc_spans


def _rows(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(-1, 2))


def span_angle(points: np.ndarray, tangents: tuple[np.ndarray, np.ndarray, np.ndarray], inward: np.ndarray) -> float:
    """Span angle (rad) of an arc given its ordered ridge points (first, middle and last are used),
    the tangents there and the inward normal at the middle point."""
    return span_angles(points[0], points[len(points) // 2], points[-1], tangents, inward)[0]


def span_angles(first: np.ndarray, middle: np.ndarray, last: np.ndarray, tangents: tuple[np.ndarray, np.ndarray, np.ndarray], inward: np.ndarray) -> list[float]:
    """:func:`span_angle` of many arcs from (n, 2) arrays: their first, middle and last ridge points,
    the tangents there and the inward normals at the middle points."""
    return arc_spans(_rows(first), _rows(middle), _rows(last), *(_rows(t) for t in tangents), _rows(inward)).tolist()
