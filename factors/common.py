"""Small helpers shared by the factor modules: state access, noise models, robust kernels.

Tangent convention of gtsam's ``Pose3`` (used for the bird state ``(R_GL, p_L)``): a perturbation
``xi = (omega, nu)`` acts as ``R_GL <- R_GL exp(omega)``, ``p_L <- p_L + R_GL nu`` to first order, so
Jacobians with respect to a pose are ``[d/d omega, d/d nu]`` with ``d p_L / d nu = R_GL``.
"""

from __future__ import annotations

from enum import Enum

import gtsam
import numpy as np


class RobustKernel(str, Enum):
    """Robust loss applied to a measurement factor's whitened residual."""

    NONE = "none"
    HUBER = "huber"
    CAUCHY = "cauchy"


def pose_parts(values: gtsam.Values, key: int) -> tuple[np.ndarray, np.ndarray]:
    """``(R_GL, p_L)`` of the Pose3 stored under ``key``."""
    pose = values.atPose3(key)
    return pose.rotation().matrix(), np.asarray(pose.translation(), dtype=float)


def gaussian(covariance: np.ndarray) -> gtsam.noiseModel.Base:
    """A Gaussian noise model of a full covariance (diagonal models when it is diagonal)."""
    covariance = np.atleast_2d(np.asarray(covariance, dtype=float))
    off_diagonal = covariance - np.diag(np.diag(covariance))
    if not off_diagonal.any():
        return gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(np.diag(covariance)))
    return gtsam.noiseModel.Gaussian.Covariance(0.5 * (covariance + covariance.T))


def sigmas(values: np.ndarray | list[float] | float, dimension: int | None = None) -> gtsam.noiseModel.Base:
    """A diagonal noise model from one-sigma values (a scalar is repeated ``dimension`` times)."""
    values = np.atleast_1d(np.asarray(values, dtype=float))
    if dimension is not None and values.size == 1:
        values = np.full(dimension, float(values[0]))
    return gtsam.noiseModel.Diagonal.Sigmas(values)


def robust(model: gtsam.noiseModel.Base, kernel: RobustKernel | str, threshold: float) -> gtsam.noiseModel.Base:
    """Wrap ``model`` in a Huber or Cauchy M-estimator with ``threshold`` in whitened units
    (sigmas); ``RobustKernel.NONE`` returns ``model`` unchanged."""
    kernel = RobustKernel(kernel)
    if kernel is RobustKernel.NONE:
        return model
    if kernel is RobustKernel.HUBER:
        estimator = gtsam.noiseModel.mEstimator.Huber.Create(threshold)
    else:
        estimator = gtsam.noiseModel.mEstimator.Cauchy.Create(threshold)
    return gtsam.noiseModel.Robust.Create(estimator, model)
