"""Accuracy summaries and tables (the paper's ME/SD table and the extended consistency table).

:func:`summarize` reduces an (estimate, truth) pair to an :class:`AccuracySummary`;
:func:`paper_table_markdown` prints the paper's Table (ME and SD per East/North/Up) for several
runs, :func:`summary_markdown` the extended one (RMSE, 3D error, NEES and its band, parameters).
Plain strings, so any report (CLI, README, HTML) can embed them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from evaluation import metrics
from fgloc.base.flight import Trajectory

PARAMETER_PREFIXES = ("rope_length", "dt_", "tf")


@dataclass(frozen=True)
class AccuracySummary:
    """Accuracy of one estimate against truth. Metres unless noted: ``me``/``sd``/``rmse``/``bias``
    per E/N/U (3,), ``rmse_3d``, ``mean_3d``, ``max_3d``; ``rotation_deg`` mean attitude error (deg);
    ``nees`` mean 3-dof position NEES, ``nees_samples`` effective sample size and ``nees_band`` its
    two-sided 95 % chi-square band (NaN when no covariance is available); ``final`` signed error of
    each estimated parameter column at the end, ``settled_max`` its largest |error| after
    ``settle_time`` s from the start; ``duration`` s of aligned samples."""

    me: np.ndarray
    sd: np.ndarray
    rmse: np.ndarray
    bias: np.ndarray
    rmse_3d: float
    mean_3d: float
    max_3d: float
    rotation_deg: float
    nees: float
    nees_samples: float
    nees_band: tuple[float, float]
    final: dict[str, float] = field(default_factory=dict)
    settled_max: dict[str, float] = field(default_factory=dict)
    settle_time: float = 30.0
    duration: float = 0.0

    @property
    def nees_consistent(self) -> bool:
        """True when the mean NEES lies inside its band."""
        return bool(self.nees_band[0] <= self.nees <= self.nees_band[1])

    def parameter_max(self, prefix: str, final: bool = False) -> float:
        """Largest |error| (m) over parameter columns starting with ``prefix`` (final or settled)."""
        values = [abs(v) for k, v in (self.final if final else self.settled_max).items() if k.startswith(prefix)]
        return float(max(values)) if values else float("nan")


def summarize(estimate: Trajectory, truth: Trajectory, position_covariance: np.ndarray | None = None,
              settle_time: float = 30.0, columns: list[str] | None = None) -> AccuracySummary:
    """:class:`AccuracySummary` of an estimate. ``position_covariance`` (N,3,3) m^2 per estimate
    sample gives the NEES (else the std columns do; NaN without either). ``columns``: parameter
    columns to score (default every rope/dt/tf column present in both)."""
    errors = metrics.align(estimate, truth)
    e3 = np.linalg.norm(errors.position, axis=1)
    try:
        nees_series = metrics.position_nees(estimate, truth, covariances=position_covariance)
        samples = metrics.effective_sample_size(nees_series)
        nees, band = float(np.mean(nees_series)), metrics.nees_band(3, samples)
    except ValueError:
        nees, samples, band = float("nan"), float("nan"), (float("nan"), float("nan"))
    if columns is None:
        columns = [c for c in errors.columns if c.startswith(PARAMETER_PREFIXES)]
    t_settle = float(estimate.t[0]) + settle_time
    settled = metrics.max_abs_column_errors(estimate, truth, columns, t_min=t_settle) if errors.t[-1] > t_settle else {}
    return AccuracySummary(
        me=metrics.mean_absolute_error(estimate, truth), sd=metrics.error_std(estimate, truth),
        rmse=metrics.rmse(estimate, truth), bias=metrics.mean_error(estimate, truth),
        rmse_3d=metrics.rmse_3d(estimate, truth), mean_3d=float(np.mean(e3)), max_3d=float(np.max(e3)),
        rotation_deg=float(np.mean(metrics.rotation_error_deg(estimate, truth))),
        nees=nees, nees_samples=samples, nees_band=band,
        final=metrics.final_column_errors(estimate, truth, columns), settled_max=settled,
        settle_time=settle_time, duration=float(errors.t[-1] - errors.t[0]),
    )


def paper_table_markdown(rows: dict[str, AccuracySummary]) -> str:
    """The paper's table: ME and SD (m) per East/North/Up, one pair of lines per run."""
    lines = ["| Run | | East (m) | North (m) | Up (m) |", "|---|---|---:|---:|---:|"]
    for name, s in rows.items():
        lines.append(f"| {name} | ME | {s.me[0]:.4f} | {s.me[1]:.4f} | {s.me[2]:.4f} |")
        lines.append(f"| | SD | {s.sd[0]:.4f} | {s.sd[1]:.4f} | {s.sd[2]:.4f} |")
    return "\n".join(lines)


def summary_markdown(rows: dict[str, AccuracySummary]) -> str:
    """Extended table: RMSE per axis and 3D, mean/max 3D error, attitude error, NEES with band, and
    parameter errors (rope length final, max |dt|, |t_F| errors after the settle time)."""
    lines = [
        "| Run | RMSE E/N/U (m) | RMSE 3D (m) | mean/max 3D (m) | att. (deg) | NEES [95 % band] | rope final (m) | max dt after settle (m) | max t_F after settle (m) |",
        "|---|---|---:|---|---:|---|---:|---:|---:|",
    ]
    for name, s in rows.items():
        rope = s.final.get("rope_length", float("nan"))
        lines.append(
            f"| {name} | {s.rmse[0]:.3f}/{s.rmse[1]:.3f}/{s.rmse[2]:.3f} | {s.rmse_3d:.3f} | {s.mean_3d:.3f}/{s.max_3d:.3f} | "
            f"{s.rotation_deg:.3f} | {s.nees:.2f} [{s.nees_band[0]:.2f}, {s.nees_band[1]:.2f}] | {rope:+.3f} | "
            f"{s.parameter_max('dt_'):.3f} | {s.parameter_max('tf'):.3f} |"
        )
    return "\n".join(lines)


def parameter_markdown(summary: AccuracySummary) -> str:
    """Final signed error of every parameter column (m) and its largest |error| after settling."""
    lines = ["| Parameter | final error (m) | max abs error after settle (m) |", "|---|---:|---:|"]
    for name, value in summary.final.items():
        lines.append(f"| {name} | {value:+.4f} | {summary.settled_max.get(name, float('nan')):.4f} |")
    return "\n".join(lines)
