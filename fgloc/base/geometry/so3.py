"""SO(3): hat/vee, exponential and logarithm maps, Jacobians, quaternions, means.

Conventions (docs/design.md): ``R_XY`` maps Y-coordinates to X-coordinates; quaternions are
Hamilton, scalar first ``(qw, qx, qy, qz)`` (scipy's are scalar last: :func:`wxyz_to_xyzw`,
:func:`xyzw_to_wxyz`). Every function is pure and works over leading dimensions: (..., 3) rotation
vectors, (..., 3, 3) matrices, (..., 4) quaternions; a single element is the case of none.

The right Jacobian ``J_r(phi)`` satisfies ``exp(phi + d) ~= exp(phi) exp(J_r(phi) d)`` and the left
Jacobian ``J_l(phi) = J_r(-phi)`` satisfies ``exp(phi + d) ~= exp(J_l(phi) d) exp(phi)``.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

# Below this angle the closed forms lose precision to cancellation; Taylor series take over.
_SMALL_ANGLE = 1e-4


def hat(phi: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices (..., 3, 3) of (..., 3) vectors: ``hat(a) @ b == cross(a, b)``."""
    phi = np.asarray(phi, dtype=float)
    K = np.zeros(phi.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -phi[..., 2], phi[..., 1]
    K[..., 1, 0], K[..., 1, 2] = phi[..., 2], -phi[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -phi[..., 1], phi[..., 0]
    return K


def vee(matrix: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat`: the (..., 3) vectors of (nearly) skew-symmetric (..., 3, 3) matrices."""
    m = np.asarray(matrix, dtype=float)
    return 0.5 * np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], axis=-1
    )


def exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotations (..., 3, 3) ``exp(phi^)`` of (..., 3) rotation vectors (rad)."""
    phi = np.asarray(phi, dtype=float)
    flat = np.ascontiguousarray(phi.reshape(-1, 3))
    return _exp_kernel(flat).reshape(phi.shape[:-1] + (3, 3))


@njit(cache=True)
def exp_into(x: float, y: float, z: float, R: np.ndarray) -> None:
    """``exp`` of one rotation vector written into the (3, 3) array ``R`` (compiled; for kernels)."""
    theta2 = x * x + y * y + z * z
    if theta2 < _SMALL_ANGLE * _SMALL_ANGLE:
        a = 1.0 - theta2 / 6.0
        b = 0.5 - theta2 / 24.0
    else:
        theta = np.sqrt(theta2)
        half = np.sin(0.5 * theta)
        a = np.sin(theta) / theta
        b = 2.0 * half * half / theta2  # (1 - cos t) / t^2 without the cancellation
    # I + a K + b K^2 with K^2 = phi phi^T - theta^2 I, element by element.
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    R[0, 0] = 1.0 - b * (y * y + z * z)
    R[1, 1] = 1.0 - b * (x * x + z * z)
    R[2, 2] = 1.0 - b * (x * x + y * y)
    R[0, 1] = bxy - a * z
    R[1, 0] = bxy + a * z
    R[0, 2] = bxz + a * y
    R[2, 0] = bxz - a * y
    R[1, 2] = byz - a * x
    R[2, 1] = byz + a * x


@njit(cache=True)
def _exp_kernel(phi):
    # One compiled pass: the filter calls exp on a few dozen vectors tens of thousands of times,
    # where numpy's (or scipy's) per-call overhead was most of its cost.
    R = np.empty((phi.shape[0], 3, 3))
    for i in range(phi.shape[0]):
        exp_into(phi[i, 0], phi[i, 1], phi[i, 2], R[i])
    return R


def log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) ``log(R)^v`` of (..., 3, 3) rotations, angle in [0, pi], accurate
    near 0 and near pi."""
    R = np.asarray(R, dtype=float)
    flat = np.ascontiguousarray(R.reshape(-1, 3, 3))
    return _log_kernel(flat).reshape(R.shape[:-2] + (3,))


@njit(cache=True)
def log_into(R: np.ndarray, out: np.ndarray) -> None:
    """``log`` of one (3, 3) rotation written into the (3,) array ``out`` (compiled; for kernels).
    The angle from atan2(|skew|, cos); theta / sin by its series below the small angle; near pi the
    antisymmetric part vanishes and the axis comes from the symmetric part
    (R + R^T)/2 - cos(theta) I = (1 - cos(theta)) n n^T, its largest column, signed like the
    antisymmetric part."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    c = min(max(c, -1.0), 1.0)
    sx = 0.5 * (R[2, 1] - R[1, 2])
    sy = 0.5 * (R[0, 2] - R[2, 0])
    sz = 0.5 * (R[1, 0] - R[0, 1])
    s = np.sqrt(sx * sx + sy * sy + sz * sz)
    theta = np.arctan2(s, c)
    if theta > np.pi - 1e-3:
        best, column = -np.inf, 0
        for k in range(3):
            if R[k, k] - c > best:
                best, column = R[k, k] - c, k
        ax0 = 0.5 * (R[0, column] + R[column, 0]) - (c if column == 0 else 0.0)
        ax1 = 0.5 * (R[1, column] + R[column, 1]) - (c if column == 1 else 0.0)
        ax2 = 0.5 * (R[2, column] + R[column, 2]) - (c if column == 2 else 0.0)
        scale = theta / np.sqrt(ax0 * ax0 + ax1 * ax1 + ax2 * ax2)
        if ax0 * sx + ax1 * sy + ax2 * sz < 0.0:
            scale = -scale
        out[0], out[1], out[2] = ax0 * scale, ax1 * scale, ax2 * scale
        return
    if theta < _SMALL_ANGLE:
        factor = 1.0 + theta * theta / 6.0
    else:
        factor = theta / (s if s > 0.0 else 1.0)
    out[0], out[1], out[2] = sx * factor, sy * factor, sz * factor


@njit(cache=True)
def _log_kernel(R):
    # Compiled for the same reason as _exp_kernel.
    out = np.empty((R.shape[0], 3))
    for i in range(R.shape[0]):
        log_into(R[i], out[i])
    return out


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """Right Jacobians (..., 3, 3) of (..., 3) rotation vectors, ``exp(phi + d) ~= exp(phi) exp(J_r d)``:
    ``J_r = I - (1 - cos t) / t^2 K + (t - sin t) / t^3 K^2``, ``K = phi^``, ``t = |phi|`` (series
    below the small angle)."""
    phi = np.asarray(phi, dtype=float)
    theta2 = np.sum(phi * phi, axis=-1)
    small = theta2 < _SMALL_ANGLE * _SMALL_ANGLE
    safe2 = np.where(small, 1.0, theta2)
    theta = np.sqrt(safe2)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / safe2)
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (theta - np.sin(theta)) / (safe2 * theta))
    K = hat(phi)
    return np.eye(3) - b[..., None, None] * K + c[..., None, None] * (K @ K)


def left_jacobian(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3): ``J_l(phi) = J_r(-phi)``."""
    return right_jacobian(-np.asarray(phi, dtype=float))


def right_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """Inverses of :func:`right_jacobian` (closed form, valid for angles below 2 pi)."""
    phi = np.asarray(phi, dtype=float)
    theta2 = np.sum(phi * phi, axis=-1)
    small = theta2 < _SMALL_ANGLE * _SMALL_ANGLE
    safe2 = np.where(small, 1.0, theta2)
    theta = np.sqrt(safe2)
    d = np.where(small, 1.0 / 12.0 + theta2 / 720.0, 1.0 / safe2 - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta)))
    K = hat(phi)
    return np.eye(3) + 0.5 * K + d[..., None, None] * (K @ K)


def left_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """Inverse of :func:`left_jacobian`."""
    return right_jacobian_inverse(-np.asarray(phi, dtype=float))


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """(..., 4) scalar-first ``(qw, qx, qy, qz)`` to scipy's scalar-last ``(qx, qy, qz, qw)`` (a copy)."""
    return np.asarray(q)[..., [1, 2, 3, 0]]


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """(..., 4) scipy's scalar-last ``(qx, qy, qz, qw)`` to scalar-first ``(qw, qx, qy, qz)`` (a copy)."""
    return np.asarray(q)[..., [3, 0, 1, 2]]


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of (..., 4) Hamilton quaternions ``(qw, qx, qy, qz)``
    (normalized first)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Hamilton quaternions (..., 4) ``(qw, qx, qy, qz)`` of (..., 3, 3) rotations, with ``qw >= 0``.

    Shepperd's method: branch on the largest of the trace and the diagonal for stability. Stacks go
    to scipy's compiled version of it (the simulator converts whole trajectories); a single matrix
    (the filters and smoothers, row by row) is converted here, which is several times cheaper than a
    scipy call. The two agree to ~1e-16."""
    R = np.asarray(R, dtype=float)
    if R.ndim > 2:
        q = xyzw_to_wxyz(Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()).reshape(R.shape[:-2] + (4,))
        return np.where(q[..., :1] < 0.0, -q, q)
    trace = np.trace(R)
    if trace > max(R[0, 0], R[1, 1], R[2, 2]):
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotations (Frobenius norm) to (..., 3, 3) matrices, via SVD."""
    U, _, Vt = np.linalg.svd(M)
    U = U.copy()
    U[..., :, 2] *= np.sign(np.linalg.det(U @ Vt))[..., None]
    return U @ Vt


def slerp_matrices(R0: np.ndarray, R1: np.ndarray, fraction: float | np.ndarray) -> np.ndarray:
    """Geodesic interpolation ``R0 exp(fraction log(R0^T R1))`` over leading dimensions."""
    step = log(np.swapaxes(R0, -1, -2) @ R1)
    return R0 @ exp(np.asarray(fraction, dtype=float)[..., None] * step)


def chordal_mean(rotations: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted chordal L2 mean of (N, 3, 3) rotations (projection of the weighted sum)."""
    rotations = np.asarray(rotations, dtype=float)
    if weights is None:
        weights = np.full(len(rotations), 1.0 / len(rotations))
    return project_to_so3(np.einsum("n,nij->ij", np.asarray(weights, dtype=float), rotations))


def karcher_mean(rotations: np.ndarray, weights: np.ndarray, initial: np.ndarray | None = None,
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
