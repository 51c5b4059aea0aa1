"""Random-walk (between) factors for the slowly varying parameters ``l``, ``dt`` and ``t_LF``.

These are gtsam's built-in BetweenFactors (C++, no Python callback): a random walk with density
``q`` (unit/sqrt(s)) over ``dt_s`` seconds has the increment sigma ``q sqrt(dt_s)``.
"""

from __future__ import annotations

import gtsam
import numpy as np


def walk_sigma(density: float, interval: float, floor: float = 1e-9) -> float:
    """One-sigma increment (unit) of a random walk of ``density`` (unit/sqrt(s)) over ``interval`` (s);
    ``floor`` keeps a zero density from making the factor singular."""
    return max(float(density) * np.sqrt(max(float(interval), 0.0)), floor)


def scalar_walk_factor(key0: int, key1: int, sigma: float) -> gtsam.BetweenFactorDouble:
    """``l_1 - l_0 ~ N(0, sigma^2)`` on two double states."""
    return gtsam.BetweenFactorDouble(key0, key1, 0.0, gtsam.noiseModel.Isotropic.Sigma(1, sigma))


def point_walk_factor(key0: int, key1: int, sigma: float) -> gtsam.BetweenFactorPoint3:
    """``x_1 - x_0 ~ N(0, sigma^2 I)`` on two Point3 states."""
    return gtsam.BetweenFactorPoint3(key0, key1, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, sigma))
