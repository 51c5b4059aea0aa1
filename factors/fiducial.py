"""Fiducial-position factor: the camera-frame position of a marker centre (docs/design.md ``y_p``).

``y_p = R_CG (p_L + R_GL t_LF - p_C) + dt``, with the camera pose ``(R_CG, p_C)`` taken from the UAV's
GNSS/INS solution and the extrinsics (data, not states; ``R_CG (x - p_C) = R_CG (x - p_B) + t_CB``).
States: the bird pose ``X = (R_GL, p_L)`` at a keyframe, its velocity ``V``, the marker offset
``t_LF`` (Point3), the camera-frame misalignment ``dt`` (Point3), the residual camera time offset
``tau`` (double, s) and the UAV's position error ``e`` (Point3, G). The exposure geometry (rolling-shutter delay, camera motion, carrying the bird
to the exposure time) is :mod:`factors.exposure`. Residual = predicted - measured (3-vector, m).
With a seventh key, the marker's apparent-radius scale ``s`` (double): the prediction is
``(1 + s) y_p``, as a ring that looks ``s`` too small puts the fix ``s`` too far along its line of sight.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.exposure import Exposure, marker_view


def fiducial_position_factor(
    keys: tuple[int, ...],
    measured_C: np.ndarray,
    exposure: Exposure,
    noise: gtsam.noiseModel.Base,
) -> gtsam.CustomFactor:
    """A CustomFactor on ``keys = (X, V, t_LF, dt, tau, e[, s])`` for one measured marker centre
    ``measured_C`` (camera frame, m) at ``exposure``; ``noise`` is its 3-D noise model; ``s`` the
    marker's radius scale (module docstring)."""
    measured = np.array(measured_C, dtype=float)
    exposure = exposure.normalized()
    pose_key, velocity_key, marker_key, offset_key, tau_key, gnss_key = keys[:6]
    scale_key = keys[6] if len(keys) > 6 else None

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        pose = values.atPose3(pose_key)
        view = marker_view(
            exposure, pose.rotation().matrix(), np.asarray(pose.translation()), values.atVector(velocity_key),
            values.atPoint3(marker_key), values.atPoint3(offset_key), values.atDouble(tau_key), values.atPoint3(gnss_key),
        )
        if scale_key is None:
            if H is not None:
                H[0], H[1], H[2], H[3], H[4], H[5] = view.c_pose, view.c_velocity, view.c_marker, view.c_offset, view.c_tau, view.c_gnss
            return view.c - measured
        grow = 1.0 + values.atDouble(scale_key)
        if H is not None:
            H[0], H[1], H[2], H[3], H[4], H[5] = (grow * view.c_pose, grow * view.c_velocity, grow * view.c_marker,
                                                  grow * view.c_offset, grow * view.c_tau, grow * view.c_gnss)
            H[6] = view.c.reshape(3, 1)
        return grow * view.c - measured

    return gtsam.CustomFactor(noise, list(keys), error)
