"""Fiducial-position factor: the camera-frame position of a marker centre (DESIGN.md ``y_p``).

``y_p = R_CG (p_L + R_GL t_LF - p_C) + dt``, with the camera pose ``(R_CG, p_C)`` taken from the UAV's
GNSS/INS solution and the extrinsics (data, not states; ``R_CG (x - p_C) = R_CG (x - p_B) + t_CB``).
States: the bird pose ``X = (R_GL, p_L)`` at a keyframe, its velocity ``V``, the marker offset
``t_LF`` (Point3) and the camera-frame misalignment ``dt`` (Point3). Residual = predicted - measured
(3-vector, metres).

Exposure time: with a rolling shutter a marker is seen ``delay`` seconds after (or before) its
keyframe. The bird is carried to the exposure time, ``p_L + v delay`` and ``R_GL dR`` (``dR`` the
gyro's rotation over ``delay``, data), while the camera pose is the UAV's at the exposure time.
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


def fiducial_jacobians(
    R_GL: np.ndarray, t_LF: np.ndarray, R_CG: np.ndarray, delay: float = 0.0, dR: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Jacobians of the delayed prediction ``R_CG (p_L + v delay + R_GL dR t_LF - p_C) + dt`` with
    respect to the pose (3x6), the velocity, ``t_LF`` and ``dt`` (3x3 each)."""
    dR = np.eye(3) if dR is None else dR
    A = R_CG @ R_GL
    return np.hstack([-A @ hat(dR @ t_LF), A]), delay * R_CG, A @ dR, np.eye(3)


def fiducial_position_factor(
    pose_key: int,
    velocity_key: int,
    marker_key: int,
    offset_key: int,
    measured_C: np.ndarray,
    R_CG: np.ndarray,
    p_C: np.ndarray,
    noise: gtsam.noiseModel.Base,
    delay: float = 0.0,
    dR: np.ndarray | None = None,
) -> gtsam.CustomFactor:
    """A CustomFactor on ``(X, V, t_LF, dt)`` for one measured marker centre ``measured_C`` (camera
    frame, m) seen from the camera pose ``(R_CG, p_C)`` ``delay`` s after the keyframe (``dR`` the
    bird's rotation over the delay); ``noise`` is its 3-D noise model."""
    measured = np.asarray(measured_C, dtype=float).copy()
    R_CG = np.asarray(R_CG, dtype=float).copy()
    p_C = np.asarray(p_C, dtype=float).copy()
    dR = np.eye(3) if dR is None else np.asarray(dR, dtype=float).copy()
    delay = float(delay)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        pose = values.atPose3(pose_key)
        R_GL = pose.rotation().matrix()
        v = values.atVector(velocity_key)
        t_LF = values.atPoint3(marker_key)
        dt = values.atPoint3(offset_key)
        residual = R_CG @ (pose.translation() + delay * v + R_GL @ (dR @ t_LF) - p_C) + dt - measured
        if H is not None:
            H[0], H[1], H[2], H[3] = fiducial_jacobians(R_GL, t_LF, R_CG, delay, dR)
        return residual

    return gtsam.CustomFactor(noise, [pose_key, velocity_key, marker_key, offset_key], error)
