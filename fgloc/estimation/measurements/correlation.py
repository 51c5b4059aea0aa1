"""The fixes' time-correlated errors, measured on the flight itself (no truth) and put into their covariance.

A fix's covariance can hold for each fix alone and still be wrong for the estimators: when
consecutive fixes share one error (on rendered video the rings' size errors last a few to 18
frames), a UKF or a smoother that takes them as independent counts that error many times, and its
parameters' sigmas shrink by the same factor. The variance of a mean of n correlated errors is
``sigma^2 / n * (1 + 2 sum_k rho_k)`` for large n: inflating each fix's covariance by that
*integrated correlation* ``1 + 2 sum_k rho_k`` makes n correlated fixes weigh what the
``n / (1 + 2 sum rho_k)`` independent ones they are worth weigh.

The fix errors are not known on a real flight, but a part of them is, free of the motion: the
difference of a marker's two rings' centres in the same frame (both are the same point). Its
series, normalized by its own sigma along an axis, gives the autocorrelation rho_k per lag of k
frames, per axis in the camera frame: along the line of sight (range: the rings' size errors move
a fix along it) and across it (lateral, the two axes pooled), each marker's mean removed (a
constant offset is the edge offset's business, not a correlation). The sum is cut at the first
non-positive rho_k (white errors then give 1 up to noise) and at ``max_lag``. The factor is floored
at 1 (an estimate below 1 is noise, not a more precise fix) and capped. It assumes the error both
rings share is correlated as their difference is; a residual against a smooth track would see the
whole error but mixes in the track's own misfit (measured: ~10 across the line of sight on
conic-level fixes, which are independent), so it is not used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_PAIRS = 20  # two-ring frames an estimate needs


@dataclass(frozen=True)
class CorrelationFactors:
    """The integrated correlation of the fix errors per axis: ``range`` along the line of sight,
    ``lateral`` across it (>= 1; 1 is independent fixes), the ``lags`` summed per axis, and the
    two-ring frames the estimate used (``count``)."""

    range: float
    lateral: float
    range_lags: int
    lateral_lags: int
    count: int


INDEPENDENT = CorrelationFactors(1.0, 1.0, 0, 0, 0)
"""No correlation: the fixes as stated (the option off, or too few fixes to estimate it)."""


def integrated_correlation(series: np.ndarray, max_lag: int, cap: float = np.inf) -> tuple[float, int]:
    """``1 + 2 sum_k rho_k`` of a series sampled at consecutive steps (NaN where missing; rows are
    independent series, e.g. one per marker, pooled), summed for k = 1 .. until the first
    rho_k <= 0 or ``max_lag``; floored at 1 and capped at ``cap``. Returns the factor and the lags
    summed. rho_k is the mean product of the pairs k apart over the mean square (a zero-mean
    residual: no mean is removed, which would bias a short series' rho down)."""
    x = np.atleast_2d(np.asarray(series, float))
    valid = np.isfinite(x)
    z = np.where(valid, x, 0.0)
    power = float(np.sum(z * z)) / max(int(valid.sum()), 1)
    if power <= 0.0 or not np.isfinite(power):
        return 1.0, 0
    total, used = 0.0, 0
    for k in range(1, min(max_lag, x.shape[1] - 1) + 1):
        pairs = valid[:, k:] & valid[:, :-k]
        n = int(pairs.sum())
        if n < 2:
            break
        rho = float(np.sum((z[:, k:] * z[:, :-k])[pairs])) / n / power
        if rho <= 0.0:
            break
        total += rho
        used = k
    return float(np.clip(1.0 + 2.0 * total, 1.0, cap)), used


def _sight_axes(position_C: np.ndarray) -> np.ndarray:
    """Per fix (N, 3, 3): rows the line of sight and two unit axes across it."""
    u = position_C / np.linalg.norm(position_C, axis=1, keepdims=True)
    helper = np.where(np.abs(u[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    a = np.cross(u, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(u, a)
    return np.stack([u, a, b], axis=1)


def correlation_factors(frame: np.ndarray, marker: np.ndarray, difference_C: np.ndarray, covariance_C: np.ndarray,
                        position_C: np.ndarray, max_lag: int, cap: float) -> CorrelationFactors:
    """The integrated correlation per axis of a flight's fix errors (module doc), from the frames
    where a marker's two rings were both seen: frame index, marker, the rings' centre difference
    (N, 3) and its covariance (N, 3, 3) in C, and the fix position (N, 3; for the line of sight)."""
    if len(frame) == 0:
        return INDEPENDENT
    axes = _sight_axes(position_C)
    z = np.einsum("nij,nj->ni", axes, difference_C) / np.sqrt(np.einsum("nij,njk,nik->ni", axes, covariance_C, axes))
    frames = frame - frame.min()
    markers = np.unique(marker)
    grid = np.full((3, len(markers), int(frames.max()) + 1), np.nan)
    for j, m in enumerate(markers):
        rows = marker == m
        grid[:, j, frames[rows]] = (z[rows] - z[rows].mean(axis=0)).T
    f_range, k_range = integrated_correlation(grid[0], max_lag, cap)
    f_lateral, k_lateral = integrated_correlation(grid[1:].reshape(-1, grid.shape[2]), max_lag, cap)
    return CorrelationFactors(f_range, f_lateral, k_range, k_lateral, len(frame))


def inflate(position_C: np.ndarray, covariance_C: np.ndarray, factors: CorrelationFactors) -> np.ndarray:
    """Covariances (N, 3, 3) scaled by ``factors.range`` along each fix's line of sight and by
    ``factors.lateral`` across it: ``D C D`` with ``D = sqrt(f_r) u u^T + sqrt(f_l) (I - u u^T)``."""
    u = position_C / np.linalg.norm(position_C, axis=1, keepdims=True)
    P = u[:, :, None] * u[:, None, :]
    D = np.sqrt(factors.range) * P + np.sqrt(factors.lateral) * (np.eye(3) - P)
    out = D @ covariance_C @ D
    return 0.5 * (out + np.swapaxes(out, 1, 2))
