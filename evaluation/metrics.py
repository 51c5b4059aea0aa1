"""Accuracy and consistency metrics over any pair of trajectories (estimate vs truth).

Plain functions over :class:`fgloc.base.flight.Trajectory`; shared by the filter and smoother reports.
The truth is interpolated to the estimate's times (positions, velocities and named columns
linearly, rotations by slerp); estimate samples outside the truth's time span are dropped.
Errors are ``estimate - truth`` in the local-level frame G (East, North, Up). Every function states
its units; the paper's table uses :func:`mean_absolute_error` (ME) and :func:`error_std` (SD).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from fgloc.base.flight import POSITION_COLUMNS, Trajectory
from fgloc.base.geometry.so3 import wxyz_to_xyzw

AXES = ("east", "north", "up")


@dataclass(frozen=True)
class AlignedErrors:
    """Estimate minus truth at the estimate's times (within the truth's span).

    ``t`` (N,) s; ``position`` (N, 3) m (E, N, U); ``rotation`` (N, 3) rad, the rotation vector of
    ``R_truth^T R_estimate`` (in the estimate's body frame); ``velocity`` (N, 3) m/s or None;
    ``columns`` per named column (units of the column); ``mask`` (len(estimate),) the estimate
    samples used."""

    t: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray | None
    columns: dict[str, np.ndarray]
    mask: np.ndarray


def align(estimate: Trajectory, truth: Trajectory) -> AlignedErrors:
    """Errors of ``estimate`` against ``truth`` interpolated to the estimate's times (see module)."""
    mask = (estimate.t >= truth.t[0]) & (estimate.t <= truth.t[-1])
    if not mask.any():
        raise ValueError("estimate and truth do not overlap in time")
    t = estimate.t[mask]
    reference = truth.at(t)
    R_est = Rotation.from_quat(wxyz_to_xyzw(estimate.quaternion[mask]))
    R_true = Rotation.from_quat(wxyz_to_xyzw(reference.quaternion))
    rotation = (R_true.inv() * R_est).as_rotvec()
    velocity = None
    if estimate.velocity is not None and reference.velocity is not None:
        velocity = estimate.velocity[mask] - reference.velocity
    columns = {
        name: values[mask] - reference.columns[name]
        for name, values in estimate.columns.items()
        if name in reference.columns
    }
    return AlignedErrors(t, estimate.position[mask] - reference.position, rotation, velocity, columns, mask)


def _errors(estimate: Trajectory, truth: Trajectory, t_min: float | None) -> AlignedErrors:
    errors = align(estimate, truth)
    if t_min is None:
        return errors
    keep = errors.t >= t_min
    if not keep.any():
        raise ValueError(f"no estimate samples after t = {t_min}")
    mask = errors.mask.copy()
    mask[np.flatnonzero(mask)[~keep]] = False
    return AlignedErrors(
        errors.t[keep], errors.position[keep], errors.rotation[keep],
        None if errors.velocity is None else errors.velocity[keep],
        {k: v[keep] for k, v in errors.columns.items()}, mask,
    )


def mean_absolute_error(estimate: Trajectory, truth: Trajectory, t_min: float | None = None) -> np.ndarray:
    """Paper's ME: mean over time of ``|error|`` per axis (East, North, Up), metres, shape (3,).
    Samples before ``t_min`` (s) are ignored when given."""
    return np.mean(np.abs(_errors(estimate, truth, t_min).position), axis=0)


def error_std(estimate: Trajectory, truth: Trajectory, t_min: float | None = None) -> np.ndarray:
    """Paper's SD: standard deviation over time (population, ddof=0) of the signed error per axis
    (East, North, Up), metres, shape (3,)."""
    return np.std(_errors(estimate, truth, t_min).position, axis=0)


def mean_error(estimate: Trajectory, truth: Trajectory, t_min: float | None = None) -> np.ndarray:
    """Mean signed error (bias) per axis (East, North, Up), metres, shape (3,)."""
    return np.mean(_errors(estimate, truth, t_min).position, axis=0)


def rmse(estimate: Trajectory, truth: Trajectory, t_min: float | None = None) -> np.ndarray:
    """Root-mean-square error per axis (East, North, Up), metres, shape (3,)."""
    return np.sqrt(np.mean(_errors(estimate, truth, t_min).position ** 2, axis=0))


def rmse_3d(estimate: Trajectory, truth: Trajectory, t_min: float | None = None) -> float:
    """Root-mean-square of the 3D position error norm, metres."""
    return float(np.sqrt(np.mean(np.sum(_errors(estimate, truth, t_min).position ** 2, axis=1))))


def error_3d(estimate: Trajectory, truth: Trajectory, t_min: float | None = None) -> np.ndarray:
    """3D position error norm at each aligned estimate time, metres, shape (N,)."""
    return np.linalg.norm(_errors(estimate, truth, t_min).position, axis=1)


def rotation_error_deg(estimate: Trajectory, truth: Trajectory, t_min: float | None = None) -> np.ndarray:
    """Angle of ``R_truth^T R_estimate`` at each aligned time, degrees, shape (N,)."""
    return np.degrees(np.linalg.norm(_errors(estimate, truth, t_min).rotation, axis=1))


def nees(errors: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """Normalized estimation error squared ``e^T P^-1 e`` for (N, k) errors and (N, k, k)
    covariances (same units squared); dimensionless, shape (N,). Chi-square(k) if consistent."""
    errors = np.asarray(errors, dtype=float)
    return np.einsum("ni,ni->n", errors, np.linalg.solve(covariances, errors[..., None])[..., 0])


def position_nees(estimate: Trajectory, truth: Trajectory, t_min: float | None = None,
                  covariances: np.ndarray | None = None) -> np.ndarray:
    """3-dof position NEES at each aligned time (dimensionless). Uses ``covariances`` (full (M,3,3)
    position covariances, m^2, one per estimate sample) when given, else the diagonal from the
    estimate's ``std_east/std_north/std_up`` columns (the file format has no cross terms)."""
    errors = _errors(estimate, truth, t_min)
    if covariances is not None:
        P = np.asarray(covariances)[errors.mask]
    else:
        missing = [c for c in POSITION_COLUMNS if c not in estimate.std]
        if missing:
            raise ValueError(f"estimate has no std columns for {missing}")
        sigma = np.column_stack([estimate.std[c][errors.mask] for c in POSITION_COLUMNS])
        P = np.einsum("ni,ij->nij", sigma ** 2, np.eye(3))
    return nees(errors.position, P)


def effective_sample_size(series: np.ndarray) -> float:
    """Number of effectively independent samples of a time series (dimensionless): ``N / tau`` with
    the integrated autocorrelation time ``tau = 1 + 2 sum_k rho_k`` summed over lags until the
    autocorrelation first drops below zero (Geyer's initial-positive-sequence idea, simplified)."""
    x = np.asarray(series, dtype=float)
    x = x[np.isfinite(x)]
    n = len(x)
    if n < 3:
        return float(n)
    x = x - x.mean()
    variance = float(x @ x)
    if variance <= 0.0:
        return float(n)
    spectrum = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(spectrum * np.conj(spectrum))[:n] / variance
    negative = np.flatnonzero(acf[1:] < 0.0)
    cutoff = int(negative[0]) + 1 if len(negative) else n
    tau = max(1.0, 1.0 + 2.0 * float(np.sum(acf[1:cutoff])))
    return float(n / tau)


def nees_band(dof: int, samples: float, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided chi-square band of the average of ``samples`` independent NEES values with ``dof``
    degrees of freedom (dimensionless): ``chi2.ppf((1 -/+ c)/2, samples * dof) / samples``."""
    total = max(samples, 1e-9) * dof
    lower = chi2.ppf(0.5 * (1.0 - confidence), total) / max(samples, 1e-9)
    upper = chi2.ppf(0.5 * (1.0 + confidence), total) / max(samples, 1e-9)
    return float(lower), float(upper)


def column_errors(estimate: Trajectory, truth: Trajectory, names: list[str] | None = None,
                  t_min: float | None = None) -> dict[str, np.ndarray]:
    """Signed errors of named columns (units of each column) at the aligned times; all columns
    present in both when ``names`` is None."""
    errors = _errors(estimate, truth, t_min)
    names = list(errors.columns) if names is None else names
    return {name: errors.columns[name] for name in names if name in errors.columns}


def final_column_errors(estimate: Trajectory, truth: Trajectory, names: list[str] | None = None) -> dict[str, float]:
    """Signed error of each named column at the last aligned estimate time (units of the column)."""
    return {name: float(values[-1]) for name, values in column_errors(estimate, truth, names).items()}


def max_abs_column_errors(estimate: Trajectory, truth: Trajectory, names: list[str] | None = None,
                          t_min: float | None = None) -> dict[str, float]:
    """Largest ``|error|`` of each named column over the aligned times after ``t_min`` (units of the
    column)."""
    return {name: float(np.max(np.abs(values))) for name, values in column_errors(estimate, truth, names, t_min).items()}


def outages(times: np.ndarray, max_gap: float, start: float | None = None, end: float | None = None) -> list[tuple[float, float]]:
    """Intervals (s) longer than ``max_gap`` (s) with no sample in ``times`` (e.g. vision
    measurement times), including before the first and after the last sample when ``start``/``end``
    are given."""
    times = np.sort(np.asarray(times, dtype=float))
    edges = []
    if start is not None:
        edges.append(start)
    edges.extend(times.tolist())
    if end is not None:
        edges.append(end)
    edges = np.asarray(edges)
    gaps = np.flatnonzero(np.diff(edges) > max_gap)
    return [(float(edges[k]), float(edges[k + 1])) for k in gaps]
