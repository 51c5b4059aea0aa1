"""Compiled (numba, nopython) kernels of the ellipse detector's hot loops.

The detector's stages were numpy over arrays of a few dozen to a few hundred elements, where the
per-call overhead of numpy, not the arithmetic, was most of the time. These kernels do the same
arithmetic element by element in one compiled call per stage (over all candidates), as small pure
functions over arrays. ``cache=True`` keeps the machine code in ``__pycache__`` next to this file,
so only the first call on a machine (after each edit of this file) pays the compilation; the
three stage kernels release the GIL (the video reader thread runs meanwhile).

- :func:`bilinear_at`, :func:`bilinear_pair`: bilinear sample with replicated border, the
  arithmetic of OpenCV 5's ``cv2.remap(INTER_LINEAR, BORDER_REPLICATE)`` on float32 images and
  maps (two fused multiply-adds along x, one along y), to the bit on the cases tested.
- :func:`fit_ellipse_hf`: the Halir-Flusser direct fit of :func:`fgloc.base.geometry.conics.fit_ellipse`
  (centring and scaling, scatter matrices, the reduced 3x3 eigenproblem solved from its
  characteristic cubic with Newton polishing and eigenvectors from row cross products).
- :func:`conic_parameters`: :func:`fgloc.base.geometry.conics.conic_to_ellipse` (closed-form 2x2 eigen).
- :func:`refine_all`: the iterated subpixel refinement of :mod:`vision.ellipse.refine` for all
  seeds: edge points along the normals, the contrast filter, the robust fit, convergence and the
  visibility give-up, and the final record statistics.
- :func:`group_arcs`: the grouping of :mod:`vision.ellipse.grouping` (region rows on demand, trial
  fits, far-arc skipping, salient absorption) for all query arcs of a patch.
- :func:`segment_ridges`: the ridge points and straightness statistics of
  :func:`vision.ellipse.segments.analyse_segments` for all segments.
- :func:`link_greedy`, :func:`split_chains`: the greedy linking of curved segments and the split
  of the chains before they close (:func:`vision.ellipse.arcs.link_arcs`).
- :func:`scaled_ellipse_responses`: the partner search's responses of scaled copies of a found
  edge (:func:`vision.ellipse.partner.scale_responses`).
- :func:`mean_shift_labels`: the flat-kernel mean shift of the candidates' clustering
  (:func:`vision.ellipse.clustering.mean_shift`).

Each stage kernel has an oracle in tests/oracles/ellipse.py, the plain loop over one segment, query
arc or ellipse that defines its result, which the tests compare it with: the same groups, inliers
and decisions, values to ~1e-9 (the 3x3 eigenvector and solves are not LAPACK's, so the last bits
differ).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_STEP = 0.5
_BROAD_LOBE = 3
_MIN_INLIER_THRESHOLD = 0.2
_ROBUST_PASSES = 3
_STEP_LO, _STEP_HI = 0.65, 1.5
_INSERTION_MEDIAN = 32  # values up to which median_of sorts (faster than a selection there)


@njit(cache=True, inline="always")
def _fma32(a, b, c):
    # float32 fused multiply-add: the float64 product of two float32 values is exact
    return np.float32(np.float64(a) * np.float64(b) + np.float64(c))


@njit(cache=True, inline="always")
def _cell(h, w, x, y):
    """The bilinear cell of (x, y) in an h x w image: clamped corner columns/rows and the float32
    weights (as cv2.remap computes them)."""
    x0 = int(x)  # floor (int truncates toward zero)
    if x0 > x:
        x0 -= 1
    y0 = int(y)
    if y0 > y:
        y0 -= 1
    ax = np.float32(x - np.float32(x0))
    ay = np.float32(y - np.float32(y0))
    xa = min(max(x0, 0), w - 1)
    xb = min(max(x0 + 1, 0), w - 1)
    ya = min(max(y0, 0), h - 1)
    yb = min(max(y0 + 1, 0), h - 1)
    return xa, xb, ya, yb, ax, ay


@njit(cache=True, inline="always")
def bilinear_at(image, x, y):
    """Bilinear sample of a float32 image at (x, y) (float32 coordinates), border replicated."""
    h, w = image.shape
    xa, xb, ya, yb, ax, ay = _cell(h, w, x, y)
    p00, p01 = image[ya, xa], image[ya, xb]
    p10, p11 = image[yb, xa], image[yb, xb]
    t0 = _fma32(ax, p01 - p00, p00)
    t1 = _fma32(ax, p11 - p10, p10)
    return _fma32(ay, t1 - t0, t0)


@njit(cache=True, inline="always")
def bilinear_pair(first, second, x, y):
    """:func:`bilinear_at` of two images of one shape (e.g. both gradient components) at one
    position, the cell and weights found once."""
    h, w = first.shape
    xa, xb, ya, yb, ax, ay = _cell(h, w, x, y)
    p00, p01, p10, p11 = first[ya, xa], first[ya, xb], first[yb, xa], first[yb, xb]
    t0 = _fma32(ax, p01 - p00, p00)
    t1 = _fma32(ax, p11 - p10, p10)
    q00, q01, q10, q11 = second[ya, xa], second[ya, xb], second[yb, xa], second[yb, xb]
    u0 = _fma32(ax, q01 - q00, q00)
    u1 = _fma32(ax, q11 - q10, q10)
    return _fma32(ay, t1 - t0, t0), _fma32(ay, u1 - u0, u0)


@njit(cache=True, inline="always")
def _interior_cell(x, y):
    """:func:`_cell` of a position with 0 <= x < w - 1 and 0 <= y < h - 1, where the clamps do
    nothing and truncation is the floor: the same corners and weights, fewer instructions."""
    x0 = int(x)
    y0 = int(y)
    return x0, y0, np.float32(x - np.float32(x0)), np.float32(y - np.float32(y0))


@njit(cache=True, inline="always")
def bilinear_interior(image, x, y):
    """:func:`bilinear_at` of an interior position (:func:`_interior_cell`): the same value."""
    x0, y0, ax, ay = _interior_cell(x, y)
    p00, p01 = image[y0, x0], image[y0, x0 + 1]
    p10, p11 = image[y0 + 1, x0], image[y0 + 1, x0 + 1]
    t0 = _fma32(ax, p01 - p00, p00)
    t1 = _fma32(ax, p11 - p10, p10)
    return _fma32(ay, t1 - t0, t0)


@njit(cache=True, inline="always")
def bilinear_pair_interior(first, second, x, y):
    """:func:`bilinear_pair` of an interior position (:func:`_interior_cell`): the same values."""
    x0, y0, ax, ay = _interior_cell(x, y)
    p00, p01, p10, p11 = first[y0, x0], first[y0, x0 + 1], first[y0 + 1, x0], first[y0 + 1, x0 + 1]
    t0 = _fma32(ax, p01 - p00, p00)
    t1 = _fma32(ax, p11 - p10, p10)
    q00, q01, q10, q11 = second[y0, x0], second[y0, x0 + 1], second[y0 + 1, x0], second[y0 + 1, x0 + 1]
    u0 = _fma32(ax, q01 - q00, q00)
    u1 = _fma32(ax, q11 - q10, q10)
    return _fma32(ay, t1 - t0, t0), _fma32(ay, u1 - u0, u0)


@njit(cache=True, inline="always")
def _segment_interior(x0, y0, x1, y1, h, w):
    """Every point of the segment (x0, y0)-(x1, y1), rounded to float32, is an interior position
    of an h x w image (a margin of 1 px covers the rounding of the points between the ends)."""
    return (min(x0, x1) >= 1.0 and max(x0, x1) <= w - 2.0 and min(y0, y1) >= 1.0 and max(y0, y1) <= h - 2.0)


@njit(cache=True)
def bilinear_points(image, x, y):
    """:func:`bilinear_at` of arrays of positions (float64, rounded to float32 as cv2.remap's maps)."""
    out = np.empty(len(x), np.float32)
    for n in range(len(x)):
        out[n] = bilinear_at(image, np.float32(x[n]), np.float32(y[n]))
    return out


@njit(cache=True)
def _copy(src, dst):
    """dst[:] = src of 1-D arrays (a loop: slice assignment costs numba compile time)."""
    for i in range(len(src)):
        dst[i] = src[i]


@njit(cache=True)
def _copy_rows(src, a, b, dst, at):
    """dst[at : at + b - a] = src[a:b] of (n, 2) arrays."""
    for i in range(b - a):
        dst[at + i, 0] = src[a + i, 0]
        dst[at + i, 1] = src[a + i, 1]


@njit(cache=True)
def _matmul3(A, B):
    """A B of 3x3 matrices (loops: numba's ``@`` would go through BLAS and cost compile time)."""
    out = np.zeros((3, 3))
    for r in range(3):
        for c in range(3):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]
    return out


@njit(cache=True)
def median_of(values):
    """``np.median`` of a non-empty 1-D array of finite values (the middle element or the mean of
    the two middle ones): an insertion sort of a copy for a few values, a selection
    (``np.partition``) beyond, where the sort's n^2 / 4 moves were most of the refinement's time
    (the refinement takes several medians of a few hundred values per ellipse and pass)."""
    n = len(values)
    if n <= _INSERTION_MEDIAN:
        v = values.copy()
        for i in range(1, n):
            x = v[i]
            j = i - 1
            while j >= 0 and v[j] > x:
                v[j + 1] = v[j]
                j -= 1
            v[j + 1] = x
        return (v[(n - 1) // 2] + v[n // 2]) / 2.0
    v = np.partition(values, n // 2)
    upper = v[n // 2]
    if n % 2 == 1:
        return (upper + upper) / 2.0
    lower = v[0]  # the largest of the lower half (all <= upper) is the other middle element
    for i in range(1, n // 2):
        if v[i] > lower:
            lower = v[i]
    return (lower + upper) / 2.0


@njit(cache=True)
def _solve3(A, B):
    """X with A X = B (3x3, B 3xk) by Gaussian elimination with partial pivoting; ok False when singular."""
    M = A.copy()
    X = B.copy()
    k = X.shape[1]
    for c in range(3):
        p = c
        for r in range(c + 1, 3):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if M[p, c] == 0.0 or not math.isfinite(M[p, c]):
            return X, False
        if p != c:
            for j in range(3):
                M[c, j], M[p, j] = M[p, j], M[c, j]
            for j in range(k):
                X[c, j], X[p, j] = X[p, j], X[c, j]
        for r in range(c + 1, 3):
            f = M[r, c] / M[c, c]
            for j in range(c, 3):
                M[r, j] -= f * M[c, j]
            for j in range(k):
                X[r, j] -= f * X[c, j]
    for c in range(2, -1, -1):
        for j in range(k):
            s = X[c, j]
            for r in range(c + 1, 3):
                s -= M[c, r] * X[r, j]
            X[c, j] = s / M[c, c]
    return X, True


@njit(cache=True)
def _cubic_real_roots(M):
    """Real eigenvalues of a 3x3 matrix (roots of its characteristic cubic), Newton-polished."""
    tr = M[0, 0] + M[1, 1] + M[2, 2]
    minors = (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]) + (M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]) + (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
    det = (
        M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
        - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
        + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0])
    )
    # lambda^3 - tr lambda^2 + minors lambda - det = 0; depressed with lambda = t + tr / 3
    shift = tr / 3.0
    p = minors - tr * tr / 3.0
    q = -(2.0 * tr * tr * tr / 27.0 - tr * minors / 3.0 + det)
    # t^3 + p t + q = 0
    roots = np.empty(3)
    disc = (q / 2.0) ** 2 + (p / 3.0) ** 3
    if disc > 0.0:
        s = math.sqrt(disc)
        u = -q / 2.0 + s if q <= 0.0 else -q / 2.0 - s  # the larger in magnitude (no cancellation)
        cu = math.copysign(abs(u) ** (1.0 / 3.0), u)
        t = cu - p / (3.0 * cu) if cu != 0.0 else 0.0
        roots[0] = t + shift
        count = 1
    else:
        r = math.sqrt(max(-p / 3.0, 0.0))
        if r == 0.0:
            roots[0] = roots[1] = roots[2] = shift
        else:
            c = max(min(-q / (2.0 * r * r * r), 1.0), -1.0)
            phi = math.acos(c) / 3.0
            for j in range(3):
                roots[j] = 2.0 * r * math.cos(phi - 2.0 * math.pi * j / 3.0) + shift
        count = 3
    for j in range(count):  # Newton polish on the characteristic polynomial
        x = roots[j]
        for _ in range(3):
            f = ((x - tr) * x + minors) * x - det
            d = (3.0 * x - 2.0 * tr) * x + minors
            if d == 0.0:
                break
            step = f / d
            x -= step
            if abs(step) <= 1e-16 * abs(x):
                break
        roots[j] = x
    return roots[:count]


@njit(cache=True)
def _eigenvector(M, lam):
    """Unit eigenvector of a 3x3 matrix for a simple real eigenvalue: the largest cross product of
    two rows of ``M - lam I`` (orthogonal to all three rows)."""
    a0, a1, a2 = M[0, 0] - lam, M[0, 1], M[0, 2]
    b0, b1, b2 = M[1, 0], M[1, 1] - lam, M[1, 2]
    c0, c1, c2 = M[2, 0], M[2, 1], M[2, 2] - lam
    best = np.zeros(3)
    best_norm = -1.0
    for pair in range(3):
        if pair == 0:
            u0, u1, u2, v0, v1, v2 = a0, a1, a2, b0, b1, b2
        elif pair == 1:
            u0, u1, u2, v0, v1, v2 = a0, a1, a2, c0, c1, c2
        else:
            u0, u1, u2, v0, v1, v2 = b0, b1, b2, c0, c1, c2
        x = u1 * v2 - u2 * v1
        y = u2 * v0 - u0 * v2
        z = u0 * v1 - u1 * v0
        n = x * x + y * y + z * z
        if n > best_norm:
            best_norm = n
            best[0], best[1], best[2] = x, y, z
    if not best_norm > 0.0:
        return best, False
    s = math.sqrt(best_norm)
    best /= s
    return best, True


@njit(cache=True)
def normalize_conic_flat(C):
    """``fgloc.base.geometry.conics.normalize_conic`` of a 3x3 conic: (symmetrized, unit Frobenius norm,
    a + c >= 0), ok False when zero or not finite."""
    out = np.empty((3, 3))
    total = 0.0
    for i in range(3):
        for j in range(3):
            out[i, j] = 0.5 * (C[i, j] + C[j, i])
            total += out[i, j] * out[i, j]
    norm = math.sqrt(total)
    if not math.isfinite(norm) or norm == 0.0:
        return out, False
    sign = 1.0 if out[0, 0] + out[1, 1] >= 0.0 else -1.0
    for i in range(3):
        for j in range(3):
            out[i, j] = sign * out[i, j] / norm
    return out, True


@njit(cache=True)
def is_ellipse_conic(C):
    """``fgloc.base.geometry.conics.is_ellipse`` of a finite 3x3 conic."""
    for i in range(3):
        for j in range(3):
            if not math.isfinite(C[i, j]):
                return False
    if C[0, 0] * C[1, 1] - C[0, 1] ** 2 <= 0.0:
        return False
    det = (
        C[0, 0] * (C[1, 1] * C[2, 2] - C[1, 2] * C[2, 1])
        - C[0, 1] * (C[1, 0] * C[2, 2] - C[1, 2] * C[2, 0])
        + C[0, 2] * (C[1, 0] * C[2, 1] - C[1, 1] * C[2, 0])
    )
    return det * (C[0, 0] + C[1, 1]) < 0.0


@njit(cache=True)
def fit_ellipse_hf(points):
    """Halir-Flusser direct least-squares ellipse fit of (N, 2) points (as
    ``fgloc.base.geometry.conics.fit_ellipse``): (normalized conic 3x3, ok); ok False where that
    function raises (fewer than 5 points, a degenerate set, no elliptical solution)."""
    conic = np.full((3, 3), np.nan)
    n = points.shape[0]
    if n < 5:
        return conic, False
    mx = 0.0
    my = 0.0
    for i in range(n):
        mx += points[i, 0]
        my += points[i, 1]
    mx /= n
    my /= n
    spread = 0.0
    for i in range(n):
        dx = points[i, 0] - mx
        dy = points[i, 1] - my
        spread += dx * dx + dy * dy
    scale = math.sqrt(2.0) / max(math.sqrt(spread / n), 1e-12)
    # The scatter matrices S1 = D1^T D1, S2 = D1^T D2, S3 = D2^T D2 of the rows D1 = (x^2, xy, y^2),
    # D2 = (x, y, 1): their 18 distinct sums in scalars (each summed in point order, as the
    # matrices' entries were: the same values, a third of the time of 27 updates in memory).
    s_aa = s_ab = s_ac = s_bb = s_bc = s_cc = 0.0
    s_ax = s_ay = s_bx = s_by = s_cx = s_cy = 0.0
    s_a = s_b = s_c = s_x = s_y = s_1 = 0.0
    for i in range(n):
        x = (points[i, 0] - mx) * scale
        y = (points[i, 1] - my) * scale
        a, b, c = x * x, x * y, y * y
        s_aa += a * a
        s_ab += a * b
        s_ac += a * c
        s_bb += b * b
        s_bc += b * c
        s_cc += c * c
        s_ax += a * x
        s_ay += a * y
        s_bx += b * x
        s_by += b * y
        s_cx += c * x
        s_cy += c * y
        s_a += a
        s_b += b
        s_c += c
        s_x += x
        s_y += y
        s_1 += 1.0
    S1 = np.empty((3, 3))
    S1[0, 0], S1[0, 1], S1[0, 2] = s_aa, s_ab, s_ac
    S1[1, 0], S1[1, 1], S1[1, 2] = s_ab, s_bb, s_bc
    S1[2, 0], S1[2, 1], S1[2, 2] = s_ac, s_bc, s_cc
    S2 = np.empty((3, 3))
    S2[0, 0], S2[0, 1], S2[0, 2] = s_ax, s_ay, s_a
    S2[1, 0], S2[1, 1], S2[1, 2] = s_bx, s_by, s_b
    S2[2, 0], S2[2, 1], S2[2, 2] = s_cx, s_cy, s_c
    S3 = np.empty((3, 3))  # (x x = a, x y = b, y y = c)
    S3[0, 0], S3[0, 1], S3[0, 2] = s_a, s_b, s_x
    S3[1, 0], S3[1, 1], S3[1, 2] = s_b, s_c, s_y
    S3[2, 0], S3[2, 1], S3[2, 2] = s_x, s_y, s_1
    S2T = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            S2T[r, c] = S2[c, r]
    T, solved = _solve3(S3, S2T)
    if not solved:
        return conic, False
    for r in range(3):
        for c in range(3):
            T[r, c] = -T[r, c]
    M0 = _matmul3(S2, T)
    for r in range(3):
        for c in range(3):
            M0[r, c] += S1[r, c]
    M = np.empty((3, 3))
    for c in range(3):  # rows M2 / 2, -M1, M0 / 2
        M[0, c] = 0.5 * M0[2, c]
        M[1, c] = -M0[1, c]
        M[2, c] = 0.5 * M0[0, c]
    roots = _cubic_real_roots(M)
    best = -1
    best_value = np.inf
    a1 = np.zeros(3)
    for j in range(len(roots)):
        v, found = _eigenvector(M, roots[j])
        if not found:
            continue
        if 4.0 * v[0] * v[2] - v[1] * v[1] > 0.0 and abs(roots[j]) < best_value:
            best_value = abs(roots[j])
            best = j
            a1[0], a1[1], a1[2] = v[0], v[1], v[2]
    if best < 0:
        return conic, False
    a2 = np.zeros(3)
    for r in range(3):
        a2[r] = T[r, 0] * a1[0] + T[r, 1] * a1[1] + T[r, 2] * a1[2]
    A, B, Cc = a1[0], a1[1], a1[2]
    D, E, F = a2[0], a2[1], a2[2]
    # [[A, B/2, D/2], [B/2, C, E/2], [D/2, E/2, F]] back to pixels by H = [[s, 0, -s mx], [0, s, -s my], [0, 0, 1]]
    scaled = np.empty((3, 3))
    scaled[0, 0], scaled[0, 1], scaled[0, 2] = A, 0.5 * B, 0.5 * D
    scaled[1, 0], scaled[1, 1], scaled[1, 2] = 0.5 * B, Cc, 0.5 * E
    scaled[2, 0], scaled[2, 1], scaled[2, 2] = 0.5 * D, 0.5 * E, F
    H = np.zeros((3, 3))
    H[0, 0], H[0, 2], H[1, 1], H[1, 2], H[2, 2] = scale, -scale * mx, scale, -scale * my, 1.0
    HT = np.zeros((3, 3))
    for r in range(3):
        for c in range(3):
            HT[r, c] = H[c, r]
    return normalize_conic_flat(_matmul3(_matmul3(HT, scaled), H))


@njit(cache=True)
def conic_parameters(C):
    """``fgloc.base.geometry.conics.conic_to_ellipse``: (centre x, centre y, major, minor, angle), ok
    False when the conic is not a real ellipse."""
    params = np.zeros(5)
    N, ok = normalize_conic_flat(C)
    if not ok or not is_ellipse_conic(N):
        return params, False
    a, b, c = N[0, 0], N[0, 1], N[1, 1]
    d, e = N[0, 2], N[1, 2]
    det = a * c - b * b
    cx = -(c * d - b * e) / det
    cy = -(a * e - b * d) / det
    f_center = N[2, 2] + d * cx + e * cy
    half = 0.5 * (a + c)
    r = math.hypot(0.5 * (a - c), b)
    large = half + r
    small = det / large
    params[0], params[1] = cx, cy
    params[2] = math.sqrt(-f_center / small)
    params[3] = math.sqrt(-f_center / large)
    # the major axis is the eigenvector of the smaller eigenvalue, perpendicular to that of the larger
    angle = 0.5 * math.atan2(2.0 * b, a - c) + 0.5 * math.pi
    params[4] = angle % math.pi
    if not (math.isfinite(params[2]) and math.isfinite(params[3])):
        return params, False
    return params, True


@njit(cache=True)
def perimeter_of(major, minor):
    """Ramanujan's perimeter approximation (px), as ``vision.ellipse.refine.perimeter``."""
    return math.pi * (3 * (major + minor) - math.sqrt((3 * major + minor) * (major + 3 * minor)))


@njit(cache=True)
def profile_count(major, minor, max_profiles):
    """Profiles around an ellipse: about one per pixel of perimeter, 24 to ``max_profiles``."""
    return min(max(int(np.rint(perimeter_of(major, minor))), 24), max_profiles)


@njit(cache=True)
def profile_offsets(half_width):
    """``np.arange(-half_width - 1, half_width + 1 + 1e-9, 0.5)`` (numpy's arange fill: start + i
    delta with delta = (start + step) - start) and the window mask ``|offset| <= half_width``
    (to 1e-9: without it a last-bit change of a small ellipse's semi-minor axis, hence of any
    arithmetic upstream, moved the sample at -half_width in or out and changed the refined edge)."""
    start = -half_width - 1.0
    stop = half_width + 1.0 + 1e-9
    n = int(math.ceil((stop - start) / _STEP))
    offsets = np.empty(n)
    offsets[0] = start
    delta = (start + _STEP) - start
    if n > 1:
        offsets[1] = start + _STEP
    for i in range(2, n):
        offsets[i] = start + i * delta
    inner = np.abs(offsets) <= half_width + 1e-9
    return offsets, inner


@njit(cache=True)
def edge_points(gray, gx, gy, conic, params, sign, half_width, count, contrast_threshold, cos_misalignment,
                points, angles, contrasts, peaks):
    """Gradient-maximum edge points along ``count`` normals of one ellipse (as
    ``_edge_points`` of tests/oracles/ellipse.py), written to the first K rows of
    ``points``, ``angles``, ``contrasts``, ``peaks``. Returns (K, profiles inside the image)."""
    h, w = gray.shape
    C, _ = normalize_conic_flat(conic)
    offsets, inner = profile_offsets(half_width)
    width = len(offsets)
    last = width - 1
    profile = np.empty(width)
    derivative = np.zeros(width)
    cx, cy, major, minor, angle = params[0], params[1], params[2], params[3], params[4]
    ca, sa = math.cos(angle), math.sin(angle)
    step = 2.0 * math.pi / count
    kept = 0
    inside_count = 0
    for r in range(count):
        theta = r * step
        ex = major * math.cos(theta)
        ey = minor * math.sin(theta)
        bx = cx + ca * ex - sa * ey
        by = cy + sa * ex + ca * ey
        nx = bx * C[0, 0] + by * C[0, 1] + C[0, 2]
        ny = bx * C[1, 0] + by * C[1, 1] + C[1, 2]
        nn = math.sqrt(nx * nx + ny * ny)
        nx /= nn
        ny /= nn
        x0, x1 = bx + offsets[0] * nx, bx + offsets[last] * nx
        y0, y1 = by + offsets[0] * ny, by + offsets[last] * ny
        inside = x0 >= 0 and x1 >= 0 and y0 >= 0 and y1 >= 0 and x0 <= w - 1 and x1 <= w - 1 and y0 <= h - 1 and y1 <= h - 1
        if inside:
            inside_count += 1
        else:
            continue  # (a profile leaving the image is not sampled at all)
        interior = _segment_interior(x0, y0, x1, y1, h, w)
        if interior:
            for j in range(width):
                profile[j] = sign * np.float64(bilinear_interior(gray, np.float32(bx + offsets[j] * nx), np.float32(by + offsets[j] * ny)))
        else:
            for j in range(width):
                profile[j] = sign * np.float64(bilinear_at(gray, np.float32(bx + offsets[j] * nx), np.float32(by + offsets[j] * ny)))
        for j in range(1, last):
            derivative[j] = (profile[j + 1] - profile[j - 1]) / (2 * _STEP)
        k = 0
        best = -np.inf
        for j in range(width):
            if inner[j] and derivative[j] > best:
                best = derivative[j]
                k = j
        if not (0 < k < last):
            continue
        d0, d1, d2 = derivative[k - 1], derivative[k], derivative[k + 1]
        curvature = d0 - 2 * d1 + d2
        if not (inner[k - 1] and inner[k + 1] and curvature < 0 and d1 > 0):
            continue
        contrast = (profile[last - 2] + profile[last - 1] + profile[last]) / 3.0 - (profile[0] + profile[1] + profile[2]) / 3.0
        if not contrast >= contrast_threshold:
            continue
        delta = 0.5 * (d0 - d2) / curvature
        t = offsets[k] + min(max(delta, -0.5), 0.5) * _STEP
        # a blurred edge: centroid of the derivative above half maximum over the peak's own lobe
        half = 0.5 * d1
        left = -1
        for j in range(k - 1, -1, -1):
            if derivative[j] < half or not inner[j]:
                left = j
                break
        right = width
        for j in range(k + 1, width):
            if derivative[j] < half or not inner[j]:
                right = j
                break
        total = 0.0
        moment = 0.0
        for j in range(left + 1, right):
            weight = derivative[j] - half
            total += weight
            moment += weight * offsets[j]
        if right - left - 1 >= _BROAD_LOBE and total > 0:
            t = moment / total
        px = bx + t * nx
        py = by + t * ny
        if interior:
            gxv, gyv = bilinear_pair_interior(gx, gy, np.float32(px), np.float32(py))
        else:
            gxv, gyv = bilinear_pair(gx, gy, np.float32(px), np.float32(py))
        along = sign * (gxv * nx + gyv * ny)
        magnitude = np.float32(math.hypot(gxv, gyv))
        if not (along >= cos_misalignment * magnitude and magnitude > 0):
            continue
        points[kept, 0] = px
        points[kept, 1] = py
        angles[kept] = theta
        contrasts[kept] = contrast
        peaks[kept] = d1
        kept += 1
    return kept, inside_count


@njit(cache=True)
def sampson_distance(C, x, y):
    """First-order geometric distance (px) of (x, y) to a conic."""
    r0 = C[0, 0] * x + C[0, 1] * y + C[0, 2]
    r1 = C[1, 0] * x + C[1, 1] * y + C[1, 2]
    r2 = C[2, 0] * x + C[2, 1] * y + C[2, 2]
    value = x * r0 + y * r1 + r2
    return abs(value) / max(2.0 * math.sqrt(r0 * r0 + r1 * r1), 1e-300)


@njit(cache=True)
def robust_fit(points):
    """Robust Halir-Flusser fit (as ``_robust_fit`` of tests/oracles/ellipse.py): fit, keep
    points within 2.5 robust sigmas of Sampson distance (never closer than 0.2 px), refit, up to
    three passes. Returns (conic, inlier mask, ok)."""
    n = points.shape[0]
    inliers = np.ones(n, np.bool_)
    conic = np.full((3, 3), np.nan)
    residual = np.empty(n)
    for _ in range(_ROBUST_PASSES):
        m = 0
        for i in range(n):
            if inliers[i]:
                m += 1
        if m < 6:
            return conic, inliers, False
        subset = np.empty((m, 2))
        m = 0
        for i in range(n):
            if inliers[i]:
                subset[m, 0], subset[m, 1] = points[i, 0], points[i, 1]
                m += 1
        fitted, ok = fit_ellipse_hf(subset)
        if not ok or not is_ellipse_conic(fitted):
            return conic, inliers, False
        conic = fitted
        old = np.empty(m)
        m = 0
        for i in range(n):
            residual[i] = sampson_distance(conic, points[i, 0], points[i, 1])
            if inliers[i]:
                old[m] = residual[i]
                m += 1
        limit = max(2.5 * (1.4826 * median_of(old)), _MIN_INLIER_THRESHOLD)
        changed = False
        for i in range(n):
            new = residual[i] <= limit
            if new != inliers[i]:
                changed = True
            inliers[i] = new
        if not changed:
            return conic, inliers, True
    return conic, inliers, True


@njit(cache=True)
def inside_fraction(params, h, w, max_profiles):
    """Fraction of an ellipse's profile points (at the count of a full pass) inside an h x w image."""
    # (an ellipse whose circumscribed circle lies inside, a margin for rounding, has them all: most
    # of a photograph's, which need no trigonometry then)
    reach = params[2] + 1.0
    if params[0] - reach >= 0.0 and params[0] + reach <= w - 1 and params[1] - reach >= 0.0 and params[1] + reach <= h - 1:
        return 1.0
    count = profile_count(params[2], params[3], max_profiles)
    ca, sa = math.cos(params[4]), math.sin(params[4])
    step = 2.0 * math.pi / count
    inside = 0
    for r in range(count):
        ex = params[2] * math.cos(r * step)
        ey = params[3] * math.sin(r * step)
        u = params[0] + ca * ex - sa * ey
        v = params[1] + sa * ex + ca * ey
        if u >= 0 and u <= w - 1 and v >= 0 and v <= h - 1:
            inside += 1
    return inside / count


@njit(cache=True, nogil=True)
def refine_all(gray, gx, gy, conics, params, signs, iterations, profile_half_width, contrast_threshold, cos_misalignment,
               min_support, min_inside_fraction, first_pass_profiles, max_profiles):
    """The iterated refinement of every seed (conics (k, 3, 3), their parameters (k, 5), polarity
    signs (k,): +1 dark inside): as ``vision.ellipse.refine.refine_ellipses``, seed by seed.
    Returns per seed: ok (k,), conic (k, 3, 3), parameters (k, 5), inlier count (k,), inlier
    points (k, max_profiles, 2) and parametric angles (k, max_profiles), profiles inside the image
    and in all (k, 2), and RMS Sampson residual, median contrast, median peak derivative (k, 3)."""
    k = conics.shape[0]
    h, w = gray.shape
    ok_out = np.zeros(k, np.bool_)
    conic_out = np.zeros((k, 3, 3))
    params_out = np.zeros((k, 5))
    n_out = np.zeros(k, np.int64)
    points_out = np.zeros((k, max_profiles, 2))
    angles_out = np.zeros((k, max_profiles))
    counts_out = np.zeros((k, 2), np.int64)
    stats_out = np.zeros((k, 3))
    points = np.empty((max_profiles, 2))
    angles = np.empty(max_profiles)
    contrasts = np.empty(max_profiles)
    peaks = np.empty(max_profiles)
    last_contrast = np.empty(max_profiles)
    last_peak = np.empty(max_profiles)
    for s in range(k):
        conic = conics[s].copy()
        p = params[s].copy()
        have = False
        alive = True
        for iteration in range(iterations):
            nominal = profile_half_width if iteration == 0 else profile_half_width / (1.0 + iteration)
            half_width = min(max(min(nominal, 0.3 * p[3]), 1.0), profile_half_width)
            count = profile_count(p[2], p[3], first_pass_profiles if iteration == 0 else max_profiles)
            kept, inside = edge_points(gray, gx, gy, conic, p, signs[s], half_width, count, contrast_threshold,
                                       cos_misalignment, points, angles, contrasts, peaks)
            # one ring edge has one step height: drop the profiles of another (a rope's, the body's)
            typical = median_of(contrasts[:kept]) if kept > 0 else 0.0
            same = np.zeros(kept, np.bool_)
            m = 0
            for i in range(kept):
                same[i] = contrasts[i] >= _STEP_LO * typical and contrasts[i] <= _STEP_HI * typical
                if same[i]:
                    m += 1
            if m < max(6.0, min_support * inside):
                alive = False
                break
            subset = np.empty((m, 2))
            sub_angles = np.empty(m)
            sub_contrast = np.empty(m)
            sub_peak = np.empty(m)
            m = 0
            for i in range(kept):
                if same[i]:
                    subset[m, 0], subset[m, 1] = points[i, 0], points[i, 1]
                    sub_angles[m] = angles[i]
                    sub_contrast[m] = contrasts[i]
                    sub_peak[m] = peaks[i]
                    m += 1
            new_conic, inliers, fitted = robust_fit(subset)
            if not fitted:
                alive = False
                break
            new_params, is_ok = conic_parameters(new_conic)
            if not is_ok:
                alive = False
                break
            q = 0
            for i in range(m):
                if inliers[i]:
                    points_out[s, q, 0], points_out[s, q, 1] = subset[i, 0], subset[i, 1]
                    angles_out[s, q] = sub_angles[i]
                    last_contrast[q] = sub_contrast[i]
                    last_peak[q] = sub_peak[i]
                    q += 1
            n_out[s] = q
            counts_out[s, 0] = inside
            counts_out[s, 1] = count
            have = True
            moved = math.hypot(new_params[0] - p[0], new_params[1] - p[1])
            conic = new_conic
            p = new_params
            if iteration > 0 and moved < 0.02:
                break  # converged: a next pass would move the centre by far less than its noise
            if min_inside_fraction > 0.0 and iteration + 1 < iterations:
                if inside_fraction(p, h, w, max_profiles) < min_inside_fraction:
                    alive = False
                    break
        if not (alive and have):
            continue
        ok_out[s] = True
        _copy(conic.ravel(), conic_out[s].ravel())
        _copy(p, params_out[s])
        q = n_out[s]
        total = 0.0
        for i in range(q):
            d = sampson_distance(conic, points_out[s, i, 0], points_out[s, i, 1])
            total += d * d
        stats_out[s, 0] = math.sqrt(total / max(q, 1))
        stats_out[s, 1] = median_of(last_contrast[:q]) if q > 0 else 0.0
        stats_out[s, 2] = median_of(last_peak[:q]) if q > 0 else 0.0
    return ok_out, conic_out, params_out, n_out, points_out, angles_out, counts_out, stats_out


@njit(cache=True)
def region_row(i, ends, normals, side, tolerance, out):
    """Mutual region constraint between arc i and every arc (as
    ``_compatible`` of tests/oracles/ellipse.py), into ``out``."""
    n = ends.shape[0]
    for j in range(n):
        ok = side[j] == side[i] and j != i
        if ok:
            for k in range(2):
                for l in range(2):
                    # arc j's ends on the inner side of arc i's end tangents, and i's of j's
                    a = normals[i, k, 0] * (ends[j, l, 0] - ends[i, k, 0]) + normals[i, k, 1] * (ends[j, l, 1] - ends[i, k, 1])
                    b = normals[j, k, 0] * (ends[i, l, 0] - ends[j, k, 0]) + normals[j, k, 1] * (ends[i, l, 1] - ends[j, k, 1])
                    if not (a >= -tolerance and b >= -tolerance):
                        ok = False
        out[j] = ok


@njit(cache=True)
def coverage_of(params, points, n, bins):
    """Angle (rad) of an ellipse covered by the first n points, in its parametric angle, in ``bins``
    bins (as ``_coverage`` of tests/oracles/ellipse.py)."""
    if n == 0:
        return 0.0
    ca, sa = math.cos(params[4]), math.sin(params[4])
    seen = np.zeros(bins, np.bool_)
    for i in range(n):
        dx = points[i, 0] - params[0]
        dy = points[i, 1] - params[1]
        x = (ca * dx + sa * dy) / params[2]
        y = (-sa * dx + ca * dy) / params[3]
        b = int((math.atan2(y, x) + math.pi) / (2 * math.pi) * bins) % bins
        seen[b] = True
    return np.count_nonzero(seen) * 2 * math.pi / bins


@njit(cache=True)
def fit_checked_kernel(points, min_semi_minor, min_semi_major, min_axis_ratio, h, w, distances):
    """Direct fit with the shape checks of ``_fit_checked`` of tests/oracles/ellipse.py: (conic,
    parameters, RMS Sampson distance, ok), the distance of every point into ``distances``."""
    n = points.shape[0]
    params = np.zeros(5)
    if n < 6:
        return np.zeros((3, 3)), params, 0.0, False
    conic, ok = fit_ellipse_hf(points)
    if not ok or not is_ellipse_conic(conic):
        return conic, params, 0.0, False
    params, ok = conic_parameters(conic)
    if not ok:
        return conic, params, 0.0, False
    cx, cy, major, minor = params[0], params[1], params[2], params[3]
    if (minor < min_semi_minor or major < min_semi_major or minor < min_axis_ratio * major or major > 1.5 * math.hypot(h, w)
            or not (-major <= cx <= w + major) or not (-major <= cy <= h + major)):
        return conic, params, 0.0, False
    total = 0.0
    for i in range(n):
        d = sampson_distance(conic, points[i, 0], points[i, 1])
        distances[i] = d
        total += d * d
    return conic, params, math.sqrt(total / n), True


@njit(cache=True)
def _sampson_reach(major, minor, distance):
    """A distance from an ellipse's centre beyond which every point's Sampson distance to it
    exceeds ``distance``: with Q(x) = (x - c)^T A (x - c) - 1 (A's eigenvalues 1/a^2 >= ... <= 1/b^2),
    Q >= r^2 / a^2 - 1 and |A (x - c)| <= r / b^2, so the Sampson distance Q / (2 |A (x - c)|) is
    at least (r^2 / a^2 - 1) b^2 / (2 r), increasing in r beyond a; the root of it equal to
    ``distance``, widened by a millionth against rounding."""
    a2, b2 = major * major, minor * minor
    return 1.000001 * a2 * (distance + math.sqrt(distance * distance + b2 * b2 / a2)) / b2


@njit(cache=True, nogil=True)
def group_arcs(ends, normals, side, points, starts, spans, order, queries, tolerance, min_group_span, salient_span,
               max_group_rms, prune_distance, max_candidates, min_semi_minor, min_semi_major, min_axis_ratio, h, w, bins):
    """The grouping of ``vision.ellipse.grouping.group_and_fit`` over arrays: arcs' ends and inward
    end normals (n, 2, 2), sides (n,), their points stacked (arc a's are ``points[starts[a]:
    starts[a + 1]]``), spans, the arcs by decreasing span (``order``) and the query arcs in that
    order. Returns the candidates' count c, query arc (c,), conic (c, 3, 3), parameters (c, 5),
    coverage (c,), RMS (c,), group sizes (c,) and member arcs (c, n) in group order."""
    n = ends.shape[0]
    q = len(queries)
    rank = np.empty(n, np.int64)
    for r in range(n):
        rank[order[r]] = r
    slot = np.full(n, -1, np.int64)  # region rows computed on demand, cached
    rows = np.zeros((min(n, q * (max_candidates + 1) + 1), n), np.bool_)
    used_rows = 0
    consumed = np.zeros(n, np.bool_)
    total_points = points.shape[0]
    current = np.empty((total_points, 2))
    trial = np.empty((total_points, 2))
    distances = np.empty(total_points)
    out_query = np.zeros(q, np.int64)
    out_conic = np.zeros((q, 3, 3))
    out_params = np.zeros((q, 5))
    out_coverage = np.zeros(q)
    out_rms = np.zeros(q)
    out_size = np.zeros(q, np.int64)
    out_members = np.zeros((q, n), np.int64)
    group = np.empty(n, np.int64)
    box = np.empty((n, 4))  # each arc's points' bounding box: x min, x max, y min, y max
    for a in range(n):
        box[a, 0] = box[a, 1] = points[starts[a], 0]
        box[a, 2] = box[a, 3] = points[starts[a], 1]
        for t in range(starts[a] + 1, starts[a + 1]):
            box[a, 0] = min(box[a, 0], points[t, 0])
            box[a, 1] = max(box[a, 1], points[t, 0])
            box[a, 2] = min(box[a, 2], points[t, 1])
            box[a, 3] = max(box[a, 3], points[t, 1])
    partners = np.empty(max_candidates, np.int64)
    far = np.zeros(max_candidates, np.bool_)
    c = 0
    for query in queries:
        if consumed[query]:
            continue
        if slot[query] < 0:
            region_row(query, ends, normals, side, tolerance, rows[used_rows])
            slot[query] = used_rows
            used_rows += 1
        size = 1
        group[0] = query
        length = starts[query + 1] - starts[query]
        _copy_rows(points, starts[query], starts[query + 1], current, 0)
        have = False
        conic = np.zeros((3, 3))
        params = np.zeros(5)
        rms = 0.0
        if spans[query] >= min_group_span:
            conic, params, rms, have = fit_checked_kernel(current[:length], min_semi_minor, min_semi_major, min_axis_ratio, h, w, distances)
            if have and rms > max_group_rms:
                have = False
        count = 0
        row_q = rows[slot[query]]
        for r in range(n):
            j = order[r]
            if row_q[j] and not consumed[j]:
                if count < max_candidates:
                    partners[count] = j
                    count += 1
        far_known = False
        for m in range(count):
            j = partners[m]
            compatible = True
            for g in range(1, size):
                if not rows[slot[group[g]]][j]:
                    compatible = False
                    break
            if not compatible:
                continue
            # with a usable ellipse already, an arc far from it is not worth a trial fit
            if have:
                if not far_known:
                    for mm in range(count):
                        p = partners[mm]
                        total = 0.0
                        for t in range(starts[p], starts[p + 1]):
                            total += sampson_distance(conic, points[t, 0], points[t, 1])
                        far[mm] = total / (starts[p + 1] - starts[p]) > 4.0 * prune_distance
                    far_known = True
                if far[m]:
                    continue
            extra = starts[j + 1] - starts[j]
            _copy_rows(current, 0, length, trial, 0)
            _copy_rows(points, starts[j], starts[j + 1], trial, length)
            t_conic, t_params, t_rms, t_ok = fit_checked_kernel(trial[: length + extra], min_semi_minor, min_semi_major, min_axis_ratio, h, w, distances)
            if not t_ok or t_rms > max_group_rms:
                continue
            # the new arc must itself lie on the joint ellipse, not only the group on average
            total = 0.0
            for t in range(length, length + extra):
                total += distances[t]
            if total / extra > prune_distance:
                continue
            group[size] = j
            size += 1
            if slot[j] < 0:
                region_row(j, ends, normals, side, tolerance, rows[used_rows])
                slot[j] = used_rows
                used_rows += 1
            _copy_rows(points, starts[j], starts[j + 1], current, length)
            length += extra
            conic, params, rms, have = t_conic, t_params, t_rms, True
            far_known = False
        if not have:
            continue
        coverage = coverage_of(params, current, length, bins)
        if coverage < min_group_span:
            continue
        if coverage >= salient_span:
            in_group = np.zeros(n, np.bool_)
            for g in range(size):
                in_group[group[g]] = True
            added = 0
            # An arc whose every point is at least `reach` from the centre has a mean Sampson
            # distance above 2 prune_distance (below: the bound), so it is skipped unmeasured.
            reach = _sampson_reach(params[2], params[3], 2.0 * prune_distance)
            for a in range(n):
                if consumed[a] or side[a] != side[query] or in_group[a]:
                    continue
                gap_x = max(box[a, 0] - params[0], params[0] - box[a, 1], 0.0)
                gap_y = max(box[a, 2] - params[1], params[1] - box[a, 3], 0.0)
                if gap_x * gap_x + gap_y * gap_y >= reach * reach:
                    continue
                total = 0.0
                for t in range(starts[a], starts[a + 1]):
                    total += sampson_distance(conic, points[t, 0], points[t, 1])
                if total / (starts[a + 1] - starts[a]) <= prune_distance:
                    group[size] = a
                    size += 1
                    added += 1
            if added:
                for g in range(size - added, size):
                    a = group[g]
                    extra = starts[a + 1] - starts[a]
                    _copy_rows(points, starts[a], starts[a + 1], current, length)
                    length += extra
                r_conic, r_params, r_rms, r_ok = fit_checked_kernel(current[:length], min_semi_minor, min_semi_major, min_axis_ratio, h, w, distances)
                if r_ok:
                    conic, params, rms = r_conic, r_params, r_rms
                    coverage = coverage_of(params, current, length, bins)
            for g in range(size):
                consumed[group[g]] = True
        out_query[c] = query
        _copy(conic.ravel(), out_conic[c].ravel())
        _copy(params, out_params[c])
        out_coverage[c] = coverage
        out_rms[c] = rms
        out_size[c] = size
        for g in range(size):
            out_members[c, g] = group[g]
        c += 1
    return c, out_query, out_conic, out_params, out_coverage, out_rms, out_size, out_members


@njit(cache=True)
def _numpy_sum(values, n):
    """Sum of the first n values in numpy's order for a contiguous row (its pairwise sum: eight
    partial sums, combined as a tree, then the rest one by one; n below 128)."""
    if n < 8:
        total = 0.0
        for i in range(n):
            total += values[i]
        return total
    r0, r1, r2, r3 = values[0], values[1], values[2], values[3]
    r4, r5, r6, r7 = values[4], values[5], values[6], values[7]
    i = 8
    while i < n - (n % 8):
        r0 += values[i]
        r1 += values[i + 1]
        r2 += values[i + 2]
        r3 += values[i + 3]
        r4 += values[i + 4]
        r5 += values[i + 5]
        r6 += values[i + 6]
        r7 += values[i + 7]
        i += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        total += values[i]
        i += 1
    return total


@njit(cache=True, nogil=True)
def segment_ridges(gx, gy, p0, direction, length, right, across, min_strength, min_sagitta, f_crit):
    """Ridge points and shape statistics of oriented segments (as ``vision.ellipse.segments.
    analyse_segments`` after orientation): along each at ~1 px steps the squared positive gradient
    across it weights a centroid; the weighted covariance gives the PCA ratio, a weighted parabola
    the curvature, end tangents and the edge noise behind the ratio limit. Segments whose mean peak
    gradient is below ``min_strength`` are dropped. Returns the kept segments' indices (k,), point
    counts (k,), ridge points (M, 2), strength, ratio, ratio limit, parabola coefficient a (k,) and
    end tangents (k, 2, 2)."""
    n = len(length)
    m = len(across)
    counts = np.empty(n, np.int64)
    capacity = 0
    for i in range(n):
        counts[i] = max(int(math.ceil(length[i])) + 1, 3)
        capacity += counts[i]
    kept = np.empty(n, np.int64)
    points = np.empty((capacity, 2))
    strength = np.empty(n)
    ratio = np.empty(n)
    ratio_limit = np.empty(n)
    curvature_a = np.empty(n)
    tangents = np.empty((n, 2, 2))
    wa = np.empty(m)
    w = np.empty(m)
    top = max(counts.max(), 1) if n > 0 else 1
    s_of = np.empty(top)
    off_of = np.empty(top)
    weight_of = np.empty(top)
    S = np.empty(5)  # (the per-segment sums and the parabola's system, reused)
    T = np.empty(3)
    A = np.empty((3, 3))
    rhs = np.empty((3, 1))
    k = 0
    used = 0
    for i in range(n):
        count = counts[i]
        L = length[i]
        dx, dy = direction[i, 0], direction[i, 1]
        rx, ry = right[i, 0], right[i, 1]
        peak_total = 0.0
        for local in range(count):
            s = local / (count - 1.0) * L
            bx = p0[i, 0] + s * dx
            by = p0[i, 1] + s * dy
            peak = -np.inf
            for a in range(m):
                x = np.float32(bx + across[a] * rx)
                y = np.float32(by + across[a] * ry)
                sx, sy = bilinear_pair(gx, gy, x, y)
                value = sx * rx + sy * ry
                if value > peak:
                    peak = value
                positive = max(value, 0.0)
                w[a] = positive * positive  # sharpened toward the gradient maximum
                wa[a] = w[a] * across[a]
            peak_total += peak
            wsum = _numpy_sum(w, m)
            if wsum > 1e-9:
                offset = _numpy_sum(wa, m) / max(wsum, 1e-12)
                weight = math.sqrt(wsum)
            else:
                offset = 0.0
                weight = 0.0
            s_of[local] = s
            off_of[local] = offset
            weight_of[local] = weight
            points[used + local, 0] = bx + offset * rx
            points[used + local, 1] = by + offset * ry
        strength_i = peak_total / count
        if min_strength > 0.0 and not strength_i >= min_strength:
            continue
        # weighted statistics in the segment's own frame (sc along from its middle, o across)
        W = 0.0
        for t in range(count):
            W += weight_of[t]
        W = max(W, 1e-12)
        ms = 0.0
        mo = 0.0
        for t in range(count):
            ms += weight_of[t] * (s_of[t] - 0.5 * L)
            mo += weight_of[t] * off_of[t]
        ms /= W
        mo /= W
        css = 0.0
        coo = 0.0
        cso = 0.0
        S[:] = 0.0
        T[:] = 0.0
        for t in range(count):
            sc = s_of[t] - 0.5 * L
            ds = sc - ms
            do = off_of[t] - mo
            wt = weight_of[t]
            css += wt * ds * ds
            coo += wt * do * do
            cso += wt * ds * do
            S[0] += wt * 1.0
            S[1] += wt * sc
            S[2] += wt * (sc * sc)
            # (products, not pow calls, a tenth of the kernel's time: the same to an ulp, the same
            # detections on every benchmark set)
            S[3] += wt * (sc * sc * sc)
            S[4] += wt * (sc * sc * sc * sc)
            T[0] += wt * off_of[t] * 1.0
            T[1] += wt * off_of[t] * sc
            T[2] += wt * off_of[t] * (sc * sc)
        css /= W
        coo /= W
        cso /= W
        half_trace = 0.5 * (css + coo)
        root = math.sqrt(max(0.25 * (css - coo) ** 2 + cso * cso, 0.0))
        l1 = half_trace + root
        l2 = max(half_trace - root, 1e-12)
        # weighted parabola o = a sc^2 + b sc + c
        A[0, 0], A[0, 1], A[0, 2] = S[4], S[3], S[2]
        A[1, 0], A[1, 1], A[1, 2] = S[3], S[2], S[1]
        A[2, 0], A[2, 1], A[2, 2] = S[2], S[1], S[0]
        ridge = 1e-9 * max(S[0], 1.0)
        for d in range(3):
            A[d, d] = A[d, d] + ridge
        rhs[0, 0], rhs[1, 0], rhs[2, 0] = T[2], T[1], T[0]
        abc, solved = _solve3(A, rhs)
        pa, pb, pc = abc[0, 0], abc[1, 0], abc[2, 0]
        sigma2 = 0.0
        for t in range(count):
            sc = s_of[t] - 0.5 * L
            residual = off_of[t] - (pa * sc * sc + pb * sc + pc)
            sigma2 += weight_of[t] * residual * residual
        sigma2 /= W
        dof = max(count - 3.0, 1.0)
        kept[k] = i
        strength[k] = strength_i
        ratio[k] = l1 / l2
        ratio_limit[k] = l1 / (sigma2 * (1.0 + f_crit / dof) + 4.0 * min_sagitta ** 2 / 45.0)
        curvature_a[k] = pa
        for e in range(2):
            at = -0.5 * L if e == 0 else 0.5 * L
            slope = 2.0 * pa * at + pb
            tx = dx + slope * rx
            ty = dy + slope * ry
            norm = math.sqrt(tx * tx + ty * ty)
            tangents[k, e, 0] = tx / norm
            tangents[k, e, 1] = ty / norm
        k += 1  # (a dropped segment's points are overwritten by the next one's)
        used += count
    return kept[:k], counts, points[:used], strength[:k], ratio[:k], ratio_limit[:k], curvature_a[:k], tangents[:k]


_NEIGHBOUR_DX = np.array([1, 0, -1, 0, 1, -1, 1, -1])  # 4-neighbours first: a staircase keeps its corner pixels
_NEIGHBOUR_DY = np.array([0, 1, 0, -1, 1, 1, -1, -1])


@njit(cache=True)
def _trace_chain(edges, visited, x, y, chain):
    """Follow unvisited 8-connected edge pixels from (x, y), each step to the first unvisited
    neighbour (4-neighbours first), marking them; the chain's (x, y) into ``chain``, its length
    returned."""
    h, w = edges.shape
    n = 0
    while True:
        visited[y, x] = 1
        chain[n, 0] = x
        chain[n, 1] = y
        n += 1
        moved = False
        for k in range(8):
            nx = x + _NEIGHBOUR_DX[k]
            ny = y + _NEIGHBOUR_DY[k]
            if 0 <= nx < w and 0 <= ny < h and edges[ny, nx] != 0 and visited[ny, nx] == 0:
                x, y = nx, ny
                moved = True
                break
        if not moved:
            return n


@njit(cache=True)
def _split_chain(chain, n, tolerance, out, count, stack):
    """Douglas-Peucker on ``chain[:n]``: pieces whose points all lie within ``tolerance`` px of their
    chord, appended to ``out`` as (x0, y0, x1, y1) from index ``count``; the new count returned."""
    top = 0
    stack[0, 0] = 0
    stack[0, 1] = n - 1
    top = 1
    while top > 0:
        top -= 1
        a = stack[top, 0]
        b = stack[top, 1]
        ax, ay = float(chain[a, 0]), float(chain[a, 1])
        bx, by = float(chain[b, 0]), float(chain[b, 1])
        ex, ey = bx - ax, by - ay
        norm = math.sqrt(ex * ex + ey * ey)
        worst = -1.0
        at = -1
        for i in range(a + 1, b):
            px, py = float(chain[i, 0]) - ax, float(chain[i, 1]) - ay
            d = abs(px * ey - py * ex) / norm if norm > 0.0 else math.sqrt(px * px + py * py)
            if d > worst:
                worst = d
                at = i
        if at >= 0 and worst > tolerance:
            stack[top, 0] = at  # (second half popped last: pieces come out in chain order)
            stack[top, 1] = b
            stack[top + 1, 0] = a
            stack[top + 1, 1] = at
            top += 2
        else:
            out[count, 0] = ax
            out[count, 1] = ay
            out[count, 2] = bx
            out[count, 3] = by
            count += 1
    return count


@njit(cache=True, nogil=True)
def chain_segments(edges, tolerance):
    """Line segments (N, 4) ``x0, y0, x1, y1`` (pixel centres) of a thin edge map (e.g. Canny's):
    the edge pixels linked into 8-connected chains, open chains traced from their ends first, then
    closed ones from any pixel, each chain split by Douglas-Peucker at ``tolerance`` px. (The edge
    pixels are listed in raster order once and both sweeps visit only them: the same chains as
    two raster scans of the whole map, where a few per cent of the pixels are edges.)"""
    h, w = edges.shape
    total = 0
    for y in range(h):
        for x in range(w):
            if edges[y, x] != 0:
                total += 1
    pixels = np.empty(max(total, 1), np.int64)
    m = 0
    for y in range(h):
        for x in range(w):
            if edges[y, x] != 0:
                pixels[m] = y * w + x
                m += 1
    out = np.empty((max(total, 1), 4))
    chain = np.empty((max(total, 1), 2), np.int64)
    stack = np.empty((max(total, 1) + 2, 2), np.int64)
    visited = np.zeros((h, w), np.uint8)
    count = 0
    for sweep in range(2):
        for p in range(total):
            y = pixels[p] // w
            x = pixels[p] - y * w
            if visited[y, x] != 0:
                continue
            if sweep == 0:  # ends of open chains: one edge neighbour
                neighbours = 0
                for k in range(8):
                    nx = x + _NEIGHBOUR_DX[k]
                    ny = y + _NEIGHBOUR_DY[k]
                    if 0 <= nx < w and 0 <= ny < h and edges[ny, nx] != 0:
                        neighbours += 1
                if neighbours != 1:
                    continue
            n = _trace_chain(edges, visited, x, y, chain)
            if n >= 2:
                count = _split_chain(chain, n, tolerance, out, count, stack)
    return out[:count]


@njit(cache=True)
def link_greedy(i, j, n):
    """The greedy linking of :func:`vision.ellipse.arcs.link_arcs`: candidate links ``i -> j`` (in
    the order given, cheapest first) made while ``i`` has no successor, ``j`` no predecessor and
    the two are not already one chain (union-find with path halving). Returns (successor,
    predecessor), -1 where none."""
    successor = np.full(n, -1, np.int64)
    predecessor = np.full(n, -1, np.int64)
    chain_id = np.arange(n)
    for k in range(len(i)):
        a = i[k]
        b = j[k]
        if successor[a] >= 0 or predecessor[b] >= 0:
            continue
        ra = a
        while chain_id[ra] != ra:
            chain_id[ra] = chain_id[chain_id[ra]]
            ra = chain_id[ra]
        rb = b
        while chain_id[rb] != rb:
            chain_id[rb] = chain_id[chain_id[rb]]
            rb = chain_id[rb]
        if ra == rb:
            continue
        successor[a] = b
        predecessor[b] = a
        chain_id[rb] = ra
    return successor, predecessor


@njit(cache=True)
def split_chains(successor, predecessor, step_to_next, limit):
    """The chains of a linking (heads in index order), each split before its total turn would
    exceed ``limit``: the segments of all pieces in order and the (pieces + 1) offsets into them."""
    n = len(successor)
    order = np.empty(n, np.int64)
    starts = np.empty(n + 1, np.int64)
    m = 0
    pieces = 0
    for head in range(n):
        if predecessor[head] >= 0:
            continue
        starts[pieces] = m
        pieces += 1
        order[m] = head
        m += 1
        total = 0.0
        k = head
        while successor[k] >= 0:
            nxt = successor[k]
            step = step_to_next[k]
            if total + step > limit:
                starts[pieces] = m
                pieces += 1
                total = 0.0
            else:
                total += step
            order[m] = nxt
            m += 1
            k = nxt
    starts[pieces] = m
    return order[:m], starts[: pieces + 1]


@njit(cache=True, nogil=True)
def scaled_ellipse_responses(gx, gy, params, scales, offsets, signs, n_points):
    """The responses of :func:`vision.ellipse.partner.scale_responses`: for request ``r`` (ellipse
    ``params[r]`` = cx, cy, a, b, angle and polarity sign ``signs[r]``) and each of its scales
    ``scales[offsets[r]:offsets[r + 1]]``, the mean over ``n_points`` parametric angles of the
    positive gradient of that polarity along the normal of the ellipse scaled about its centre,
    0 when half of the scaled ellipse or more leaves the image."""
    h, w = gx.shape
    out = np.zeros(len(scales))
    ux = np.empty(n_points)
    uy = np.empty(n_points)
    nx = np.empty(n_points)
    ny = np.empty(n_points)
    step = 2.0 * math.pi / n_points
    for r in range(len(params)):
        cx, cy, a, b, angle = params[r, 0], params[r, 1], params[r, 2], params[r, 3], params[r, 4]
        ca, sa = math.cos(angle), math.sin(angle)
        ia, ib = 1.0 / (a * a), 1.0 / (b * b)
        a00 = ca * ca * ia + sa * sa * ib
        a01 = ca * sa * (ia - ib)
        a11 = sa * sa * ia + ca * ca * ib
        for k in range(n_points):
            t = k * step
            x, y = a * math.cos(t), b * math.sin(t)
            ux[k] = ca * x - sa * y
            uy[k] = sa * x + ca * y
            mx = a00 * ux[k] + a01 * uy[k]
            my = a01 * ux[k] + a11 * uy[k]
            norm = math.sqrt(mx * mx + my * my)
            nx[k] = mx / norm
            ny[k] = my / norm
        sign = signs[r]
        for s_at in range(offsets[r], offsets[r + 1]):
            s = scales[s_at]
            total = 0.0
            inside = 0
            for k in range(n_points):
                px = cx + s * ux[k]
                py = cy + s * uy[k]
                if px < 0.0 or px > w - 1 or py < 0.0 or py > h - 1:
                    continue
                inside += 1
                g1, g2 = bilinear_pair(gx, gy, np.float32(px), np.float32(py))
                along = sign * (g1 * nx[k] + g2 * ny[k])
                if along > 0.0:
                    total += along
            out[s_at] = total / n_points if inside > 0.5 * n_points else 0.0
    return out


@njit(cache=True, nogil=True)
def ellipse_profile_points(params, ca, sa, conics, cos_t, sin_t, starts):
    """The points and unit outward normals of ``vision.ellipse.refine.profile_points``: for ellipse
    ``i`` (``params[i]`` = cx, cy, a, b, angle; ``ca``/``sa`` the cosine and sine of its angle,
    normalized conic ``conics[i]``) at the parametric angles whose cosines and sines are
    ``cos_t``/``sin_t[starts[i]:starts[i + 1]]``, the same arithmetic in the same order (no fused
    multiply-adds: the values of numpy's element-wise expression and 2 x 2 products)."""
    n = starts[len(starts) - 1]
    base = np.empty((n, 2))
    normal = np.empty((n, 2))
    for i in range(len(params)):
        cx, cy, a, b = params[i, 0], params[i, 1], params[i, 2], params[i, 3]
        c, s = ca[i], sa[i]
        c00, c01, c02 = conics[i, 0, 0], conics[i, 0, 1], conics[i, 0, 2]
        c10, c11, c12 = conics[i, 1, 0], conics[i, 1, 1], conics[i, 1, 2]
        for k in range(starts[i], starts[i + 1]):
            x = a * cos_t[k]
            y = b * sin_t[k]
            bx = cx + c * x - s * y
            by = cy + s * x + c * y
            base[k, 0] = bx
            base[k, 1] = by
            nx = (bx * c00 + by * c01) + c02
            ny = (bx * c10 + by * c11) + c12
            norm = math.sqrt(nx * nx + ny * ny)
            normal[k, 0] = nx / norm
            normal[k, 1] = ny / norm
    return base, normal


@njit(cache=True, nogil=True)
def quick_support_counts(gx, gy, base, normal, signs, starts, offsets, cos_misalignment, gradient_threshold):
    """The fast validation of :func:`vision.ellipse.validation.quick_supports`: for each candidate
    (its points ``base[starts[c]:starts[c + 1]]`` around the ellipse, unit normals there, polarity
    sign ``signs[c]``), how many points hold, at one of ``offsets`` px along the normal, a gradient
    of that polarity at least ``gradient_threshold`` along the normal and aligned with it (the
    numpy arithmetic, sample by sample: the same counts)."""
    k = len(starts) - 1
    counts = np.zeros(k, np.int64)
    for c in range(k):
        sign = signs[c]
        held = 0
        for i in range(starts[c], starts[c + 1]):
            bx, by = base[i, 0], base[i, 1]
            nx, ny = normal[i, 0], normal[i, 1]
            for o in range(len(offsets)):
                sx, sy = bilinear_pair(gx, gy, np.float32(bx + offsets[o] * nx), np.float32(by + offsets[o] * ny))
                along = sign * (np.float64(sx) * nx + np.float64(sy) * ny)
                if along >= cos_misalignment * np.float64(math.hypot(sx, sy)) and along >= gradient_threshold:
                    held += 1
                    break
        counts[c] = held
    return counts


@njit(cache=True, inline="always")
def _cross_2(ax, ay, bx, by):
    return ax * by - ay * bx


@njit(cache=True, inline="always")
def _angle_between(ax, ay, bx, by):
    return abs(math.atan2(_cross_2(ax, ay, bx, by), ax * bx + ay * by))


@njit(cache=True, inline="always")
def _intersect(px, py, dx, dy, qx, qy, ex, ey):
    """Intersection of the lines p + s d and q + t e (ok False when nearly parallel)."""
    denominator = _cross_2(dx, dy, ex, ey)
    if abs(denominator) < 1e-6 * math.hypot(dx, dy) * math.hypot(ex, ey):
        return 0.0, 0.0, False
    s = _cross_2(qx - px, qy - py, ex, ey) / denominator
    return px + s * dx, py + s * dy, True


@njit(cache=True, nogil=True)
def arc_spans(first, middle, last, t1, t2, t3, inward):
    """Span angles (rad) of arcs (as ``span_angle`` of tests/oracles/ellipse.py, the same double
    arithmetic): from (n, 2) arrays of their first, middle and last ridge points, the unit tangents
    there and the inward normal at the middle point. Yuen's centre (the chord-midpoint lines
    through the tangents' intersections) gives the span; the tangent's total turn replaces it when
    the construction degenerates, puts the centre on the convex side or far off."""
    n = first.shape[0]
    out = np.empty(n)
    for k in range(n):
        p1x, p1y = first[k, 0], first[k, 1]
        p2x, p2y = middle[k, 0], middle[k, 1]
        p3x, p3y = last[k, 0], last[k, 1]
        a1x, a1y = t1[k, 0], t1[k, 1]
        a2x, a2y = t2[k, 0], t2[k, 1]
        a3x, a3y = t3[k, 0], t3[k, 1]
        turn = _angle_between(a1x, a1y, a2x, a2y) + _angle_between(a2x, a2y, a3x, a3y)
        out[k] = turn
        q12x, q12y, ok12 = _intersect(p1x, p1y, a1x, a1y, p2x, p2y, a2x, a2y)
        q23x, q23y, ok23 = _intersect(p2x, p2y, a2x, a2y, p3x, p3y, a3x, a3y)
        if not (ok12 and ok23):
            continue
        m12x, m12y = 0.5 * (p1x + p2x), 0.5 * (p1y + p2y)
        m23x, m23y = 0.5 * (p2x + p3x), 0.5 * (p2y + p3y)
        cx, cy, ok = _intersect(m12x, m12y, q12x - m12x, q12y - m12y, m23x, m23y, q23x - m23x, q23y - m23y)
        if not ok or (cx - p2x) * inward[k, 0] + (cy - p2y) * inward[k, 1] <= 0.0:
            continue
        span = _angle_between(p1x - cx, p1y - cy, p2x - cx, p2y - cy) + _angle_between(p2x - cx, p2y - cy, p3x - cx, p3y - cy)
        if span < 2.0 * turn + 0.5:  # (a centre far outside the arc's plausible range is noise)
            out[k] = span
    return out


@njit(cache=True, nogil=True)
def squared_sampson(points, owner, conics):
    """Squared Sampson distance of each point to the conic of its owner (points (n, 2), owner (n,),
    conics (k, 3, 3)): the arithmetic of ``einsum("ni,nij->nj")`` / ``einsum("nj,nj->n")`` over
    homogeneous points, term for term in numpy's order, without the (n, 3, 3) stack of conics."""
    n = points.shape[0]
    out = np.empty(n)
    for i in range(n):
        C = conics[owner[i]]
        x, y = points[i, 0], points[i, 1]
        r0 = x * C[0, 0] + y * C[1, 0] + 1.0 * C[2, 0]
        r1 = x * C[0, 1] + y * C[1, 1] + 1.0 * C[2, 1]
        r2 = x * C[0, 2] + y * C[1, 2] + 1.0 * C[2, 2]
        value = (r0 * x + r2 * 1.0) + r1 * y
        norm = max(2.0 * math.hypot(r0, r1), 1e-300)
        d = value / norm
        out[i] = d * d
    return out


@njit(cache=True, nogil=True)
def pairs_within(ends, starts, reach, cell):
    """Every pair (i, j) with ``|starts[j] - ends[i]| <= reach[i]`` (ends (n, 2), starts (m, 2)),
    sorted by i then j: the candidate links of :func:`vision.ellipse.arcs.link_arcs`, from a grid of
    the starts with ``cell`` px cells (each end looks at the cells its own reach covers)."""
    n, m = ends.shape[0], starts.shape[0]
    if n == 0 or m == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    x0, y0 = starts[0, 0], starts[0, 1]
    x1, y1 = x0, y0
    for j in range(m):
        x0, x1 = min(x0, starts[j, 0]), max(x1, starts[j, 0])
        y0, y1 = min(y0, starts[j, 1]), max(y1, starts[j, 1])
    cols = int((x1 - x0) / cell) + 1
    rows = int((y1 - y0) / cell) + 1
    key = np.empty(m, np.int64)
    for j in range(m):
        key[j] = int((starts[j, 1] - y0) / cell) * cols + int((starts[j, 0] - x0) / cell)
    order = np.argsort(key, kind="mergesort")  # (stable: each cell's starts in index order)
    first = np.zeros(rows * cols + 1, np.int64)
    for j in range(m):
        first[key[j] + 1] += 1
    for c in range(rows * cols):
        first[c + 1] += first[c]
    out_i = []
    out_j = []
    found = np.empty(m, np.int64)
    for i in range(n):
        ex, ey, r = ends[i, 0], ends[i, 1], reach[i]
        c0 = max(int(math.floor((ex - r - x0) / cell)), 0)
        c1 = min(int(math.floor((ex + r - x0) / cell)), cols - 1)
        r0 = max(int(math.floor((ey - r - y0) / cell)), 0)
        r1 = min(int(math.floor((ey + r - y0) / cell)), rows - 1)
        k = 0
        for row in range(r0, r1 + 1):
            for col in range(c0, c1 + 1):
                c = row * cols + col
                for t in range(first[c], first[c + 1]):
                    j = order[t]
                    dx, dy = starts[j, 0] - ex, starts[j, 1] - ey
                    if math.sqrt(dx * dx + dy * dy) <= r:
                        found[k] = j
                        k += 1
        chosen = np.sort(found[:k])
        for t in range(k):
            out_i.append(i)
            out_j.append(chosen[t])
    return np.array(out_i, np.int64), np.array(out_j, np.int64)


@njit(cache=True)
def _squared_distance(a, i, b, j):
    # (in coordinate order, as scipy's cKDTree and numpy's sum over 4 coordinates add them)
    s = 0.0
    for k in range(a.shape[1]):
        d = a[i, k] - b[j, k]
        s += d * d
    return s


@njit(cache=True)
def mean_shift_labels(points, bandwidth, max_iterations):
    """The flat-kernel mean shift of :func:`vision.ellipse.clustering.mean_shift` in one call:
    every point with another within ``bandwidth`` climbs to the mean of the original points within
    ``bandwidth`` of its mode (summed in index order) until the largest step is below 1e-3
    bandwidths; then, in point order, each unlabelled point and the unlabelled points whose modes
    lie closer than half a bandwidth to its mode take the next label. The neighbours from all
    distances (a few hundred candidates at most), the same sets as a KD-tree's."""
    n, dim = points.shape
    bound = bandwidth * bandwidth
    modes = points.copy()
    moving = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        count = 0
        for j in range(n):
            if _squared_distance(points, i, points, j) <= bound:
                count += 1
                if count > 1:
                    break
        if count > 1:
            moving[m] = i
            m += 1
    shifted = np.empty((m, dim))
    total = np.empty(dim)
    for _ in range(max_iterations):
        if m == 0:
            break
        moved = 0.0
        for q in range(m):
            i = moving[q]
            total[:] = 0.0
            count = 0
            for j in range(n):
                if _squared_distance(modes, i, points, j) <= bound:
                    for k in range(dim):
                        total[k] += points[j, k]
                    count += 1
            step = 0.0
            for k in range(dim):
                shifted[q, k] = total[k] / count if count else modes[i, k]
                d = shifted[q, k] - modes[i, k]
                step += d * d
            moved = max(moved, math.sqrt(step))
        for q in range(m):
            modes[moving[q]] = shifted[q]
        if moved < 1e-3 * bandwidth:
            break
    labels = np.full(n, -1, np.int64)
    half = 0.5 * bandwidth
    label = 0
    for i in range(n):
        if labels[i] >= 0:
            continue
        labels[i] = label
        for j in range(i + 1, n):
            if labels[j] < 0 and math.sqrt(_squared_distance(modes, j, modes, i)) < half:
                labels[j] = label
        label += 1
    return labels
