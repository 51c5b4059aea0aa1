"""Rope-length constraint (docs/design.md virtual measurement ``y_l = |p_L - p_A| - l = 0``).

``p_A = p_B + R_GB p_BA`` is the rope's attach point in G from the UAV's solution (data); its true
value is ``p_A - e`` with ``e`` the UAV's position error (an optional Point3 state). States: the bird
pose ``X``, the rope length ``l`` (a double) and, optionally, ``e``. The residual is a soft equality whose sigma
absorbs the rope's sag and stretch and the UAV's position error.
"""

from __future__ import annotations

import gtsam
import numpy as np


def rope_residual(p_L: np.ndarray, length: float, p_A: np.ndarray) -> float:
    """``|p_L - p_A| - l`` (m)."""
    return float(np.linalg.norm(p_L - p_A) - length)


def rope_jacobians(R_GL: np.ndarray, p_L: np.ndarray, p_A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of :func:`rope_residual` with respect to the pose (1x6) and ``l`` (1x1)."""
    direction = (p_L - p_A) / max(np.linalg.norm(p_L - p_A), 1e-9)
    return np.hstack([np.zeros(3), direction @ R_GL]).reshape(1, 6), -np.ones((1, 1))


def rope_length_factor(
    pose_key: int, length_key: int, p_A: np.ndarray, noise: gtsam.noiseModel.Base, gnss_key: int | None = None
) -> gtsam.CustomFactor:
    """A CustomFactor on ``(X, l)`` (or ``(X, l, e)`` with ``gnss_key``) tying the bird's distance from
    the attach point ``p_A - e`` (G, m) to the rope length."""
    p_A = np.asarray(p_A, dtype=float).copy()

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        pose = values.atPose3(pose_key)
        p_L = np.asarray(pose.translation())
        length = values.atDouble(length_key)
        attach = p_A if gnss_key is None else p_A - values.atPoint3(gnss_key)
        if H is not None:
            H[0], H[1] = rope_jacobians(pose.rotation().matrix(), p_L, attach)
            if gnss_key is not None:
                H[2] = H[0][:, 3:] @ pose.rotation().matrix().T  # d r / d e = u^T (u = unit p_L - p_A)
        return np.array([rope_residual(p_L, length, attach)])

    keys = [pose_key, length_key] if gnss_key is None else [pose_key, length_key, gnss_key]
    return gtsam.CustomFactor(noise, keys, error)
