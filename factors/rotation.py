"""AHRS rotation factor: ``y_R = log(Rbar_LG R_GL)^v`` against the bird's attitude reference.

A unary CustomFactor on the bird Pose3 (the rotation is part of the pose that the IMU factor needs,
so gtsam's PriorFactorRot3 does not apply, and PoseRotationPrior3D uses an identity Jacobian that is
exact only at zero error). The residual is in L coordinates; its exact Jacobian with respect to the
pose's rotation increment is the inverse right Jacobian of SO(3).
"""

from __future__ import annotations

import gtsam
import numpy as np

from fgloc.base.geometry import so3


def rotation_residual(R_GL: np.ndarray, R_reference: np.ndarray) -> np.ndarray:
    """``log(R_reference^T R_GL)`` (rad, L coordinates)."""
    return so3.log(R_reference.T @ R_GL)


def rotation_jacobian(R_GL: np.ndarray, R_reference: np.ndarray) -> np.ndarray:
    """Jacobian (3x6) of :func:`rotation_residual` with respect to the pose increment."""
    return np.hstack([so3.right_jacobian_inverse(rotation_residual(R_GL, R_reference)), np.zeros((3, 3))])


def ahrs_residual_covariance(R_reference: np.ndarray, roll_pitch_sigma: float, heading_sigma: float) -> np.ndarray:
    """Residual covariance (L coordinates) of an AHRS whose errors are ``roll_pitch_sigma`` about the
    horizontal G axes and ``heading_sigma`` about G's vertical (rad)."""
    R_LG = R_reference.T
    return R_LG @ np.diag([roll_pitch_sigma**2, roll_pitch_sigma**2, heading_sigma**2]) @ R_LG.T


def ahrs_rotation_factor(pose_key: int, R_reference: np.ndarray, noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """A CustomFactor on ``X`` pulling ``R_GL`` toward the AHRS reference ``R_reference`` (R_GL)."""
    R_reference = np.asarray(R_reference, dtype=float).copy()

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        R_GL = values.atPose3(pose_key).rotation().matrix()
        residual = so3.log(R_reference.T @ R_GL)
        if H is not None:
            H[0] = np.hstack([so3.right_jacobian_inverse(residual), np.zeros((3, 3))])
        return residual

    return gtsam.CustomFactor(noise, [pose_key], error)
