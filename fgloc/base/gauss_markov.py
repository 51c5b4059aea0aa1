"""Statistics of first-order Gauss-Markov errors, as the estimators weigh correlated samples."""

from __future__ import annotations

import math


def correlated_sample_factor(interval: float, correlation_time: float) -> float:
    """Variance factor ``(1 + rho) / (1 - rho)``, ``rho = exp(-interval / correlation_time)``, for
    fusing samples of a first-order Gauss-Markov error as if they were white.

    The mean of ``N`` samples ``interval`` apart of a stationary Gauss-Markov error of variance
    ``s^2`` has variance ``s^2 (1 + rho) / (N (1 - rho))`` for large ``N``: samples fused as independent
    with their variance multiplied by this factor give an estimator the information the stream really
    carries over long spans (one sample still cannot be trusted beyond ``s``). 1 for white errors
    (``correlation_time`` <= 0) or samples far apart."""
    if correlation_time <= 0.0 or interval <= 0.0:
        return 1.0 if correlation_time <= 0.0 else float("inf")
    rho = math.exp(-interval / correlation_time)
    return (1.0 + rho) / (1.0 - rho)
