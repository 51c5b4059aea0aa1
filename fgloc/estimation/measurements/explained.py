"""Does an estimate explain the camera? The share of vision fixes it cannot, judged the same way
for the UKF and the smoothers, after the run.

An estimate that has lost the camera (a mount calibrated the other way, a clock off by seconds)
still writes numbers with small sigmas: a filter gates the fixes, a robust smoother down-weights
them, and either reports a confident trajectory that follows the IMU and the rope. Each fix is
predicted from the estimate at its exposure time (the paper's measurement model with the
estimate's own lever arm and marker centres) and compared in the metric of the fix's covariance
plus the estimate's and the UAV's position uncertainty: beyond the ``probability`` chi-square
quantile it is unexplained. More than half unexplained is a failed run, whatever its sigmas say.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgloc.base.flight import Flight, Trajectory
from fgloc.estimation.measurements.arrays import chi_square_quantile
from fgloc.estimation.measurements.fixes import FiducialFix, camera_pose, fiducial_fixes, predict_fiducial

FAILED_SHARE = 0.5  # of the fixes unexplained, beyond which a run is marked failed


@dataclass(frozen=True)
class VisionConsistency:
    """``fixes`` compared, ``unexplained`` of them beyond the quantile, and their share."""

    fixes: int
    unexplained: int

    @property
    def share(self) -> float:
        return self.unexplained / self.fixes if self.fixes else 0.0

    @property
    def failed(self) -> bool:
        return self.share > FAILED_SHARE


@dataclass(frozen=True)
class FixTable:
    """What the judge reads of the fixes, as arrays: times, markers, centres in C (n, 3) and their
    covariances (n, 3, 3). An estimator hands these instead of its fix records (~1 kB each with
    their conics), so that the judge neither keeps the records nor makes the fixes again."""

    t: np.ndarray
    marker: np.ndarray
    position_C: np.ndarray
    covariance_C: np.ndarray

    @classmethod
    def of(cls, fixes: list[FiducialFix]) -> "FixTable":
        return cls(np.array([f.t for f in fixes], dtype=float), np.array([f.marker for f in fixes], dtype=int),
                   np.array([f.position_C for f in fixes], dtype=float).reshape(-1, 3),
                   np.array([f.covariance_C for f in fixes], dtype=float).reshape(-1, 3, 3))

    def __len__(self) -> int:
        return len(self.t)


def _column(estimate: Trajectory, name: str, default: float) -> np.ndarray:
    values = estimate.columns.get(name)
    return np.full(len(estimate.t), default) if values is None else values


def vision_consistency(flight: Flight, estimate: Trajectory, fixes: list[FiducialFix] | FixTable,
                       probability: float = 0.9999) -> VisionConsistency:
    """How many of ``fixes`` (records or their :class:`FixTable`) the ``estimate`` explains (see the
    module docstring)."""
    table = fixes if isinstance(fixes, FixTable) else FixTable.of(fixes)
    inside = (estimate.t[0] <= table.t) & (table.t <= estimate.t[-1])
    if not inside.any():
        return VisionConsistency(0, 0)
    config = flight.config
    t = table.t[inside]
    state = estimate.at(t)
    R_GB, p_B = flight.master.interpolate(t)
    R_CG, t_CB = camera_pose(config, R_GB)
    dt = np.column_stack([_column(state, f"dt_{axis}", 0.0) for axis in "xyz"])
    # Each fix's marker centre, from the estimate's own columns (nominal where it has none), marker by marker.
    marker = table.marker[inside]
    t_LF = np.full((len(t), 3), np.nan)
    for m in config.markers:
        chosen = marker == m.id
        for k, axis in enumerate("xyz"):
            t_LF[chosen, k] = _column(state, f"tf{m.id}_{axis}", float(m.t_LF[k]))[chosen]
    predicted = predict_fiducial(R_CG, t_CB, p_B, state.rotations(), state.position, t_LF, dt)
    residual = table.position_C[inside] - predicted
    position_var = np.column_stack([state.std.get(axis, np.zeros(len(t))) ** 2 for axis in ("east", "north", "up")])
    position_var = position_var + config.gnss.position_sigma**2
    S = table.covariance_C[inside] + np.einsum("nij,nj,nkj->nik", R_CG, position_var, R_CG)
    m2 = np.einsum("ni,ni->n", residual, np.linalg.solve(S, residual[..., None])[..., 0])
    return VisionConsistency(len(t), int(np.sum(m2 > chi_square_quantile(probability, 3))))


JUDGE_SPAN = 300.0  # s of flight whose fixes exist at once when a long flight is judged


def flight_vision_consistency(flight: Flight, estimate: Trajectory, options, span: float = JUDGE_SPAN) -> VisionConsistency:
    """:func:`vision_consistency` of the flight's own fixes (front end ``options``), made span by span
    of ``span`` s on a longer flight: the fixes of a 30-minute flight are ~100k records, more than an
    estimator's window holds. A fix near a span's end is screened against its marker's track on one
    side only, so the count of a long flight can differ from one made whole by a fix or two."""
    if flight.end - flight.start <= span:
        return vision_consistency(flight, estimate, fiducial_fixes(flight, options))
    fixes = unexplained = 0
    for start in np.arange(flight.start, flight.end, span):
        part = flight.between(start, min(start + span, flight.end))
        inside = [f for f in fiducial_fixes(part, options) if start <= f.t < start + span]
        result = vision_consistency(part, estimate, inside)
        fixes, unexplained = fixes + result.fixes, unexplained + result.unexplained
    return VisionConsistency(fixes, unexplained)
