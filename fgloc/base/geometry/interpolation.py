"""Cubic Hermite interpolation of a pose series that follows the motion between its samples.

Linear positions and slerp cut the bird's swing between estimator samples (10 Hz for the UKF):
a chord of a pendulum arc. Here a position moves on the cubic that matches the samples and their
velocities at both ends, and a rotation on the cubic in the tangent space of the earlier sample that
matches both rotations and the angular rates (estimated from the neighbouring samples, as a
Catmull-Rom spline does). At a sample's own time both return the sample exactly (the interval's
fraction is exactly 0 there). The per-interval cubics are prepared with numpy over the samples; the
per-query work (a magnetometer's 1 kHz over a whole flight) is one pass of a numba kernel
(``cache=True``: compiled once per machine, then loaded).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fgloc.base.geometry import so3


def _rates_from_slopes(h: np.ndarray, slopes: np.ndarray) -> np.ndarray:
    """Derivatives at the knots from the mean slopes (N-1, d) over intervals of lengths ``h``
    (N-1,): the weighted central difference inside (exact for a parabola on uneven spacing),
    one-sided at the ends."""
    rates = np.empty((len(h) + 1, slopes.shape[1]))
    h = h[:, None]
    rates[1:-1] = (h[1:] * slopes[:-1] + h[:-1] * slopes[1:]) / (h[:-1] + h[1:])
    rates[0], rates[-1] = slopes[0], slopes[-1]
    return rates


def _cubic_coefficients(start: np.ndarray, end: np.ndarray, slope0: np.ndarray, slope1: np.ndarray) -> np.ndarray:
    """Per interval (N-1, 4, d) the coefficients ``c0 + c1 s + c2 s^2 + c3 s^3`` of the cubic Hermite
    from ``start`` to ``end`` with derivatives (per unit ``s``) ``slope0`` and ``slope1``."""
    delta = end - start
    return np.ascontiguousarray(np.stack([start, slope0, 3.0 * delta - 2.0 * slope0 - slope1, -2.0 * delta + slope0 + slope1], axis=1))


@njit(cache=True, inline="always")
def _locate(knots, t, hint):
    """Interval k and fraction s of a query (clamped to the knots); s is exactly 0 at a knot.
    ``hint`` is the previous query's interval: sorted queries (a sensor log) walk forward from it
    instead of searching."""
    n = len(knots)
    if t <= knots[0]:
        return 0, 0.0
    if t >= knots[n - 1]:
        return n - 2, 1.0
    k = hint
    if knots[k] <= t:
        steps = 0
        while k + 1 < n - 1 and knots[k + 1] <= t and steps < 8:
            k += 1
            steps += 1
        if knots[k + 1] <= t:
            k = np.searchsorted(knots, t, side="right") - 1
    else:
        k = np.searchsorted(knots, t, side="right") - 1
    return k, (t - knots[k]) / (knots[k + 1] - knots[k])


@njit(cache=True)
def _positions_kernel(knots, position, coefficients, t, out):
    k = 0
    for i in range(len(t)):
        k, s = _locate(knots, t[i], k)
        for d in range(3):
            if s == 0.0:
                out[i, d] = position[k, d]
            elif s == 1.0:
                out[i, d] = position[k + 1, d]
            else:
                c = coefficients
                out[i, d] = c[k, 0, d] + s * (c[k, 1, d] + s * (c[k, 2, d] + s * c[k, 3, d]))


@njit(cache=True)
def _rotations_kernel(knots, quaternion, coefficients, t, out):
    k = 0
    for i in range(len(t)):
        k, s = _locate(knots, t[i], k)
        if s == 0.0 or s == 1.0:
            j = k if s == 0.0 else k + 1
            for d in range(4):
                out[i, d] = quaternion[j, d]
            continue
        c = coefficients
        x = c[k, 0, 0] + s * (c[k, 1, 0] + s * (c[k, 2, 0] + s * c[k, 3, 0]))
        y = c[k, 0, 1] + s * (c[k, 1, 1] + s * (c[k, 2, 1] + s * c[k, 3, 1]))
        z = c[k, 0, 2] + s * (c[k, 1, 2] + s * (c[k, 2, 2] + s * c[k, 3, 2]))
        angle = np.sqrt(x * x + y * y + z * z)
        bw = np.cos(0.5 * angle)
        scale = 0.5 - angle * angle / 48.0 if angle < 1e-6 else np.sin(0.5 * angle) / angle
        bx, by, bz = scale * x, scale * y, scale * z
        aw, ax, ay, az = quaternion[k, 0], quaternion[k, 1], quaternion[k, 2], quaternion[k, 3]
        w = aw * bw - ax * bx - ay * by - az * bz
        qx = aw * bx + ax * bw + ay * bz - az * by
        qy = aw * by - ax * bz + ay * bw + az * bx
        qz = aw * bz + ax * by - ay * bx + az * bw
        norm = np.sqrt(w * w + qx * qx + qy * qy + qz * qz)
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = w / norm, qx / norm, qy / norm, qz / norm


def hermite_positions(knots: np.ndarray, position: np.ndarray, velocity: np.ndarray | None, t: np.ndarray) -> np.ndarray:
    """Positions (M, 3) at times ``t`` (clamped to the knots) on the cubic through the samples
    ``position`` (N, 3) with the derivatives ``velocity`` (N, 3) (finite differences of the
    positions when None)."""
    knots, position = np.asarray(knots, dtype=float), np.asarray(position, dtype=float)
    t = np.ascontiguousarray(np.atleast_1d(t), dtype=float)
    if len(knots) == 1:
        return np.repeat(position[:1], len(t), axis=0)
    h = np.diff(knots)[:, None]
    if velocity is None:
        velocity = _rates_from_slopes(h[:, 0], np.diff(position, axis=0) / h)
    coefficients = _cubic_coefficients(position[:-1], position[1:], h * velocity[:-1], h * velocity[1:])
    out = np.empty((len(t), 3))
    _positions_kernel(knots, np.ascontiguousarray(position), coefficients, t, out)
    return out


def hermite_rotations(knots: np.ndarray, quaternion: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit quaternions (M, 4, w-x-y-z) at times ``t`` (clamped) of the rotations ``quaternion``
    (N, 4): ``R_k exp(theta(s))`` with ``theta`` the cubic Hermite in the tangent at ``R_k`` from 0
    to ``log(R_k^T R_k+1)`` whose end slopes are the body rates at both samples (weighted central
    differences of the relative rotations; the far one carried into the tangent at ``R_k``). Each
    result has the sign of the sample before it."""
    knots, q = np.asarray(knots, dtype=float), np.ascontiguousarray(quaternion, dtype=float)
    t = np.ascontiguousarray(np.atleast_1d(t), dtype=float)
    if len(knots) == 1:
        return np.repeat(q[:1], len(t), axis=0)
    R = so3.quaternion_to_matrix(q)
    steps = so3.log(np.swapaxes(R[:-1], -1, -2) @ R[1:])  # (N-1, 3) body-frame rotation over each interval
    h = np.diff(knots)
    rates = _rates_from_slopes(h, steps / h[:, None])  # body rates at the knots (rad/s)
    # The slope of theta at the far end: the rate there in the tangent at R_k
    # (d/dt R_k exp(theta) = R_k exp(theta) J_r(theta) theta').
    far = np.einsum("nij,nj->ni", so3.right_jacobian_inverse(steps), rates[1:])
    span = h[:, None]
    coefficients = _cubic_coefficients(np.zeros_like(steps), steps, span * rates[:-1], span * far)
    out = np.empty((len(t), 4))
    _rotations_kernel(knots, q, coefficients, t, out)
    return out
