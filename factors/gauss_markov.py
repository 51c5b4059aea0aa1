"""First-order Gauss-Markov factors for slowly varying errors (the UAV's position error, a vector;
a marker's apparent-radius scale, a scalar).

``e_1 = phi e_0 + w``, ``phi = exp(-dt / tau)``, ``w ~ N(0, sigma^2 (1 - phi^2) I)``: the discrete form of
a stationary process with standard deviation ``sigma`` and correlation time ``tau`` (with the prior
``e_0 ~ N(0, sigma^2 I)`` it stays stationary). gtsam's BetweenFactor has no ``phi``, so this is a
small CustomFactor with the exact (constant) Jacobians ``[-phi I, I]``.
"""

from __future__ import annotations

import gtsam
import numpy as np


def gauss_markov_parameters(sigma: float, tau: float, interval: float) -> tuple[float, float]:
    """``(phi, sigma_w)`` of the discrete process over ``interval`` s."""
    phi = float(np.exp(-max(interval, 0.0) / max(tau, 1e-9)))
    return phi, max(float(sigma) * np.sqrt(max(1.0 - phi * phi, 0.0)), 1e-12)


def gauss_markov_factor(key0: int, key1: int, sigma: float, tau: float, interval: float) -> gtsam.CustomFactor:
    """A CustomFactor on two Point3 states: ``e_1 - phi e_0 ~ N(0, sigma_w^2 I)``."""
    phi, sigma_w = gauss_markov_parameters(sigma, tau, interval)
    J0, J1 = -phi * np.eye(3), np.eye(3)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        if H is not None:
            H[0], H[1] = J0, J1
        return values.atPoint3(key1) - phi * values.atPoint3(key0)

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, sigma_w), [key0, key1], error)


def scalar_gauss_markov_factor(key0: int, key1: int, sigma: float, tau: float, interval: float) -> gtsam.CustomFactor:
    """:func:`gauss_markov_factor` on two double states (a marker's radius scale): ``s_1 - phi s_0``."""
    phi, sigma_w = gauss_markov_parameters(sigma, tau, interval)
    J0, J1 = np.array([[-phi]]), np.array([[1.0]])

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        if H is not None:
            H[0], H[1] = J0, J1
        return np.array([values.atDouble(key1) - phi * values.atDouble(key0)])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, sigma_w), [key0, key1], error)
