"""The direct ellipse fit and Sampson distances the detector calls some 40 and 80 times per patch,
without per-call overhead.

:func:`fit_ellipse` and :func:`sampson_distances` are those of :mod:`fgloc.geometry.conics`
(Halir-Flusser on centred and scaled points; first-order geometric distance) with the same
arithmetic in the same order, so they return the same values to the last bit
(tests/test_vision_ellipse_stages.py checks this); they only build their arrays with fewer numpy
calls, which is most of the cost for the 20-400 points of a ring edge.
"""

from __future__ import annotations

import math

import numpy as np

from fgloc.errors import GeometryError
from fgloc.geometry.conics import normalize_conic


def fit_ellipse(points: np.ndarray) -> np.ndarray:
    """Direct least-squares ellipse fit of (N, 2) points, as :func:`fgloc.geometry.conics.fit_ellipse`
    (normalized conic; :class:`GeometryError` when fewer than 5 points or no ellipse fits)."""
    points = np.asarray(points, dtype=float)
    n = len(points)
    if n < 5:
        raise GeometryError(f"ellipse fit needs at least 5 points, got {n}")
    mean = points.mean(axis=0)
    centred = points - mean
    spread = centred * centred
    rms = math.sqrt(float(np.mean(spread[:, 0] + spread[:, 1])))
    scale = math.sqrt(2.0) / max(rms, 1e-12)
    x = centred[:, 0] * scale
    y = centred[:, 1] * scale
    D1 = np.empty((n, 3))
    D1[:, 0] = x * x
    D1[:, 1] = x * y
    D1[:, 2] = y * y
    D2 = np.empty((n, 3))
    D2[:, 0] = x
    D2[:, 1] = y
    D2[:, 2] = 1.0
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    try:
        T = -np.linalg.solve(S3, S2.T)
    except np.linalg.LinAlgError as error:
        raise GeometryError("ellipse fit: degenerate point set") from error
    M = S1 + S2 @ T
    M = np.array([M[2] / 2.0, -M[1], M[0] / 2.0])
    eigenvalues, eigenvectors = np.linalg.eig(M)
    eigenvectors = np.real(eigenvectors)
    condition = 4.0 * eigenvectors[0] * eigenvectors[2] - eigenvectors[1] ** 2
    valid = np.flatnonzero(condition > 0.0)
    if len(valid) == 0:
        raise GeometryError("ellipse fit: no elliptical solution")
    a1 = eigenvectors[:, valid[np.argmin(np.abs(np.real(eigenvalues[valid])))]]
    a2 = T @ a1
    A, B, Cc, D, E, F = a1[0], a1[1], a1[2], a2[0], a2[1], a2[2]
    conic_scaled = np.array([[A, B / 2.0, D / 2.0], [B / 2.0, Cc, E / 2.0], [D / 2.0, E / 2.0, F]])
    H = np.array([[scale, 0.0, -scale * mean[0]], [0.0, scale, -scale * mean[1]], [0.0, 0.0, 1.0]])
    return normalize_conic(H.T @ conic_scaled @ H)


def sampson_distances(C: np.ndarray, points: np.ndarray) -> np.ndarray:
    """First-order geometric (Sampson) distances (px) of (N, 2) points to a conic, as
    :func:`fgloc.geometry.conics.sampson_distances` (same arithmetic, same values)."""
    n = len(points)
    h = np.empty((n, 3))
    h[:, :2] = points
    h[:, 2] = 1.0
    value = np.einsum("ni,ij,nj->n", h, C, h)
    gradient = 2.0 * (h @ C)[:, :2]
    norm = np.sqrt(gradient[:, 0] * gradient[:, 0] + gradient[:, 1] * gradient[:, 1])
    return np.abs(value) / np.maximum(norm, 1e-300)
