"""The fixes' time-correlated errors, measured on the flight itself (no truth) and put into their covariance.

A fix's covariance can hold for each fix alone and still be wrong for the estimators: when
consecutive fixes share one error (on rendered video the rings' size errors last a few to 18
frames), a UKF or a smoother that takes them as independent counts that error many times, and its
parameters' sigmas shrink by the same factor. The variance of a mean of n correlated errors is
``sigma^2 / n * (1 + 2 sum_k rho_k)`` for large n: inflating each fix's covariance by that
*integrated correlation* ``1 + 2 sum_k rho_k`` makes n correlated fixes weigh what the
``n / (1 + 2 sum rho_k)`` independent ones they are worth weigh.

The fix errors are not known on a real flight, but their fast part is: each marker's fix, relative
to the UAV, against a local polynomial through its neighbours within ``window`` s (the pendulum
swings over seconds; a centred cubic follows it to well under a mm over 1 s). Those residuals,
normalized by the fix's own sigma along an axis, give the autocorrelation rho_k per lag of k
frames, per axis in the camera frame: along the line of sight (range: the rings' size errors move
a fix along it) and across it (lateral, the two axes pooled). The sum is cut at the first
non-positive rho_k (white errors then give 1 up to noise) and at half the window (the smooth track
absorbs what lasts longer, so longer correlations are not seen). The factor is floored at 1 (an
estimate below 1 is noise or the track's own negative correlation, not a more precise fix) and
capped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_FIT = 8  # neighbours a local fit needs (a cubic with margin)


@dataclass(frozen=True)
class CorrelationFactors:
    """The integrated correlation of the fix errors per axis: ``range`` along the line of sight,
    ``lateral`` across it (>= 1; 1 is independent fixes), the ``lags`` summed per axis, and the
    residuals the estimate used (``count``)."""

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


def smooth_residuals(t: np.ndarray, r: np.ndarray, window: float, degree: int = 3) -> np.ndarray:
    """Each sample of one marker's series ``r`` (N, 3) at times ``t`` (sorted) minus a local
    polynomial of ``degree`` fitted to its neighbours within ``window`` s (itself included); NaN
    where fewer than ``MIN_FIT`` neighbours. The fit is centred on each sample (its time as origin)
    for a well-conditioned system."""
    out = np.full_like(r, np.nan, dtype=float)
    lo = np.searchsorted(t, t - window, side="left")
    hi = np.searchsorted(t, t + window, side="right")
    for i in range(len(t)):
        if hi[i] - lo[i] < max(MIN_FIT, degree + 2):
            continue
        dt = (t[lo[i]:hi[i]] - t[i]) / window
        V = np.vander(dt, degree + 1, increasing=True)
        coef, *_ = np.linalg.lstsq(V, r[lo[i]:hi[i]], rcond=None)
        out[i] = r[i] - coef[0]
    return out


def _axes(position_C: np.ndarray) -> np.ndarray:
    """Per fix (N, 3, 3): rows the line of sight and two unit axes across it."""
    u = position_C / np.linalg.norm(position_C, axis=1, keepdims=True)
    helper = np.where(np.abs(u[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    a = np.cross(u, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(u, a)
    return np.stack([u, a, b], axis=1)


def correlation_factors(frame: np.ndarray, t: np.ndarray, marker: np.ndarray, relative_G: np.ndarray,
                        R_CG: np.ndarray, position_C: np.ndarray, covariance_C: np.ndarray, window: float,
                        frame_rate: float, cap: float) -> CorrelationFactors:
    """The integrated correlation per axis of a flight's fixes (module doc), from each fix's frame
    index, time, marker, position relative to the UAV in G (the smooth series), the camera
    rotation ``R_CG`` (to bring residuals into C), its position and covariance in C."""
    axes = _axes(position_C)
    z = np.full((len(t), 3), np.nan)
    for m in np.unique(marker):
        rows = np.flatnonzero(marker == m)
        rows = rows[np.argsort(t[rows], kind="stable")]
        res_G = smooth_residuals(t[rows], relative_G[rows], window)
        res_C = np.einsum("nij,nj->ni", R_CG[rows], res_G)
        along = np.einsum("nij,nj->ni", axes[rows], res_C)
        sigma = np.sqrt(np.einsum("nij,njk,nik->ni", axes[rows], covariance_C[rows], axes[rows]))
        z[rows] = along / sigma
    frames = frame - frame.min()
    markers = np.unique(marker)
    grid = np.full((3, len(markers), int(frames.max()) + 1 if len(frames) else 0), np.nan)
    for j, m in enumerate(markers):
        rows = marker == m
        grid[:, j, frames[rows]] = z[rows].T
    max_lag = max(int(0.5 * window * frame_rate), 1)
    f_range, k_range = integrated_correlation(grid[0], max_lag, cap)
    f_lateral, k_lateral = integrated_correlation(grid[1:].reshape(-1, grid.shape[2]), max_lag, cap)
    return CorrelationFactors(f_range, f_lateral, k_range, k_lateral, int(np.isfinite(z[:, 0]).sum()))


def inflate(position_C: np.ndarray, covariance_C: np.ndarray, factors: CorrelationFactors) -> np.ndarray:
    """Covariances (N, 3, 3) scaled by ``factors.range`` along each fix's line of sight and by
    ``factors.lateral`` across it: ``D C D`` with ``D = sqrt(f_r) u u^T + sqrt(f_l) (I - u u^T)``."""
    u = position_C / np.linalg.norm(position_C, axis=1, keepdims=True)
    P = u[:, :, None] * u[:, None, :]
    D = np.sqrt(factors.range) * P + np.sqrt(factors.lateral) * (np.eye(3) - P)
    out = D @ covariance_C @ D
    return 0.5 * (out + np.swapaxes(out, 1, 2))
