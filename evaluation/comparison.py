"""Filter-versus-smoother comparison records: per-method accuracy, consistency and efficiency.

Pure functions over :class:`fgloc.base.flight.Trajectory` (estimates, truth, the Cramer-Rao bound) and
plain records that :mod:`evaluation.report` renders and ``fgloc.app.pipeline.compare`` writes:

* the paper's table (ME = mean absolute error, SD = standard deviation of the error, per E/N/U),
  RMSE per axis and 3D, position NEES averaged over time with its two-sided chi-square band
  (sized by the NEES series' effective sample size, since neighbouring samples are correlated);
* the final error of the slow parameters (rope length ``l``, camera offset ``dt``, marker centres
  ``t_F``) against the truth;
* efficiency: RMSE per axis over the root of the Cramer-Rao bound's mean variance on the same time
  span. 1 is the best an unbiased estimator of the modelled problem can do; a causal filter is
  compared with the smoothing bound, so it cannot reach 1.

Times are seconds, positions metres; the JSON form (:func:`evaluation_to_dict`) keeps the units.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evaluation import metrics
from evaluation.health import FixConsistency, InnovationSeries
from fgloc.base.flight import POSITION_COLUMNS, Trajectory

AXES = metrics.AXES
# Slow parameters whose final value the report compares with the truth (besides the markers'
# tf<id>_x.. columns, found by name).
PARAMETER_COLUMNS = ("rope_length", "dt_x", "dt_y", "dt_z")
NEES_CONFIDENCE = 0.95


@dataclass
class MethodRun:
    """One estimator's run over a flight: its ``name`` (ukf, fixed-lag, batch), the ``estimate``
    (None when it failed, then ``error`` says why), wall-clock ``runtime`` (s), ``diagnostics``
    (counts, iterations, as the estimator reports them), when the estimator has them, full
    position covariances (N, 3, 3) [m^2] at the estimate's samples, and the process CPU time
    ``cpu_time`` (s, all threads; less sensitive than the wall clock to a shared machine's load)."""

    name: str
    estimate: Trajectory | None
    runtime: float
    error: str | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)
    position_covariance: np.ndarray | None = None
    cpu_time: float | None = None
    innovations: InnovationSeries | None = None  # a filter's per-update NIS records

    @property
    def ok(self) -> bool:
        return self.estimate is not None


@dataclass(frozen=True)
class ParameterError:
    """Final value of a slow parameter: estimate, truth, error (estimate - truth) and the estimate's
    one sigma (NaN when not reported), all in the column's unit (m)."""

    name: str
    estimate: float
    truth: float
    error: float
    sigma: float


@dataclass
class ErrorSeries:
    """Position errors over time: ``t`` (N,) s, ``position`` (N, 3) m (E, N, U, estimate - truth),
    ``sigma`` (N, 3) m the estimate's one sigma (NaN when absent), ``nees`` (N,) 3-dof position NEES
    (NaN when no covariance)."""

    t: np.ndarray
    position: np.ndarray
    sigma: np.ndarray
    nees: np.ndarray


@dataclass
class MethodEvaluation:
    """Accuracy of one method against the truth (see the module docstring). Arrays of three are per
    axis (E, N, U) in metres. ``nees_mean`` with ``nees_band`` (95 % two-sided, from
    ``nees_samples`` effective samples) is NaN/None when the estimate has no position sigmas;
    ``rotation_deg`` the mean attitude error (deg);
    ``nees_source`` says which covariance was used. ``bound_rms`` (m) and ``efficiency``
    (RMSE / bound_rms, dimensionless) are None without a bound."""

    name: str
    samples: int
    span: tuple[float, float]
    me: np.ndarray
    sd: np.ndarray
    bias: np.ndarray
    rmse: np.ndarray
    rmse_3d: float
    max_3d: float
    nees_mean: float
    nees_band: tuple[float, float] | None
    nees_samples: float
    nees_source: str
    parameters: list[ParameterError]
    bound_rms: np.ndarray | None = None
    efficiency: np.ndarray | None = None
    errors: ErrorSeries | None = field(default=None, repr=False)
    rotation_deg: float = float("nan")

    @property
    def nees_consistent(self) -> bool | None:
        """Whether the mean NEES lies inside its band (None when there is no NEES)."""
        if self.nees_band is None or not np.isfinite(self.nees_mean):
            return None
        return bool(self.nees_band[0] <= self.nees_mean <= self.nees_band[1])


def parameter_names(estimate: Trajectory, truth: Trajectory) -> list[str]:
    """The slow-parameter columns (rope length, dt, marker centres) present in both trajectories,
    in report order."""
    names = [c for c in PARAMETER_COLUMNS if c in estimate.columns and c in truth.columns]
    markers = sorted({c.split("_")[0] for c in estimate.columns if c.startswith("tf") and "_" in c}, key=lambda s: (len(s), s))
    for marker in markers:
        names.extend(f"{marker}_{a}" for a in "xyz" if f"{marker}_{a}" in estimate.columns and f"{marker}_{a}" in truth.columns)
    return names


def bound_rms(bound: Trajectory, start: float, end: float) -> np.ndarray:
    """Root of the mean Cramer-Rao variance per axis (E, N, U) [m] over the bound's samples within
    [start, end] s (all samples when none fall inside)."""
    inside = (bound.t >= start) & (bound.t <= end)
    if not inside.any():
        inside = np.ones(len(bound.t), dtype=bool)
    sigma = np.column_stack([bound.std[c][inside] for c in POSITION_COLUMNS])
    return np.sqrt(np.nanmean(sigma**2, axis=0))


def error_series(estimate: Trajectory, truth: Trajectory, covariances: np.ndarray | None = None) -> ErrorSeries:
    """Position errors, sigmas and NEES of an estimate against the truth at the estimate's times
    (within the truth's span). Full position ``covariances`` (M, 3, 3) [m^2]
    give the NEES when present, else the diagonal of the std columns."""
    errors = metrics.align(estimate, truth)
    has_std = all(c in estimate.std for c in POSITION_COLUMNS)
    sigma = (
        np.column_stack([estimate.std[c][errors.mask] for c in POSITION_COLUMNS])
        if has_std
        else np.full_like(errors.position, np.nan)
    )
    if covariances is not None:
        nees = metrics.position_nees(estimate, truth, covariances=covariances)
    elif has_std and np.all(np.isfinite(sigma)) and np.all(sigma > 0):
        nees = metrics.position_nees(estimate, truth)
    else:
        nees = np.full(len(errors.t), np.nan)
    return ErrorSeries(errors.t, errors.position, sigma, nees)


def evaluate_method(run: MethodRun, truth: Trajectory, bound: Trajectory | None = None) -> MethodEvaluation:
    """The paper's table, RMSE, attitude error, NEES with band (from
    :func:`evaluation.tables.summarize`), final parameter values and errors, the error series and
    the efficiency against ``bound`` of one run (which must have an estimate); see
    :class:`MethodEvaluation`."""
    from evaluation.tables import summarize

    estimate = run.estimate
    if estimate is None:
        raise ValueError(f"{run.name} has no estimate to evaluate ({run.error})")
    summary = summarize(estimate, truth, run.position_covariance, columns=parameter_names(estimate, truth))
    series = error_series(estimate, truth, run.position_covariance)
    has_nees = bool(np.isfinite(summary.nees))
    band = (float(summary.nees_band[0]), float(summary.nees_band[1])) if has_nees else None
    source = "full covariance" if run.position_covariance is not None else ("std columns" if has_nees else "none")
    index = int(np.flatnonzero(metrics.align(estimate, truth).mask)[-1])  # the sample 'final' refers to
    parameters = []
    for name, error in summary.final.items():
        value = float(estimate.columns[name][index])
        sigma = float(estimate.std[name][index]) if name in estimate.std else float("nan")
        parameters.append(ParameterError(name, value, value - error, error, sigma))
    span = (float(series.t[0]), float(series.t[-1]))
    bound_axes = efficiency = None
    if bound is not None:
        bound_axes = bound_rms(bound, *span)
        efficiency = summary.rmse / bound_axes
    return MethodEvaluation(
        name=run.name,
        samples=len(series.t),
        span=span,
        me=summary.me,
        sd=summary.sd,
        bias=summary.bias,
        rmse=summary.rmse,
        rmse_3d=summary.rmse_3d,
        max_3d=summary.max_3d,
        nees_mean=summary.nees if has_nees else float("nan"),
        nees_band=band,
        nees_samples=float(summary.nees_samples) if has_nees else 0.0,
        nees_source=source,
        parameters=parameters,
        bound_rms=bound_axes,
        efficiency=efficiency,
        errors=series,
        rotation_deg=summary.rotation_deg,
    )


# --------------------------------------------------------------------------------------------
# JSON form (summary.json) and the errors table (errors.csv)


def _array(value: np.ndarray | None) -> list[float] | None:
    return None if value is None else [float(v) for v in np.asarray(value)]


def evaluation_to_dict(evaluation: MethodEvaluation) -> dict[str, Any]:
    """A JSON-ready dict of an evaluation (without the error series; see :func:`errors_table`)."""
    return {
        "name": evaluation.name,
        "samples": evaluation.samples,
        "span": list(evaluation.span),
        "me": _array(evaluation.me),
        "sd": _array(evaluation.sd),
        "bias": _array(evaluation.bias),
        "rmse": _array(evaluation.rmse),
        "rmse_3d": evaluation.rmse_3d,
        "max_3d": evaluation.max_3d,
        "nees_mean": None if not np.isfinite(evaluation.nees_mean) else evaluation.nees_mean,
        "nees_band": None if evaluation.nees_band is None else list(evaluation.nees_band),
        "nees_samples": evaluation.nees_samples,
        "nees_source": evaluation.nees_source,
        "parameters": [vars(p) | {"sigma": None if not np.isfinite(p.sigma) else p.sigma} for p in evaluation.parameters],
        "bound_rms": _array(evaluation.bound_rms),
        "efficiency": _array(evaluation.efficiency),
        "rotation_deg": evaluation.rotation_deg,
    }


def evaluation_from_dict(data: dict[str, Any], errors: ErrorSeries | None = None) -> MethodEvaluation:
    """Inverse of :func:`evaluation_to_dict` (``errors`` from :func:`errors_from_table`)."""
    optional = lambda key: None if data.get(key) is None else np.asarray(data[key], float)  # noqa: E731
    return MethodEvaluation(
        name=data["name"],
        samples=int(data["samples"]),
        span=(float(data["span"][0]), float(data["span"][1])),
        me=np.asarray(data["me"], float),
        sd=np.asarray(data["sd"], float),
        bias=np.asarray(data["bias"], float),
        rmse=np.asarray(data["rmse"], float),
        rmse_3d=float(data["rmse_3d"]),
        max_3d=float(data["max_3d"]),
        nees_mean=float("nan") if data.get("nees_mean") is None else float(data["nees_mean"]),
        nees_band=None if data.get("nees_band") is None else (float(data["nees_band"][0]), float(data["nees_band"][1])),
        nees_samples=float(data["nees_samples"]),
        nees_source=str(data["nees_source"]),
        parameters=[
            ParameterError(p["name"], p["estimate"], p["truth"], p["error"], float("nan") if p.get("sigma") is None else p["sigma"])
            for p in data["parameters"]
        ],
        bound_rms=optional("bound_rms"),
        efficiency=optional("efficiency"),
        errors=errors,
        rotation_deg=float("nan") if data.get("rotation_deg") is None else float(data["rotation_deg"]),
    )


def errors_table(series: ErrorSeries) -> "dict[str, np.ndarray]":
    """Columns of errors.csv: t, err_east.., std_east.., nees."""
    data = {"t": series.t}
    data.update({f"err_{a}": series.position[:, k] for k, a in enumerate(AXES)})
    data.update({f"std_{a}": series.sigma[:, k] for k, a in enumerate(AXES)})
    data["nees"] = series.nees
    return data


def errors_from_table(table: "dict[str, np.ndarray]") -> ErrorSeries:
    """Inverse of :func:`errors_table` (any mapping of column name to array, e.g. a DataFrame)."""
    return ErrorSeries(
        np.asarray(table["t"], float),
        np.column_stack([np.asarray(table[f"err_{a}"], float) for a in AXES]),
        np.column_stack([np.asarray(table[f"std_{a}"], float) for a in AXES]),
        np.asarray(table["nees"], float),
    )


@dataclass
class Comparison:
    """Everything a filter-versus-smoother report shows, for one flight.

    ``flight``: the flight directory; ``duration`` (s) of the flight's IMU record (the real time the
    runtimes are compared with); ``measurement``: the smoothers' vision factor (position/conic);
    ``conics_source``: where the conics came from (video pipeline or conics.csv); ``runs`` and
    their ``evaluations`` (by run name; empty without truth); ``truth`` (the truth resampled for
    the plots, or None); ``uav_t``/``uav_position`` the UAV's GNSS/INS path (s, m); ``bound`` the
    Cramer-Rao bound (std columns) or ``bound_error`` why there is none; ``outages`` vision gaps
    (s); ``vision`` run statistics of the video pipeline when it ran; ``notes`` free text;
    ``attach_position`` the rope's attach point under the UAV at ``uav_t`` (m); ``fix_consistency``
    the fixes' two-ring disagreement; ``visibility`` per camera frame time ``t`` whether each
    marker's ring (``m<id>_<ring>``) has a conic."""

    flight: str
    duration: float
    measurement: str
    conics_source: str
    runs: list[MethodRun]
    evaluations: dict[str, MethodEvaluation]
    truth: Trajectory | None
    uav_t: np.ndarray
    uav_position: np.ndarray
    bound: Trajectory | None = None
    bound_error: str | None = None
    bound_runtime: float | None = None
    outages: list[tuple[float, float]] = field(default_factory=list)
    vision: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)
    created: str = ""
    attach_position: np.ndarray | None = None
    fix_consistency: FixConsistency | None = None
    visibility: dict[str, np.ndarray] | None = None
    contact_sheet: bytes | None = None  # JPEG of ``fgloc vision --overlay`` when the flight has one
    overlay_video: str | None = None  # where that overlay's video is

    @property
    def has_truth(self) -> bool:
        """Whether the flight has a truth (then the accuracy sections are added)."""
        return self.truth is not None

    def run(self, name: str) -> MethodRun:
        """The run called ``name`` (KeyError if absent)."""
        for run in self.runs:
            if run.name == name:
                return run
        raise KeyError(name)

    def real_time_factor(self, run: MethodRun) -> float:
        """Flight duration over the run's runtime: above 1 the method is faster than real time."""
        return self.duration / run.runtime if run.runtime > 0 else float("inf")


# --------------------------------------------------------------------------------------------
# A comparison folder: summary.json, <method>/estimate.csv + errors.csv, truth/uav/bound CSVs

SUMMARY_JSON = "summary.json"
ERRORS_CSV = "errors.csv"
PLOT_TRUTH_CSV = "truth.csv"
UAV_CSV = "uav.csv"
BOUND_CSV = "bound.csv"
INNOVATIONS_CSV = "innovations.csv"
FIXES_CSV = "fix_consistency.csv"
VISIBILITY_CSV = "visibility.csv"
CONTACT_SHEET_JPG = "vision_contact_sheet.jpg"
PLOT_RATE = 10.0  # Hz of the truth and UAV paths kept for the figures (metrics use the full truth)


def jsonable(value: Any) -> Any:
    """Plain JSON types of nested dicts/lists of numpy scalars, arrays, enums and paths (non-finite
    floats become None)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    if hasattr(value, "value") and isinstance(getattr(value, "value"), (str, int)):
        return value.value
    return str(value)


def resample_for_plots(trajectory: Trajectory, rate: float = PLOT_RATE) -> Trajectory:
    """The trajectory at ``rate`` Hz over its span (linear/slerp, as the metrics interpolate)."""
    t = np.arange(trajectory.t[0], trajectory.t[-1] + 1e-9, 1.0 / rate)
    return trajectory.at(t)


def save_comparison(comparison: Comparison, directory: str | Path) -> None:
    """Write a comparison's data files into an existing folder (each file atomically): summary.json,
    <method>/estimate.csv and errors.csv, truth.csv and uav.csv (at PLOT_RATE), bound.csv."""
    import json

    import pandas as pd

    from fgloc.base.atomic import atomic_write_csv, atomic_write_text
    from fgloc.base.flight import write_trajectory

    directory = Path(directory)
    for run in comparison.runs:
        if run.ok:
            write_trajectory(directory / run.name / "estimate.csv", run.estimate)
        evaluation = comparison.evaluations.get(run.name)
        if evaluation is not None and evaluation.errors is not None:
            atomic_write_csv(directory / run.name / ERRORS_CSV, pd.DataFrame(errors_table(evaluation.errors)))
        if run.innovations is not None:
            atomic_write_csv(directory / run.name / INNOVATIONS_CSV, pd.DataFrame(run.innovations.table()))
    if comparison.truth is not None:
        write_trajectory(directory / PLOT_TRUTH_CSV, comparison.truth)
    if comparison.fix_consistency is not None:
        atomic_write_csv(directory / FIXES_CSV, pd.DataFrame(comparison.fix_consistency.table()))
    if comparison.visibility is not None:
        atomic_write_csv(directory / VISIBILITY_CSV, pd.DataFrame({k: np.asarray(v, float) for k, v in comparison.visibility.items()}))
    if comparison.contact_sheet is not None:
        from fgloc.base.atomic import atomic_write_bytes

        atomic_write_bytes(directory / CONTACT_SHEET_JPG, comparison.contact_sheet)
    uav = {"t": comparison.uav_t, **{a: comparison.uav_position[:, k] for k, a in enumerate(POSITION_COLUMNS)}}
    if comparison.attach_position is not None:
        uav.update({f"attach_{a}": comparison.attach_position[:, k] for k, a in enumerate(POSITION_COLUMNS)})
    atomic_write_csv(directory / UAV_CSV, pd.DataFrame(uav))
    if comparison.bound is not None:
        write_trajectory(directory / BOUND_CSV, comparison.bound)
    summary = {
        "flight": comparison.flight,
        "duration": comparison.duration,
        "measurement": comparison.measurement,
        "conics_source": comparison.conics_source,
        "created": comparison.created,
        "outages": [list(o) for o in comparison.outages],
        "vision": comparison.vision,
        "notes": comparison.notes,
        "bound_error": comparison.bound_error,
        "bound_runtime": comparison.bound_runtime,
        "overlay_video": comparison.overlay_video,
        "plot_rate_hz": PLOT_RATE,
        "runs": [{"name": r.name, "runtime": r.runtime, "cpu_time": r.cpu_time, "error": r.error, "diagnostics": r.diagnostics}
                 for r in comparison.runs],
        "evaluations": {name: evaluation_to_dict(e) for name, e in comparison.evaluations.items()},
    }
    atomic_write_text(directory / SUMMARY_JSON, json.dumps(jsonable(summary), indent=2) + "\n")


def load_comparison(directory: str | Path) -> Comparison:
    """Read a comparison folder written by :func:`save_comparison` (e.g. ``fgloc compare --out``).
    Raises :class:`fgloc.base.errors.FlightFormatError` when summary.json is missing or unreadable."""
    import json

    import pandas as pd

    from fgloc.base.errors import FlightFormatError
    from fgloc.base.flight import read_trajectory

    directory = Path(directory)
    path = directory / SUMMARY_JSON
    if not path.is_file():
        raise FlightFormatError("file is missing (not a comparison folder?)", file=str(path))
    try:
        summary = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise FlightFormatError(f"not valid JSON ({error})", file=str(path)) from error
    runs = []
    for item in summary["runs"]:
        estimate_path = directory / item["name"] / "estimate.csv"
        estimate = read_trajectory(estimate_path) if item.get("error") is None and estimate_path.is_file() else None
        cpu = item.get("cpu_time")
        innovations_path = directory / item["name"] / INNOVATIONS_CSV
        innovations = InnovationSeries.from_table(pd.read_csv(innovations_path)) if innovations_path.is_file() else None
        runs.append(MethodRun(item["name"], estimate, float(item["runtime"]), item.get("error"), item.get("diagnostics") or {},
                              cpu_time=None if cpu is None else float(cpu), innovations=innovations))
    evaluations = {}
    for name, data in summary["evaluations"].items():
        errors_path = directory / name / ERRORS_CSV
        errors = errors_from_table(pd.read_csv(errors_path)) if errors_path.is_file() else None
        evaluations[name] = evaluation_from_dict(data, errors)
    uav = pd.read_csv(directory / UAV_CSV)
    attach_columns = [f"attach_{a}" for a in POSITION_COLUMNS]
    fixes_path, visibility_path = directory / FIXES_CSV, directory / VISIBILITY_CSV
    visibility = None
    if visibility_path.is_file():
        table = pd.read_csv(visibility_path)
        visibility = {c: table[c].to_numpy(float) if c == "t" else table[c].to_numpy(float) > 0.5 for c in table.columns}
    truth_path, bound_path = directory / PLOT_TRUTH_CSV, directory / BOUND_CSV
    return Comparison(
        flight=summary["flight"],
        duration=float(summary["duration"]),
        measurement=summary["measurement"],
        conics_source=summary["conics_source"],
        runs=runs,
        evaluations=evaluations,
        truth=read_trajectory(truth_path) if truth_path.is_file() else None,
        uav_t=uav["t"].to_numpy(float),
        uav_position=uav[list(POSITION_COLUMNS)].to_numpy(float),
        bound=read_trajectory(bound_path) if bound_path.is_file() else None,
        bound_error=summary.get("bound_error"),
        bound_runtime=summary.get("bound_runtime"),
        outages=[(float(a), float(b)) for a, b in summary.get("outages", [])],
        vision=summary.get("vision"),
        notes=list(summary.get("notes", [])),
        created=summary.get("created", ""),
        attach_position=uav[attach_columns].to_numpy(float) if all(c in uav.columns for c in attach_columns) else None,
        fix_consistency=FixConsistency.from_table(pd.read_csv(fixes_path)) if fixes_path.is_file() else None,
        visibility=visibility,
        contact_sheet=(directory / CONTACT_SHEET_JPG).read_bytes() if (directory / CONTACT_SHEET_JPG).is_file() else None,
        overlay_video=summary.get("overlay_video"),
    )
