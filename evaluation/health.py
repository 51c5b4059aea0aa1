"""Whether a run went well, without a truth: the consistency of each measurement type with the
sigmas the estimators gave it, and the bird's motion as the estimates tell it.

* **Normalized innovations** per measurement type. For the UKF, each update's normalized
  innovation squared (NIS, chi-square with the block's dimension when the filter's model holds);
  for the smoothers, the whitened post-fit residuals per factor type (somewhat below chi-square,
  as the solution absorbs part of the noise); for the fixes themselves, the disagreement of a
  marker's two rings normalized by the covariances the fixes carry (chi-square(3)), which sees the
  fix covariance alone but not an error both rings share; and the UKF's ``fix_difference`` row, the
  two markers' fix innovations differenced in each frame
  (:mod:`fgloc.estimation.ukf.fix_check`), which cancels the UAV's pose error that dominates each
  fix's own ``fiducial`` NIS (that row reads ~0.1-0.2 whatever the fix covariance). Each is summarized by the ratio of its
  median to the chi-square median: far above 1 the stated sigmas are too small
  (:attr:`Verdict.OVERCONFIDENT`), far below they are larger than the data show
  (:attr:`Verdict.CONSERVATIVE`).
* **Gating** counts over time, **swing angle** of the rope from the vertical and the
  **differences** between estimators.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.stats import chi2

from fgloc.base.flight import Trajectory

OVERCONFIDENT_RATIO = 2.0  # median statistic over its chi-square median above which sigmas are too small
CONSERVATIVE_RATIO = 0.5  # ... below which they are larger than the data show
RING_AGREEMENT = "fiducial rings"  # the fixes' own two-ring consistency, a measurement type of its own here


class Verdict(str, Enum):
    """How a measurement type's statistics compare with their chi-square distribution."""

    CONSISTENT = "consistent"
    CONSERVATIVE = "conservative"
    OVERCONFIDENT = "overconfident"


class Statistic(str, Enum):
    """What a row of the innovation table measures."""

    NIS = "innovation (NIS)"
    POST_FIT = "post-fit residual"
    RING_AGREEMENT = "ring disagreement"


@dataclass(frozen=True)
class Consistency:
    """One measurement type of one estimator: ``count`` values of a chi-square(``dof``) statistic,
    its median over the chi-square median (``median_ratio``), its mean over ``dof``, the share above
    the chi-square 95 % quantile (5 % expected), how many were gated and the verdict."""

    method: str
    kind: str
    statistic: Statistic
    count: int
    dof: int
    median_ratio: float
    mean_ratio: float
    above_95: float
    gated: int
    verdict: Verdict


def verdict_of(median_ratio: float) -> Verdict:
    """The verdict of a median ratio (module docstring)."""
    if median_ratio > OVERCONFIDENT_RATIO:
        return Verdict.OVERCONFIDENT
    if median_ratio < CONSERVATIVE_RATIO:
        return Verdict.CONSERVATIVE
    return Verdict.CONSISTENT


def consistency(method: str, kind: str, statistic: Statistic, values: np.ndarray, dof: int, gated: int = 0) -> Consistency:
    """Summarize chi-square(``dof``) statistics ``values`` (non-finite values are left out)."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    ratio = float(np.median(values) / chi2.ppf(0.5, dof)) if len(values) else float("nan")
    return Consistency(method, kind, statistic, len(values), dof, ratio, float(np.mean(values) / dof) if len(values) else float("nan"),
                       float(np.mean(values > chi2.ppf(0.95, dof))) if len(values) else float("nan"), gated,
                       verdict_of(ratio) if len(values) else Verdict.CONSISTENT)


@dataclass
class InnovationSeries:
    """A filter's per-block update records: time (s), measurement kind, NIS, dimension and whether
    it was used (False: gated)."""

    t: np.ndarray
    kind: np.ndarray
    nis: np.ndarray
    dof: np.ndarray
    accepted: np.ndarray

    @staticmethod
    def from_records(records: list[tuple]) -> "InnovationSeries":
        """From :attr:`fgloc.estimation.ukf.FilterResult.updates` ``(t, kind, nis, accepted, dof)``."""
        return InnovationSeries(
            np.array([r[0] for r in records], float), np.array([r[1] for r in records], dtype=object),
            np.array([r[2] for r in records], float), np.array([r[4] for r in records], int), np.array([r[3] for r in records], bool),
        )

    def kinds(self) -> list[str]:
        return list(dict.fromkeys(self.kind.tolist()))

    def table(self) -> dict[str, np.ndarray]:
        return {"t": self.t, "kind": self.kind, "nis": self.nis, "dof": self.dof, "accepted": self.accepted.astype(int)}

    @staticmethod
    def from_table(table) -> "InnovationSeries":
        return InnovationSeries(np.asarray(table["t"], float), np.asarray(table["kind"], dtype=object), np.asarray(table["nis"], float),
                                np.asarray(table["dof"], int), np.asarray(table["accepted"]).astype(bool))


@dataclass
class FixConsistency:
    """The fixes' two-ring disagreement: time (s), marker id and the squared Mahalanobis distance
    of the rings' centres under the fix covariances (chi-square(3))."""

    t: np.ndarray
    marker: np.ndarray
    agreement: np.ndarray

    def table(self) -> dict[str, np.ndarray]:
        return {"t": self.t, "marker": self.marker, "agreement": self.agreement}

    @staticmethod
    def from_table(table) -> "FixConsistency":
        return FixConsistency(np.asarray(table["t"], float), np.asarray(table["marker"], int), np.asarray(table["agreement"], float))


def innovation_rows(innovations: dict[str, InnovationSeries], residuals: dict[str, dict], fixes: FixConsistency | None) -> list[Consistency]:
    """The innovation table: each filter's NIS per kind, the fixes' ring disagreement, and each
    smoother's post-fit residual summary (``residuals``: method -> kind -> the
    ``normalized_residuals`` record a smoother writes: count, dof, mean, above_95)."""
    rows = []
    for method, series in innovations.items():
        for kind in series.kinds():
            mask = series.kind == kind
            dof = int(series.dof[mask][0])
            rows.append(consistency(method, kind, Statistic.NIS, series.nis[mask], dof, int(np.sum(~series.accepted[mask]))))
    if fixes is not None and np.isfinite(fixes.agreement).any():
        rows.append(consistency("fixes", RING_AGREEMENT, Statistic.RING_AGREEMENT, fixes.agreement, 3))
    for method, kinds in residuals.items():
        for kind, r in kinds.items():
            # Only the summary is kept: the mean stands in for the median (ratio to the dof).
            ratio = float(r["mean"]) * r["dof"] / chi2.ppf(0.5, r["dof"])
            rows.append(Consistency(method, kind, Statistic.POST_FIT, int(r["count"]), int(r["dof"]), ratio, float(r["mean"]),
                                    float(r["above_95"]), 0, verdict_of(ratio)))
    return rows


def gated_counts(series: InnovationSeries, bin_seconds: float, start: float, end: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Gated updates per kind in bins of ``bin_seconds`` from ``start`` to ``end``: the bin
    edges (B+1,) and per kind the counts (B,)."""
    edges = np.arange(start, end + bin_seconds, bin_seconds)
    return edges, {kind: np.histogram(series.t[(series.kind == kind) & ~series.accepted], edges)[0] for kind in series.kinds()}


def swing_angle(estimate: Trajectory, attach_t: np.ndarray, attach_position: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rope from the vertical at the estimate's times: between the bird minus
    the attach point (interpolated) and straight down."""
    attach = np.column_stack([np.interp(estimate.t, attach_t, attach_position[:, k]) for k in range(3)])
    rope = estimate.position - attach
    return np.arccos(np.clip(-rope[:, 2] / np.maximum(np.linalg.norm(rope, axis=1), 1e-12), -1.0, 1.0))


def difference(estimate: Trajectory, reference: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """``estimate - reference`` in position (m, E/N/U) at the estimate's times inside the
    reference's span (the reference interpolated linearly, as the metrics do): (t, difference)."""
    inside = (estimate.t >= reference.t[0]) & (estimate.t <= reference.t[-1])
    at = reference.at(estimate.t[inside])
    return estimate.t[inside], estimate.position[inside] - at.position
