"""Conics: circle projection, ellipse parameters, fitting and circle pose from a conic.

A conic is the symmetric 3x3 matrix ``C = [[a, b, d], [b, c, e], [d, e, f]]`` with
``[u, v, 1] C [u, v, 1]^T = 0`` (docs/design.md). In normalized camera coordinates it is written ``Q``;
in undistorted pixel coordinates ``C = K^-T Q K^-1`` so that ``Q = K^T C K``. Conics are defined up
to scale; functions that return one normalize it with :func:`normalize_conic`.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np
from numba import njit

from fgloc.base.errors import GeometryError


@dataclass(frozen=True)
class EllipseParameters:
    """An ellipse by its centre (px), semi-axes (``major >= minor``, px) and the angle of the major
    axis from the image u-axis toward v (rad, in [0, pi))."""

    center: tuple[float, float]
    major: float
    minor: float
    angle: float


@dataclass(frozen=True)
class CirclePose:
    """One solution of the circle pose from its image: centre ``p`` and unit normal ``n`` in the
    camera frame C (the normal points toward the camera, ``n_z < 0``)."""

    center: np.ndarray
    normal: np.ndarray


def coefficients_to_matrix(coefficients: np.ndarray) -> np.ndarray:
    """``(a, b, c, d, e, f)`` of docs/design.md (``b, d, e`` are the half cross terms) to the 3x3 conic."""
    a, b, c, d, e, f = np.asarray(coefficients, dtype=float)
    return np.array([[a, b, d], [b, c, e], [d, e, f]])


def matrix_to_coefficients(C: np.ndarray) -> np.ndarray:
    """The 3x3 conic to its six coefficients ``(a, b, c, d, e, f)``."""
    C = np.asarray(C, dtype=float)
    return np.array([C[0, 0], C[0, 1], C[1, 1], C[0, 2], C[1, 2], C[2, 2]])


def normalize_conic(C: np.ndarray) -> np.ndarray:
    """Scale a conic to unit Frobenius norm with the sign that makes ``a + c > 0`` (for an ellipse
    this gives the two positive eigenvalues the circle-pose formula expects)."""
    C = np.asarray(C, dtype=float)
    C = 0.5 * (C + C.T)
    flat = C.ravel()
    norm = math.sqrt(float(flat.dot(flat)))  # np.linalg.norm's Frobenius norm, without its dispatch
    if not math.isfinite(norm) or norm == 0.0:  # (math's test of the Python float: np.isfinite's verdict)
        raise GeometryError("conic is zero or not finite")
    sign = 1.0 if C[0, 0] + C[1, 1] >= 0.0 else -1.0
    return sign * C / norm


def circle_to_normalized_conic(center: np.ndarray, normal: np.ndarray, radius: float) -> np.ndarray:
    """Image conic ``Q`` of a 3D circle (centre and normal in the camera frame, metres) in normalized
    camera coordinates ``x = (X/Z, Y/Z, 1)``.

    A ray ``x`` meets the circle's plane at ``(n.c / n.x) x``; it lies on the circle when
    ``|(n.c) x - (n.x) c|^2 = r^2 (n.x)^2``, a quadratic form in ``x``.
    """
    c = np.asarray(center, dtype=float)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    d = float(n @ c)
    Q = d * d * np.eye(3) - d * (np.outer(c, n) + np.outer(n, c)) + (c @ c - radius * radius) * np.outer(n, n)
    return normalize_conic(Q)


def circle_to_pixel_conic(center: np.ndarray, normal: np.ndarray, radius: float, K: np.ndarray) -> np.ndarray:
    """Image conic ``C = K^-T Q K^-1`` of a 3D circle in undistorted pixel coordinates."""
    K_inv = np.linalg.inv(K)
    return normalize_conic(K_inv.T @ circle_to_normalized_conic(center, normal, radius) @ K_inv)


def pixel_to_normalized_conic(C: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``Q = K^T C K``, normalized."""
    return normalize_conic(K.T @ C @ K)


def translate_conic(C_patch: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Conic of a patch whose pixel (0, 0) sits at image pixel (dx, dy), in image coordinates:
    ``C_img = T^T C_patch T`` with ``T = [[1, 0, -dx], [0, 1, -dy], [0, 0, 1]]``."""
    T = np.array([[1.0, 0.0, -dx], [0.0, 1.0, -dy], [0.0, 0.0, 1.0]])
    return T.T @ np.asarray(C_patch, dtype=float) @ T


def is_ellipse(C: np.ndarray) -> bool:
    """True when the conic is a real, non-degenerate ellipse."""
    C = np.asarray(C, dtype=float)
    if C[0, 0] * C[1, 1] - C[0, 1] ** 2 <= 0.0:
        return False
    # Real (not imaginary): the centre value has the opposite sign of a.
    return bool(np.linalg.det(C) * (C[0, 0] + C[1, 1]) < 0.0)


def conic_to_ellipse(C: np.ndarray) -> EllipseParameters:
    """Centre, semi-axes and angle of an ellipse conic; :class:`GeometryError` if it is none."""
    C = normalize_conic(C)
    if not is_ellipse(C):
        raise GeometryError("conic is not a real ellipse")
    A = C[:2, :2]
    center = -np.linalg.solve(A, C[:2, 2])
    # Value of the quadratic form at the centre: x^T A x = -f_c defines the ellipse about it.
    f_center = C[2, 2] + C[:2, 2] @ center
    eigenvalues, eigenvectors = np.linalg.eigh(A)
    semi = np.sqrt(-f_center / eigenvalues)  # eigenvalues ascending -> semi descending
    major_axis = eigenvectors[:, 0]
    angle = float(np.arctan2(major_axis[1], major_axis[0]) % np.pi)
    return EllipseParameters((float(center[0]), float(center[1])), float(semi[0]), float(semi[1]), angle)


def ellipse_to_conic(ellipse: EllipseParameters) -> np.ndarray:
    """The (normalized) conic of an ellipse given by its parameters."""
    cx, cy = ellipse.center
    ca, sa = np.cos(ellipse.angle), np.sin(ellipse.angle)
    Rm = np.array([[ca, -sa], [sa, ca]])
    A = Rm @ np.diag([1.0 / ellipse.major**2, 1.0 / ellipse.minor**2]) @ Rm.T
    c = np.array([cx, cy])
    C = np.zeros((3, 3))
    C[:2, :2] = A
    C[:2, 2] = C[2, :2] = -A @ c
    C[2, 2] = c @ A @ c - 1.0
    return normalize_conic(C)


def sample_ellipse(ellipse: EllipseParameters, angles: np.ndarray) -> np.ndarray:
    """Points (N, 2) on an ellipse at the given parametric angles (rad)."""
    ca, sa = np.cos(ellipse.angle), np.sin(ellipse.angle)
    x = ellipse.major * np.cos(angles)
    y = ellipse.minor * np.sin(angles)
    return np.column_stack(
        [ellipse.center[0] + ca * x - sa * y, ellipse.center[1] + sa * x + ca * y]
    )


def algebraic_residuals(C: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``[u, v, 1] C [u, v, 1]^T`` for each of (N, 2) points."""
    h = np.column_stack([points, np.ones(len(points))])
    return np.einsum("ni,ij,nj->n", h, C, h)


def sampson_distances(C: np.ndarray, points: np.ndarray) -> np.ndarray:
    """First-order geometric (Sampson) distance in pixels of (N, 2) points to a conic.

    Arrays are filled in place rather than stacked: the ellipse detector calls this some 80 times
    per patch on 20-400 points, where numpy's per-call overhead dominates."""
    n = len(points)
    h = np.empty((n, 3))
    h[:, :2] = points
    h[:, 2] = 1.0
    value = np.einsum("ni,ij,nj->n", h, C, h)
    gradient = 2.0 * (h @ C)[:, :2]
    norm = np.sqrt(gradient[:, 0] * gradient[:, 0] + gradient[:, 1] * gradient[:, 1])
    return np.abs(value) / np.maximum(norm, 1e-300)


_SINGLE_UP_TO = 2  # sets up to which the batched functions call the single ones (faster, same values)
_ROW_FACTORS = np.array([[0.5], [-1.0], [0.5]])
_CONIC_INDEX = np.array([0, 1, 3, 1, 2, 4, 3, 4, 5])
_CONIC_FACTORS = np.array([1.0, 0.5, 0.5, 0.5, 1.0, 0.5, 0.5, 0.5, 1.0])


def _scatter_matrices(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Halir-Flusser scatter matrices ``S1, S2, S3`` of (N, 2) points after centring and scaling
    (Hartley-style), with the mean and the scale used."""
    n = len(points)
    # (np.add.reduce / n is what np.mean computes, without its dispatch)
    mean = np.add.reduce(points, axis=0) / n
    centred = points - mean
    spread = centred * centred
    rms = math.sqrt(float(np.add.reduce(spread[:, 0] + spread[:, 1]) / n))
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
    return D1.T @ D1, D1.T @ D2, D2.T @ D2, mean, scale


def fit_ellipse(points: np.ndarray) -> np.ndarray:
    """Direct least-squares ellipse fit (Fitzgibbon et al. 1999) in the numerically stable form of
    Halir and Flusser (1998). Points are centred and scaled first (Hartley-style), which keeps the
    scatter matrix well conditioned for small, distant ellipses. Arrays are filled in place (the detector fits ~40 candidates per patch). Returns a normalized conic;
    :class:`GeometryError` when fewer than 5 points or no ellipse fits."""
    points = np.asarray(points, dtype=float)
    n = len(points)
    if n < 5:
        raise GeometryError(f"ellipse fit needs at least 5 points, got {n}")
    S1, S2, S3, mean, scale = _scatter_matrices(points)
    try:
        T = -np.linalg.solve(S3, S2.T)
    except np.linalg.LinAlgError as error:
        raise GeometryError("ellipse fit: degenerate point set") from error
    M = S1 + S2 @ T
    M = M[[2, 1, 0]] * _ROW_FACTORS  # rows M2 / 2, -M1, M0 / 2 (exact scalings)
    eigenvalues, eigenvectors = np.linalg.eig(M)
    eigenvectors = np.real(eigenvectors)
    condition = 4.0 * eigenvectors[0] * eigenvectors[2] - eigenvectors[1] ** 2
    valid = np.flatnonzero(condition > 0.0)
    if len(valid) == 0:
        raise GeometryError("ellipse fit: no elliptical solution")
    a1 = eigenvectors[:, valid[np.argmin(np.abs(np.real(eigenvalues[valid])))]]
    a2 = T @ a1
    # [[A, B/2, D/2], [B/2, C, E/2], [D/2, E/2, F]] from (A, B, C) = a1, (D, E, F) = a2
    conic_scaled = (np.concatenate([a1, a2])[_CONIC_INDEX] * _CONIC_FACTORS).reshape(3, 3)
    H = np.array([[scale, 0.0, -scale * mean[0]], [0.0, scale, -scale * mean[1]], [0.0, 0.0, 1.0]])
    return normalize_conic(H.T @ conic_scaled @ H)


def circle_poses_from_conic(Q: np.ndarray, radius: float) -> list[CirclePose]:
    """The two circle poses (camera frame) consistent with a normalized-camera conic ``Q`` and the
    circle's radius (Kanatani 1993; paper section III-B-1, docs/design.md formula).

    With ``lambda1 >= lambda2 > 0 > lambda3`` and eigenvectors ``v1, v2, v3``, the sign ``s3`` is fixed
    by chirality (``p_z > 0``) and the pair ``(s1, s2)`` up to a common sign by ``n_z < 0``, which leaves
    two solutions. A fronto-parallel circle gives two identical ones.
    """
    Q = normalize_conic(Q)
    eigenvalues, eigenvectors = np.linalg.eigh(Q)
    if np.sum(eigenvalues > 0.0) == 1:
        eigenvalues, eigenvectors = -eigenvalues, eigenvectors
        Q = -Q
        eigenvalues, eigenvectors = np.linalg.eigh(Q)
    positives = eigenvalues > 0.0
    if np.sum(positives) != 2:
        raise GeometryError("conic does not have signature (2, 1): not the image of a circle")
    order = np.argsort(eigenvalues)[::-1]  # lambda1 >= lambda2 > 0 > lambda3
    l1, l2, l3 = eigenvalues[order]
    v1, _, v3 = eigenvectors[:, order[0]], eigenvectors[:, order[1]], eigenvectors[:, order[2]]
    alpha = np.sqrt(max(l1 - l2, 0.0) / (l1 - l3))
    beta = np.sqrt(max(l2 - l3, 0.0) / (l1 - l3))
    scale = radius / np.sqrt(-l1 * l3)
    solutions: list[CirclePose] = []
    for s1, s2 in ((1.0, 1.0), (1.0, -1.0)):
        n = s1 * alpha * v1 + s2 * beta * v3
        p = scale * (s1 * l3 * alpha * v1 + s2 * l1 * beta * v3)
        if n[2] > 0.0:  # normal toward the camera
            n = -n
            p = -p  # flipping (s1, s2) together flips p as well
        if p[2] < 0.0:  # s3: in front of the camera
            p = -p
        solutions.append(CirclePose(center=p, normal=n / np.linalg.norm(n)))
    return solutions


def disambiguate_normals(first: list[CirclePose], second: list[CirclePose]) -> tuple[int, int]:
    """Indices ``(i, j)`` of the solutions of two coplanar markers whose normals agree best
    (``argmax n_1i . n_2j``, paper section III-B-1)."""
    best = max(
        ((i, j) for i in range(len(first)) for j in range(len(second))),
        key=lambda ij: float(first[ij[0]].normal @ second[ij[1]].normal),
    )
    return best


def normalize_conics(conics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`normalize_conic` of a stack of conics (k, 3, 3), bit for bit the same values (the norm
    by stacked matrix products, which numpy hands to the same BLAS dot per conic); ``(conics,
    ok)``, ``ok`` False (and the conic NaN) where :func:`normalize_conic` would raise."""
    C = np.asarray(conics, dtype=float)
    if len(C) <= _SINGLE_UP_TO:
        out, ok = np.full((len(C), 3, 3), np.nan), np.zeros(len(C), bool)
        for i, conic in enumerate(C):
            try:
                out[i], ok[i] = normalize_conic(conic), True
            except GeometryError:
                pass
        return out, ok
    C = 0.5 * (C + np.swapaxes(C, 1, 2))
    flat = C.reshape(len(C), 1, 9)
    with np.errstate(invalid="ignore", over="ignore"):
        norm = np.sqrt((flat @ np.swapaxes(flat, 1, 2))[:, 0, 0])
    ok = np.isfinite(norm) & (norm != 0.0)
    sign = np.where(C[:, 0, 0] + C[:, 1, 1] >= 0.0, 1.0, -1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        C = sign[:, None, None] * C / norm[:, None, None]
    C[~ok] = np.nan
    return C, ok


def circle_poses_batch(Q: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both circle poses for each of (N, 3, 3) normalized-camera conics: centres (N, 2, 3) and unit
    normals (N, 2, 3), the same two solutions and conventions as
    :func:`circle_poses_from_conic` (``p_z > 0``, ``n_z < 0``). Rows that are
    not images of a circle come back NaN. The order of the two solutions is not meaningful (it
    follows the eigenvectors' signs)."""
    Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, 3, 3)
    radius = np.ascontiguousarray(np.broadcast_to(np.asarray(radius, dtype=float), (len(Q),)))
    return _circle_poses_kernel(Q, radius)


@njit(cache=True)
def _symmetric_unit_into(Q, out):
    """``(Q + Q^T) / 2`` scaled to unit Frobenius norm, into ``out`` (3, 3): the normalization every
    conic kernel starts with."""
    norm = 0.0
    for i in range(3):
        for j in range(3):
            out[i, j] = 0.5 * (Q[i, j] + Q[j, i])
            norm += out[i, j] * out[i, j]
    norm = np.sqrt(norm)
    for i in range(3):
        for j in range(3):
            out[i, j] /= norm


@njit(cache=True)
def _symmetric_eigen3(A, w, V):
    """Eigenvalues ``w`` (ascending) and eigenvectors (columns of ``V``) of the symmetric 3x3 ``A``
    (overwritten) by cyclic Jacobi rotations, to rounding: LAPACK's batched ``eigh`` spent more on
    calling overhead than on the 3x3 work (it was most of the fix front end's time)."""
    for i in range(3):
        for j in range(3):
            V[i, j] = 1.0 if i == j else 0.0
    for _ in range(60):
        off = A[0, 1] * A[0, 1] + A[0, 2] * A[0, 2] + A[1, 2] * A[1, 2]
        scale = A[0, 0] * A[0, 0] + A[1, 1] * A[1, 1] + A[2, 2] * A[2, 2] + off
        if not off > 1e-36 * scale:  # off-diagonal below rounding (or not finite)
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            apq = A[p, q]
            if apq == 0.0:
                continue
            theta = (A[q, q] - A[p, p]) / (2.0 * apq)
            t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
            c = 1.0 / np.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):  # A <- A J (columns p, q)
                akp, akq = A[k, p], A[k, q]
                A[k, p] = c * akp - s * akq
                A[k, q] = s * akp + c * akq
            for k in range(3):  # A <- J^T A (rows p, q)
                apk, aqk = A[p, k], A[q, k]
                A[p, k] = c * apk - s * aqk
                A[q, k] = s * apk + c * aqk
            A[p, q] = 0.0
            A[q, p] = 0.0
            for k in range(3):
                vkp, vkq = V[k, p], V[k, q]
                V[k, p] = c * vkp - s * vkq
                V[k, q] = s * vkp + c * vkq
    for i in range(3):
        w[i] = A[i, i]
    for i in range(2):  # sort ascending (three elements)
        for j in range(2 - i):
            if w[j] > w[j + 1]:
                w[j], w[j + 1] = w[j + 1], w[j]
                for k in range(3):
                    V[k, j], V[k, j + 1] = V[k, j + 1], V[k, j]


@njit(cache=True)
def _circle_poses_kernel(Q_in, radius):
    """:func:`circle_poses_batch` per conic (the closed form of :func:`circle_poses_from_conic`)."""
    N = Q_in.shape[0]
    centers = np.full((N, 2, 3), np.nan)
    normals = np.full((N, 2, 3), np.nan)
    A = np.empty((3, 3))
    V = np.empty((3, 3))
    w = np.empty(3)
    for i in range(N):
        _symmetric_unit_into(Q_in[i], A)
        _symmetric_eigen3(A, w, V)
        if (w[0] > 0.0) + (w[1] > 0.0) + (w[2] > 0.0) == 1:  # two positive eigenvalues required: flip the conic's sign
            l1, l2, l3 = -w[0], -w[1], -w[2]
            v1, v3 = V[:, 0], V[:, 2]
        else:
            l1, l2, l3 = w[2], w[1], w[0]
            v1, v3 = V[:, 2], V[:, 0]
        if not (l1 >= l2 and l2 > 0.0 and l3 < 0.0):
            continue
        span = l1 - l3
        alpha = np.sqrt(max(l1 - l2, 0.0) / span)
        beta = np.sqrt(max(l2 - l3, 0.0) / span)
        scale = radius[i] / np.sqrt(-l1 * l3)
        for k in range(2):
            s2 = 1.0 if k == 0 else -1.0
            n0 = alpha * v1[0] + s2 * beta * v3[0]
            n1 = alpha * v1[1] + s2 * beta * v3[1]
            n2 = alpha * v1[2] + s2 * beta * v3[2]
            p0 = scale * (l3 * alpha * v1[0] + s2 * l1 * beta * v3[0])
            p1 = scale * (l3 * alpha * v1[1] + s2 * l1 * beta * v3[1])
            p2 = scale * (l3 * alpha * v1[2] + s2 * l1 * beta * v3[2])
            toward = -1.0 if n2 > 0.0 else 1.0
            n0, n1, n2, p0, p1, p2 = n0 * toward, n1 * toward, n2 * toward, p0 * toward, p1 * toward, p2 * toward
            front = -1.0 if p2 < 0.0 else 1.0
            length = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            normals[i, k, 0], normals[i, k, 1], normals[i, k, 2] = n0 / length, n1 / length, n2 / length
            centers[i, k, 0], centers[i, k, 1], centers[i, k, 2] = p0 * front, p1 * front, p2 * front
    return centers, normals


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (N, 3) orthogonal to the unit vectors ``n`` (N, 3) and to each other:
    ``a = n x h / |n x h|`` with ``h`` the x axis (the y axis where ``n`` is near x), ``b = n x a``."""
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    a = np.cross(n, helper)
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    return a, np.cross(n, a)


def circle_centre_given_normal(Q: np.ndarray, normal: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Centre (N, 3) of the circle of radius ``radius`` (N,) whose plane has the unit normal
    ``normal`` (N, 3, camera frame) in the cone of each normalized-camera conic ``Q`` (N, 3, 3).

    The image of the centre is the pole of the plane's vanishing line ``n``: ``c ~ Q^-1 n``. On the
    plane ``n . X = -h`` the centre is ``X0 = -h Q^-1 n / (n^T Q^-1 n)`` and the cone cuts the conic
    ``[u v] M [u v]^T = -X0^T Q X0`` (``M = E^T Q E``, ``E`` a basis of the plane), whose
    area-equivalent radius is ``h / sqrt(-n^T Q^-1 n sqrt(det M))``; equating it with ``radius``
    gives ``h``. Exact for the true normal (the same centre as Kanatani's solution); a slightly
    wrong normal (the section is then an ellipse) moves the centre by an amount odd in the normal's
    error (~1 mm at 7 m for 0.2 deg), so an independent zero-mean normal error adds no bias. Rows
    where no such section exists come back NaN (a singular ``Q`` too)."""
    Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, 3, 3)
    normal = np.ascontiguousarray(normal, dtype=float).reshape(-1, 3)
    radius = np.ascontiguousarray(np.broadcast_to(np.asarray(radius, dtype=float), (len(Q),)))
    return _centre_given_normal_kernel(Q, normal, radius)


@njit(cache=True, error_model="numpy")
def _centre_given_normal_kernel(Q_in, normal, radius):
    # Row by row, compiled: the fix front end calls this on every conic 17 times per run (the
    # covariance's central differences), where numpy's batched 3x3 inverse and determinant cost
    # most of its time. Q^-1 by the adjugate; the tangent basis as in tangent_basis.
    N = Q_in.shape[0]
    X0 = np.empty((N, 3))
    Q = np.empty((3, 3))
    Qi = np.empty((3, 3))
    for r in range(N):
        _symmetric_unit_into(Q_in[r], Q)
        nn = np.sqrt(normal[r, 0] ** 2 + normal[r, 1] ** 2 + normal[r, 2] ** 2)
        n0, n1, n2 = normal[r, 0] / nn, normal[r, 1] / nn, normal[r, 2] / nn
        c00 = Q[1, 1] * Q[2, 2] - Q[1, 2] * Q[2, 1]
        c01 = Q[1, 2] * Q[2, 0] - Q[1, 0] * Q[2, 2]
        c02 = Q[1, 0] * Q[2, 1] - Q[1, 1] * Q[2, 0]
        det_Q = Q[0, 0] * c00 + Q[0, 1] * c01 + Q[0, 2] * c02
        Qi[0, 0], Qi[1, 0], Qi[2, 0] = c00 / det_Q, c01 / det_Q, c02 / det_Q
        Qi[0, 1] = (Q[0, 2] * Q[2, 1] - Q[0, 1] * Q[2, 2]) / det_Q
        Qi[1, 1] = (Q[0, 0] * Q[2, 2] - Q[0, 2] * Q[2, 0]) / det_Q
        Qi[2, 1] = (Q[0, 1] * Q[2, 0] - Q[0, 0] * Q[2, 1]) / det_Q
        Qi[0, 2] = (Q[0, 1] * Q[1, 2] - Q[0, 2] * Q[1, 1]) / det_Q
        Qi[1, 2] = (Q[0, 2] * Q[1, 0] - Q[0, 0] * Q[1, 2]) / det_Q
        Qi[2, 2] = (Q[0, 0] * Q[1, 1] - Q[0, 1] * Q[1, 0]) / det_Q
        m0 = Qi[0, 0] * n0 + Qi[0, 1] * n1 + Qi[0, 2] * n2
        m1 = Qi[1, 0] * n0 + Qi[1, 1] * n1 + Qi[1, 2] * n2
        m2 = Qi[2, 0] * n0 + Qi[2, 1] * n1 + Qi[2, 2] * n2
        q = n0 * m0 + n1 * m1 + n2 * m2
        sign = 1.0 if q < 0.0 else -1.0  # the conic's sign for which n^T Q^-1 n < 0
        m0, m1, m2, q = m0 * sign, m1 * sign, m2 * sign, q * sign
        # Tangent basis: a = n x h / |n x h| (h the x axis, the y axis where n is near x), b = n x a.
        if abs(n0) < 0.9:
            a0, a1, a2 = 0.0, n2, -n1
        else:
            a0, a1, a2 = -n2, 0.0, n0
        na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        a0, a1, a2 = a0 / na, a1 / na, a2 / na
        b0, b1, b2 = n1 * a2 - n2 * a1, n2 * a0 - n0 * a2, n0 * a1 - n1 * a0
        Qa0 = sign * (Q[0, 0] * a0 + Q[0, 1] * a1 + Q[0, 2] * a2)
        Qa1 = sign * (Q[1, 0] * a0 + Q[1, 1] * a1 + Q[1, 2] * a2)
        Qa2 = sign * (Q[2, 0] * a0 + Q[2, 1] * a1 + Q[2, 2] * a2)
        Qb0 = sign * (Q[0, 0] * b0 + Q[0, 1] * b1 + Q[0, 2] * b2)
        Qb1 = sign * (Q[1, 0] * b0 + Q[1, 1] * b1 + Q[1, 2] * b2)
        Qb2 = sign * (Q[2, 0] * b0 + Q[2, 1] * b1 + Q[2, 2] * b2)
        M00 = a0 * Qa0 + a1 * Qa1 + a2 * Qa2
        M01 = a0 * Qb0 + a1 * Qb1 + a2 * Qb2
        M10 = b0 * Qa0 + b1 * Qa1 + b2 * Qa2
        M11 = b0 * Qb0 + b1 * Qb1 + b2 * Qb2
        det = M00 * M11 - M01 * M10
        h = radius[r] * np.sqrt(-q * np.sqrt(det if det > 0.0 else np.nan))
        f = -h / q
        x0, x1, x2 = f * m0, f * m1, f * m2
        if x2 < 0.0:
            x0, x1, x2 = -x0, -x1, -x2
        if np.isfinite(x0) and np.isfinite(x1) and np.isfinite(x2):
            X0[r, 0], X0[r, 1], X0[r, 2] = x0, x1, x2
        else:
            X0[r, 0] = X0[r, 1] = X0[r, 2] = np.nan
    return X0


def conic_to_theta(C: np.ndarray) -> np.ndarray:
    """(N, 3, 3) ellipse conics to ``theta = (c_u, c_v, A11, A12, A22)`` with
    ``(x - c)^T A (x - c) = 1`` (px, 1/px^2). Non-ellipses give NaN rows."""
    C = np.asarray(C, dtype=float)
    A0 = C[:, :2, :2]
    det = A0[:, 0, 0] * A0[:, 1, 1] - A0[:, 0, 1] ** 2
    ok = det > 0.0
    safe = np.where(ok[:, None, None], A0, np.eye(2))
    c = -np.linalg.solve(safe, C[:, :2, 2:3])[:, :, 0]
    f_center = C[:, 2, 2] + np.einsum("ni,ni->n", C[:, :2, 2], c)
    ok &= f_center * A0[:, 0, 0] < 0.0
    A = safe / np.where(ok, -f_center, 1.0)[:, None, None]
    theta = np.column_stack([c, A[:, 0, 0], A[:, 0, 1], A[:, 1, 1]])
    theta[~ok] = np.nan
    return theta


def theta_to_conic(theta: np.ndarray) -> np.ndarray:
    """Inverse of :func:`conic_to_theta` (unnormalized conics, (N, 3, 3))."""
    c = theta[:, :2]
    A = np.empty((len(theta), 2, 2))
    A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1] = theta[:, 2], theta[:, 3], theta[:, 3], theta[:, 4]
    C = np.empty((len(theta), 3, 3))
    C[:, :2, :2] = A
    Ac = np.einsum("nij,nj->ni", A, c)
    C[:, :2, 2] = C[:, 2, :2] = -Ac
    C[:, 2, 2] = np.einsum("ni,ni->n", c, Ac) - 1.0
    return C


def ellipse_information(theta: np.ndarray, spacing_px: float = 1.0, samples: int = 64) -> np.ndarray:
    """Fisher information (N, 5, 5) of ``theta`` for unit edge-point noise (1 px, isotropic) with one
    edge point every ``spacing_px`` along the perimeter: ``sum_i g_i g_i^T`` with ``g_i = dF/dtheta / |grad_x F|``
    the normal displacement of the curve at point ``i`` per unit parameter change
    (``F = (x - c)^T A (x - c) - 1``), the perimeter sampled at ``samples`` angles."""
    A = np.empty((len(theta), 2, 2))
    A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1] = theta[:, 2], theta[:, 3], theta[:, 3], theta[:, 4]
    w, U = np.linalg.eigh(A)  # A = U diag(w) U^T, semi-axes 1/sqrt(w)
    axes = 1.0 / np.sqrt(np.clip(w, 1e-300, None))
    s = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    return _ellipse_information_kernel(np.ascontiguousarray(A), np.ascontiguousarray(U), np.ascontiguousarray(axes),
                                       np.cos(s), np.sin(s), float(spacing_px))


@njit(cache=True, error_model="numpy")
def _ellipse_information_kernel(A, U, axes, cos_s, sin_s, spacing_px):
    # Per conic and perimeter sample, compiled (numpy's (N, 64, 5) temporaries cost a third of the
    # fix front end's per-conic geometry): the point d = U (a cos s, b sin s) on the ellipse, its
    # share of the perimeter |(-a sin s, b cos s)| 2 pi / S per edge-point spacing, the gradient
    # 2 A d, and g = dF/dtheta / |grad| accumulated as weight g g^T.
    N, S = A.shape[0], cos_s.shape[0]
    info = np.zeros((N, 5, 5))
    g = np.empty(5)
    step = 2.0 * np.pi / S
    for n in range(N):
        for k in range(S):
            l0, l1 = cos_s[k] * axes[n, 0], sin_s[k] * axes[n, 1]
            d0 = U[n, 0, 0] * l0 + U[n, 0, 1] * l1
            d1 = U[n, 1, 0] * l0 + U[n, 1, 1] * l1
            t0, t1 = -sin_s[k] * axes[n, 0], cos_s[k] * axes[n, 1]
            weight = np.sqrt(t0 * t0 + t1 * t1) * step / spacing_px
            g0 = 2.0 * (A[n, 0, 0] * d0 + A[n, 0, 1] * d1)
            g1 = 2.0 * (A[n, 1, 0] * d0 + A[n, 1, 1] * d1)
            norm = np.sqrt(g0 * g0 + g1 * g1)
            g[0], g[1], g[2], g[3], g[4] = -g0 / norm, -g1 / norm, d0 * d0 / norm, 2.0 * d0 * d1 / norm, d1 * d1 / norm
            for i in range(5):
                wi = weight * g[i]
                for j in range(5):
                    info[n, i, j] += wi * g[j]
    return info


def theta_fit_covariance(C: np.ndarray, points: np.ndarray, ordered: bool = False) -> tuple[np.ndarray, float]:
    """Covariance (5, 5) of ``theta`` (:func:`conic_to_theta`) of an ellipse ``C`` fitted to the
    (N, 2) edge ``points`` it was fitted to, and the residual rms (px): ``s^2 (G^T G)^-1`` with
    ``G`` the rows ``g_i`` of :func:`ellipse_information` at the actual points (normal displacement
    of the curve per unit parameter change) and ``s^2 = sum r_i^2 / (N - 5)`` from the points'
    first-order geometric residuals. So the count, the arc the points cover (a partial arc leaves
    ``G^T G`` ill-conditioned along the axes it does not constrain) and the edge noise the image
    really had (contrast, blur, compression) all enter, as they do in the first-order covariance of
    a geometric fit. With ``ordered`` (the points follow the curve, as edge samples along a ring's
    normals do) neighbouring residuals may be correlated (blur, defocus and compression spread the
    noise over more than the samples' spacing), which makes the points worth fewer independent
    ones: the covariance is multiplied by ``(1 + rho) / (1 - rho)`` for a positive lag-one
    correlation ``rho`` of the residuals (an AR(1) sequence's variance of the mean). Raises
    :class:`GeometryError` for fewer than 6 points or a non-ellipse."""
    points = np.asarray(points, dtype=float)
    n = len(points)
    if n < 6:
        raise GeometryError(f"conic covariance needs at least 6 edge points, got {n}")
    theta = conic_to_theta(np.asarray(C, dtype=float)[None])[0]
    if not np.all(np.isfinite(theta)):
        raise GeometryError("conic covariance: not an ellipse")
    A = np.array([[theta[2], theta[3]], [theta[3], theta[4]]])
    d = points - theta[:2]
    grad = 2.0 * d @ A
    norm = np.linalg.norm(grad, axis=1)
    F = np.einsum("ni,ij,nj->n", d, A, d) - 1.0
    G = np.column_stack([-grad[:, 0], -grad[:, 1], d[:, 0] ** 2, 2.0 * d[:, 0] * d[:, 1], d[:, 1] ** 2]) / norm[:, None]
    residual = F / norm
    s2 = float(residual @ residual) / (n - 5)
    if ordered:
        centred = residual - residual.mean()
        rho = float(centred[:-1] @ centred[1:]) / max(float(centred @ centred), 1e-300)
        rho = min(max(rho, 0.0), 0.9)
        s2 *= (1.0 + rho) / (1.0 - rho)
    information = G.T @ G
    try:
        covariance = s2 * np.linalg.inv(information)
    except np.linalg.LinAlgError as error:
        raise GeometryError("conic covariance: the edge points do not constrain the ellipse") from error
    return 0.5 * (covariance + covariance.T), math.sqrt(s2)
