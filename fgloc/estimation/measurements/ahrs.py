"""The bird's AHRS rotation ``R_GL``: one sample per ``ahrs_interval`` (its errors are slow drifts,
so neighbouring samples are not independent; each used sample's variance is inflated for the
correlation over the interval).

* UKF: :func:`ukf_ahrs`, ``log(R_ref^T R_GL)`` about zero.
* Graph: :func:`graph_factors`, the CustomFactor :func:`factors.rotation.ahrs_rotation_factor` on
  the keyframes of the AHRS schedule. No vectorized form: the default batch solver has gtsam
  linearize it with the built-in factors (one factor per second, cheap).
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.common import gaussian
from factors.rotation import ahrs_residual_covariance, ahrs_rotation_factor
from fgloc.base.geometry import so3
from fgloc.estimation.measurements.kinds import MeasurementKind

KIND = MeasurementKind.AHRS


def ukf_ahrs(R_GL: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """Paper's ``y_R = log(R_ref^T R_GL)`` over sigma-point rotations (S, 3, 3): (S, 3)."""
    return so3.log(R_ref.T[None] @ R_GL)


def graph_factors(graph, k: int) -> list[gtsam.NonlinearFactor]:
    """The AHRS factor of keyframe k when it is on the graph's AHRS schedule."""
    if k not in graph.ahrs_keyframes:
        return []
    kf = graph.keyframes[k]
    covariance = ahrs_residual_covariance(kf.R_ahrs, *graph.ahrs_sigmas(graph.ahrs_keyframes[k]))
    return [ahrs_rotation_factor(graph.keys.pose(k), kf.R_ahrs, gaussian(covariance))]
