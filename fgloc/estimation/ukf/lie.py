"""Vectorized SO(3) maps for sigma-point batches, and the weighted (Karcher) mean on SO(3).

:mod:`fgloc.base.geometry.so3` works on single elements (its ``log_batch`` loops in Python); the filter
needs exp/log over hundreds of sigma points per step, so these are closed-form numpy over leading
dimensions with the same small-angle series.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

_SMALL = 1e-4


def exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues over (..., 3) rotation vectors (rad) -> (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    if phi.ndim == 2 and len(phi):
        # scipy's compiled Rodrigues (series near zero) is several times cheaper per call.
        return Rotation.from_rotvec(phi).as_matrix()
    x, y, z = phi[..., 0], phi[..., 1], phi[..., 2]
    theta2 = x * x + y * y + z * z
    if theta2.size and theta2.min() >= _SMALL * _SMALL:
        theta = np.sqrt(theta2)
        half = np.sin(0.5 * theta)
        a = np.sin(theta) / theta
        b = 2.0 * half * half / theta2  # (1 - cos t) / t^2 without the cancellation
    else:
        small = theta2 < _SMALL * _SMALL
        theta = np.sqrt(np.where(small, 1.0, theta2))
        half = np.sin(0.5 * theta)
        a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
        b = np.where(small, 0.5 - theta2 / 24.0, 2.0 * half * half / (theta * theta))
    # I + a K + b K^2 with K^2 = phi phi^T - theta^2 I, written out element by element.
    R = np.empty(phi.shape[:-1] + (3, 3))
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    R[..., 0, 0] = 1.0 - b * (y * y + z * z)
    R[..., 1, 1] = 1.0 - b * (x * x + z * z)
    R[..., 2, 2] = 1.0 - b * (x * x + y * y)
    R[..., 0, 1] = bxy - a * z
    R[..., 1, 0] = bxy + a * z
    R[..., 0, 2] = bxz + a * y
    R[..., 2, 0] = bxz - a * y
    R[..., 1, 2] = byz - a * x
    R[..., 2, 1] = byz + a * x
    return R


def log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of (..., 3, 3) rotations, angle in [0, pi], robust near 0 and pi."""
    R = np.asarray(R, dtype=float)
    cos_theta = np.clip(0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0), -1.0, 1.0)
    skew = np.empty(R.shape[:-2] + (3,))
    skew[..., 0] = 0.5 * (R[..., 2, 1] - R[..., 1, 2])
    skew[..., 1] = 0.5 * (R[..., 0, 2] - R[..., 2, 0])
    skew[..., 2] = 0.5 * (R[..., 1, 0] - R[..., 0, 1])
    sin_theta = np.sqrt(skew[..., 0] ** 2 + skew[..., 1] ** 2 + skew[..., 2] ** 2)
    theta = np.arctan2(sin_theta, cos_theta)
    small = theta < _SMALL
    factor = np.where(small, 1.0 + theta * theta / 6.0, theta / np.where(small, 1.0, sin_theta))
    out = skew * factor[..., None]
    if theta.size and theta.max() > np.pi - 1e-3:
        near_pi = theta > np.pi - 1e-3
        # The antisymmetric part vanishes at pi; take the axis from the symmetric part.
        Rs = R[near_pi]
        sym = 0.5 * (Rs + np.swapaxes(Rs, -1, -2)) - cos_theta[near_pi][:, None, None] * np.eye(3)
        column = np.argmax(np.diagonal(sym, axis1=-2, axis2=-1), axis=-1)
        axis = np.take_along_axis(sym, column[:, None, None].repeat(3, 1), axis=2)[..., 0]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        flip = np.einsum("ni,ni->n", axis, skew[near_pi]) < 0.0
        axis[flip] *= -1.0
        out[near_pi] = axis * theta[near_pi][:, None]
    return out


def weighted_mean(rotations: np.ndarray, weights: np.ndarray, initial: np.ndarray | None = None,
                  iterations: int = 10, tolerance: float = 1e-12) -> np.ndarray:
    """Weighted Karcher mean ``argmin_R sum_i w_i |log(R^T R_i)|^2`` of (N, 3, 3) rotations by
    Gauss-Newton in the tangent space at the current mean (weights may be negative, as UKF weights
    are, provided they sum to one). Starts from ``initial`` (default the first rotation)."""
    weights = np.asarray(weights, dtype=float)
    mean = rotations[0] if initial is None else np.asarray(initial, dtype=float)
    for _ in range(iterations):
        step = np.einsum("n,ni->i", weights, log(np.einsum("ji,njk->nik", mean, rotations))) / weights.sum()
        mean = mean @ exp(step)
        if float(step @ step) < tolerance * tolerance:
            break
    return mean
