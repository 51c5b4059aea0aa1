"""Fiducial-position factor: the camera-frame position of a marker centre (DESIGN.md ``y_p``).

``y_p = R_CG (p_L + R_GL t_LF - p_C) + dt``, with the camera pose ``(R_CG, p_C)`` taken from the UAV's
GNSS/INS solution and the extrinsics (data, not states; ``R_CG (x - p_C) = R_CG (x - p_B) + t_CB``).
States: the bird pose ``X = (R_GL, p_L)``, the marker offset ``t_LF`` (Point3) and the camera-frame
misalignment ``dt`` (Point3). Residual = predicted - measured (3-vector, metres).
"""

from __future__ import annotations

import gtsam
import numpy as np

from fgloc.geometry.so3 import hat


def predict_fiducial(
    R_GL: np.ndarray, p_L: np.ndarray, t_LF: np.ndarray, dt: np.ndarray, R_CG: np.ndarray, p_C: np.ndarray
) -> np.ndarray:
    """Predicted camera-frame position of a marker centre (m)."""
    return R_CG @ (p_L + R_GL @ t_LF - p_C) + dt


def fiducial_jacobians(R_GL: np.ndarray, t_LF: np.ndarray, R_CG: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Jacobians of :func:`predict_fiducial` with respect to the pose (3x6), ``t_LF`` and ``dt`` (3x3)."""
    A = R_CG @ R_GL
    return np.hstack([-A @ hat(t_LF), A]), A, np.eye(3)


def fiducial_position_factor(
    pose_key: int,
    marker_key: int,
    offset_key: int,
    measured_C: np.ndarray,
    R_CG: np.ndarray,
    p_C: np.ndarray,
    noise: gtsam.noiseModel.Base,
) -> gtsam.CustomFactor:
    """A CustomFactor on ``(X, t_LF, dt)`` for one measured marker centre ``measured_C`` (camera
    frame, m) seen from the camera pose ``(R_CG, p_C)``; ``noise`` is its 3-D noise model."""
    measured = np.asarray(measured_C, dtype=float).copy()
    R_CG = np.asarray(R_CG, dtype=float).copy()
    p_C = np.asarray(p_C, dtype=float).copy()

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        pose = values.atPose3(pose_key)
        R_GL = pose.rotation().matrix()
        t_LF = values.atPoint3(marker_key)
        dt = values.atPoint3(offset_key)
        residual = R_CG @ (pose.translation() + R_GL @ t_LF - p_C) + dt - measured
        if H is not None:
            H[0], H[1], H[2] = fiducial_jacobians(R_GL, t_LF, R_CG)
        return residual

    return gtsam.CustomFactor(noise, [pose_key, marker_key, offset_key], error)
