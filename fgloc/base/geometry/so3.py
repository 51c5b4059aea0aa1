"""SO(3): hat/vee, exponential and logarithm maps, Jacobians, quaternions.

Conventions (DESIGN.md): ``R_XY`` maps Y-coordinates to X-coordinates; quaternions are Hamilton,
scalar first ``(qw, qx, qy, qz)``. All functions are pure and work on single elements (3-vectors,
3x3 matrices); the ``*_batch`` variants take leading array dimensions.

The right Jacobian ``J_r(phi)`` satisfies ``exp(phi + d) ~= exp(phi) exp(J_r(phi) d)`` and the left
Jacobian ``J_l(phi) = J_r(-phi)`` satisfies ``exp(phi + d) ~= exp(J_l(phi) d) exp(phi)``.
"""

from __future__ import annotations

import numpy as np

# Below this angle the closed forms lose precision to cancellation; Taylor series take over.
_SMALL_ANGLE = 1e-4


def hat(phi: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix ``phi^`` with ``hat(a) @ b == cross(a, b)``."""
    x, y, z = phi
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def hat_batch(phi: np.ndarray) -> np.ndarray:
    """:func:`hat` over (..., 3) vectors, returning (..., 3, 3)."""
    K = np.zeros(phi.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -phi[..., 2], phi[..., 1]
    K[..., 1, 0], K[..., 1, 2] = phi[..., 2], -phi[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -phi[..., 1], phi[..., 0]
    return K


def vee(matrix: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat`: the 3-vector of a (nearly) skew-symmetric matrix."""
    return 0.5 * np.array(
        [matrix[2, 1] - matrix[1, 2], matrix[0, 2] - matrix[2, 0], matrix[1, 0] - matrix[0, 1]]
    )


def exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation matrix ``exp(phi^)`` of a rotation vector (rad)."""
    phi = np.asarray(phi, dtype=float)
    theta2 = float(phi @ phi)
    theta = np.sqrt(theta2)
    K = hat(phi)
    if theta < _SMALL_ANGLE:
        a = 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0
        b = 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0
    else:
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / theta2
    return np.eye(3) + a * K + b * (K @ K)


def log(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``log(R)^v`` with angle in [0, pi], accurate near 0 and near pi."""
    R = np.asarray(R, dtype=float)
    cos_theta = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    skew = vee(R)  # = sin(theta) * axis
    sin_theta = np.linalg.norm(skew)
    theta = np.arctan2(sin_theta, cos_theta)
    if theta < _SMALL_ANGLE:
        # theta / sin(theta) ~= 1 + theta^2 / 6
        return skew * (1.0 + theta * theta / 6.0)
    if theta < np.pi - 1e-3:
        return skew * (theta / sin_theta)
    # Near pi the antisymmetric part vanishes; the axis comes from the symmetric part
    # R = I + 2 n n^T - ... -> (R + I)/2 ~= n n^T for theta = pi.
    symmetric = 0.5 * (R + R.T) - cos_theta * np.eye(3)
    column = int(np.argmax(np.diag(symmetric)))
    axis = symmetric[:, column] / np.sqrt(max(symmetric[column, column], 1e-300))
    axis /= np.linalg.norm(axis)
    if axis @ skew < 0.0:
        axis = -axis
    return axis * theta


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian of SO(3): ``exp(phi + d) ~= exp(phi) exp(J_r(phi) d)``."""
    phi = np.asarray(phi, dtype=float)
    theta2 = float(phi @ phi)
    theta = np.sqrt(theta2)
    K = hat(phi)
    if theta < _SMALL_ANGLE:
        b = 0.5 - theta2 / 24.0
        c = 1.0 / 6.0 - theta2 / 120.0
    else:
        b = (1.0 - np.cos(theta)) / theta2
        c = (theta - np.sin(theta)) / (theta2 * theta)
    return np.eye(3) - b * K + c * (K @ K)


def right_jacobian_batch(phi: np.ndarray) -> np.ndarray:
    """:func:`right_jacobian` over (..., 3) rotation vectors, returning (..., 3, 3):
    ``J_r = I - (1 - cos t) / t^2 K + (t - sin t) / t^3 K^2``, ``K = phi^``, ``t = |phi|`` (the same
    series below the small angle)."""
    phi = np.asarray(phi, dtype=float)
    theta2 = np.sum(phi * phi, axis=-1)
    small = theta2 < _SMALL_ANGLE * _SMALL_ANGLE
    safe2 = np.where(small, 1.0, theta2)
    theta = np.sqrt(safe2)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / safe2)
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (theta - np.sin(theta)) / (safe2 * theta))
    K = hat_batch(phi)
    return np.eye(3) - b[..., None, None] * K + c[..., None, None] * (K @ K)


def left_jacobian(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3): ``J_l(phi) = J_r(-phi)``."""
    return right_jacobian(-np.asarray(phi, dtype=float))


def right_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """Inverse of :func:`right_jacobian` (closed form, valid for angles below 2 pi)."""
    phi = np.asarray(phi, dtype=float)
    theta2 = float(phi @ phi)
    theta = np.sqrt(theta2)
    K = hat(phi)
    if theta < _SMALL_ANGLE:
        d = 1.0 / 12.0 + theta2 / 720.0
    else:
        d = 1.0 / theta2 - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta))
    return np.eye(3) + 0.5 * K + d * (K @ K)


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
    """Rotation matrix of a Hamilton quaternion ``(qw, qx, qy, qz)`` (normalized first)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Hamilton quaternion ``(qw, qx, qy, qz)`` of a rotation matrix, with ``qw >= 0``."""
    R = np.asarray(R, dtype=float)
    trace = np.trace(R)
    # Shepperd's method: branch on the largest diagonal term for stability.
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


def quaternions_to_matrices(q: np.ndarray) -> np.ndarray:
    """Batch of (N, 4) scalar-first quaternions to (N, 3, 3) rotation matrices."""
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


def matrices_to_quaternions(R: np.ndarray) -> np.ndarray:
    """Batch of (N, 3, 3) rotation matrices to (N, 4) scalar-first quaternions (``qw >= 0``)."""
    R = np.asarray(R, dtype=float)
    return np.array([matrix_to_quaternion(m) for m in R.reshape(-1, 3, 3)]).reshape(R.shape[:-2] + (4,))


def exp_batch(phi: np.ndarray) -> np.ndarray:
    """Vectorized :func:`exp` over (N, 3) rotation vectors, returning (N, 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    theta2 = np.sum(phi * phi, axis=-1)
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = hat_batch(phi)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def log_batch(R: np.ndarray) -> np.ndarray:
    """:func:`log` applied to each of (N, 3, 3) matrices, returning (N, 3)."""
    R = np.asarray(R, dtype=float)
    return np.array([log(m) for m in R.reshape(-1, 3, 3)]).reshape(R.shape[:-2] + (3,))


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (Frobenius norm) to a 3x3 matrix, via SVD."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def slerp_matrices(R0: np.ndarray, R1: np.ndarray, fraction: float) -> np.ndarray:
    """Geodesic interpolation ``R0 exp(fraction log(R0^T R1))``."""
    return R0 @ exp(fraction * log(R0.T @ R1))


def chordal_mean(rotations: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted chordal L2 mean of (N, 3, 3) rotations (projection of the weighted sum)."""
    rotations = np.asarray(rotations, dtype=float)
    if weights is None:
        weights = np.full(len(rotations), 1.0 / len(rotations))
    return project_to_so3(np.einsum("n,nij->ij", np.asarray(weights, dtype=float), rotations))
