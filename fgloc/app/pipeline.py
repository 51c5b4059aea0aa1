"""Orchestration: compare the paper's UKF with the fixed-lag and batch smoothers on one flight.

:func:`compare` loads a flight directory, optionally turns its video into conics first (the vision
pipeline writes the flight's conics.csv, keeping the old one as conics.previous.csv), runs every
requested method on the SAME conics, times each, evaluates each against truth.csv when the flight
has one (the paper's ME/SD table, RMSE, 3D, NEES, final l/dt/t_F), computes the Cramer-Rao bound
(batch graph linearized at the truth) for the efficiency RMSE/sqrt(CRB), and writes the output
folder whole and atomically: ``OUT/<method>/estimate.csv`` (+ ``errors.csv``), ``summary.json``,
``report.md`` with its PNG figures and a self-contained ``report.html``.

Failure policy: a method that raises is recorded as failed (its error is in the report) and the
others go on; when every method fails, or the flight cannot be read, :func:`compare` raises and a
previous OUT is left exactly as it was. OUT is only replaced when it is empty, is a previous
comparison (has summary.json), or ``force`` is given.
"""

from __future__ import annotations

import datetime
import os
import time
import traceback
from dataclasses import dataclass, replace
from enum import Enum
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from evaluation.comparison import (
    Comparison,
    MethodEvaluation,
    MethodRun,
    evaluate_method,
    resample_for_plots,
    save_comparison,
)
from evaluation.health import FixConsistency, InnovationSeries
from evaluation.metrics import outages as find_outages
from fgloc.app.isolation import run_here, run_isolated
from fgloc.app.outputs import check_output
from fgloc.base.atomic import OutputKind, atomic_directory, read_output_marker
from fgloc.base.flight.consistency import check_flight
from fgloc.base.errors import EstimationError, FglocError, FlightFormatError, OutputExistsError
from fgloc.base.memory import release_memory
from fgloc.base.flight import TRUTH_CSV, Flight, Trajectory, load_flight, read_trajectory
from fgloc.estimation.smoothing.options import SmootherMethod
from fgloc.estimation.ukf.options import FilterMethod

if TYPE_CHECKING:
    from evaluation.report import ReportPaths

# A vision outage is a gap of more than this many frame periods without a conic (two missed frames
# in a row are common and not what the figures should shade).
OUTAGE_FRAMES = 3.5

Progress = Callable[[str, float], None]


_FILTER_METHODS = {m.value for m in FilterMethod}


class Method(str, Enum):
    """The estimators :func:`compare` can run, a subset of the estimation layer's methods under
    their names: the paper's UKF (``ukf-bias``: with IMU bias states; :class:`FilterMethod`) and
    the two factor-graph smoothers (:class:`SmootherMethod`). The vector baseline and ISAM2 are
    cross-checks, run by ``fgloc filter`` and ``fgloc smooth``. :attr:`estimator` is the method run."""

    UKF = FilterMethod.UKF.value
    UKF_BIAS = FilterMethod.UKF_BIAS.value
    FIXED_LAG = SmootherMethod.FIXED_LAG.value
    BATCH = SmootherMethod.BATCH.value

    @property
    def estimator(self) -> FilterMethod | SmootherMethod:
        """The estimation layer's method this one runs."""
        return FilterMethod(self.value) if self.value in _FILTER_METHODS else SmootherMethod(self.value)


class VideoMode(str, Enum):
    """Whether to run the video-to-conics pipeline first: ``auto`` when the flight has a video (or
    images/) and the vision package is importable, ``on`` always (error when impossible), ``off``
    never (use conics.csv as it is)."""

    AUTO = "auto"
    ON = "on"
    OFF = "off"


ALL_METHODS = (Method.UKF, Method.FIXED_LAG, Method.BATCH)
# Flights longer than this (s) run compare's steps in processes of their own. Measured (ukf, batch
# and the bound; loaded machine): in one process 27 s CPU and 797 MB peak at 180 s, 1335 MB at 30
# minutes; isolated, each step's process pays its own imports and flight read (~2.5 s CPU each,
# +40 % at 180 s) and the peak is the largest step's.
ISOLATE_ABOVE_S = 300.0
MEASUREMENTS = ("position", "conic")  # values of fgloc.estimation.smoothing.VisionFactor


@dataclass
class ComparisonResult:
    """What :func:`compare` produced: the output folder, the in-memory comparison and the report's
    paths (``report.markdown``, ``report.html``)."""

    out: Path
    comparison: Comparison
    report: ReportPaths

    @property
    def evaluations(self) -> dict[str, MethodEvaluation]:
        return self.comparison.evaluations


def _video_mode(value: VideoMode | bool | str) -> VideoMode:
    if isinstance(value, bool):
        return VideoMode.ON if value else VideoMode.OFF
    return VideoMode(value)


def has_video(directory: Path) -> bool:
    """Whether a flight directory has camera frames to process (video.mp4 or images/)."""
    return (directory / "video.mp4").is_file() or (directory / "images").is_dir()


def _run_vision(directory: Path, report: Progress) -> dict:
    """Video -> conics with the vision pipeline, written to the flight's conics.csv as `fgloc
    vision` does. Returns the run's statistics."""
    from vision.pipeline import run_vision, write_conics

    conics, stats = run_vision(directory, progress=lambda done, total: report("vision", done / max(total, 1)))
    if len(conics) == 0:
        raise EstimationError(f"the vision pipeline found no ring conics in {stats.frames} frames of {directory}")
    write_conics(directory, conics)
    return {"frames": stats.frames, "seconds": stats.seconds, "fps": stats.fps, "conics": len(conics),
            "tracked_markers": stats.tracked_markers, "detected_markers": stats.detected_markers}


def _finite_std(trajectory: Trajectory) -> tuple[Trajectory, list[str]]:
    """The trajectory without std columns that have non-finite values (estimate.csv holds finite
    numbers only; a NaN sigma means the method did not report one), and the dropped names."""
    dropped = [name for name, values in trajectory.std.items() if not np.all(np.isfinite(values))]
    if not dropped:
        return trajectory, []
    return replace(trajectory, std={k: v for k, v in trajectory.std.items() if k not in dropped}), dropped


ERROR_TEXT_LIMIT = 240  # characters of an error message kept for the report's tables


def error_text(error: BaseException) -> str:
    """One line for the report: the error type and where it was raised (for unexpected errors)
    and the message's first paragraph on one line (GTSAM's messages run over many lines)."""
    paragraph = str(error).strip().split("\n\n")[0]
    message = " ".join(line.strip() for line in paragraph.splitlines() if line.strip()) or type(error).__name__
    if not isinstance(error, FglocError):
        where = traceback.extract_tb(error.__traceback__)[-1] if error.__traceback__ else None
        location = f" at {Path(where.filename).name}:{where.lineno}" if where else ""
        message = f"{type(error).__name__}{location}: {message}"
    return message if len(message) <= ERROR_TEXT_LIMIT else message[: ERROR_TEXT_LIMIT - 3] + "..."


def run_method(flight: Flight, method: Method | FilterMethod | SmootherMethod, measurement: str | None = None,
               filter_options=None, smoother_options=None, progress: Callable[[float], None] | None = None) -> MethodRun:
    """Run one estimator on a flight and time it (wall clock and CPU). ``method``: one of
    :func:`compare`'s methods or any estimation-layer method; ``measurement`` (a
    :class:`VisionFactor` value) overrides the smoother options' vision factor. Any exception
    becomes a failed :class:`MethodRun` carrying the error's message."""
    estimator = method if isinstance(method, (FilterMethod, SmootherMethod)) else Method(method).estimator
    report = progress or (lambda fraction: None)
    start, cpu_start = time.perf_counter(), time.process_time()
    try:
        if isinstance(estimator, FilterMethod):
            from fgloc.estimation.ukf import FilterOptions, run_filter

            options = filter_options or FilterOptions()
            result = run_filter(flight, estimator, options, progress=report)
            counts = {"used": result.used, "gated": result.gated, "forced": result.forced, "edge_noise_px": result.edge_noise_px,
                      "gate_probability": options.gate_probability}
            estimate, covariance, diagnostics = result.trajectory, result.position_covariance, counts
            innovations = InnovationSeries.from_records(result.updates)
        else:
            from fgloc.estimation.smoothing import SmootherOptions, VisionFactor, run_smoother

            options = smoother_options or SmootherOptions()
            if measurement is not None:
                options = replace(options, measurement=VisionFactor(measurement))
            result = run_smoother(flight, estimator, options, progress=report)
            estimate, covariance, diagnostics = result.trajectory, None, dict(result.diagnostics)
            innovations = None
    except Exception as error:  # noqa: BLE001  one method's failure must not hide the others' results
        return MethodRun(estimator.value, None, time.perf_counter() - start, error_text(error), cpu_time=time.process_time() - cpu_start)
    runtime, cpu_time = time.perf_counter() - start, time.process_time() - cpu_start
    estimate, dropped = _finite_std(estimate)
    if dropped:
        diagnostics["std_not_reported"] = dropped
    return MethodRun(estimator.value, estimate, runtime, None, diagnostics, covariance, cpu_time, innovations)


def _bound(flight: Flight, measurement: str, smoother_options, report: Progress) -> tuple[Trajectory | None, str | None, float | None]:
    """The Cramer-Rao bound (None and the reason when it cannot be computed), and its runtime."""
    if flight.truth is None:
        return None, "the flight has no truth.csv", None
    start = time.perf_counter()
    try:
        from fgloc.estimation.smoothing import SmootherOptions, VisionFactor, cramer_rao_bound

        options = replace(smoother_options or SmootherOptions(), measurement=VisionFactor(measurement))
        report("bound", 0.0)
        bound = cramer_rao_bound(flight, options)
    except Exception as error:  # noqa: BLE001  the comparison stands without its bound
        return None, error_text(error), time.perf_counter() - start
    report("bound", 1.0)
    missing = [a for a in ("east", "north", "up") if a not in bound.std or not np.all(np.isfinite(bound.std[a]))]
    if missing:
        return None, f"the bound has no finite sigma for {missing}", time.perf_counter() - start
    bound, _ = _finite_std(bound)
    return bound, None, time.perf_counter() - start


def vision_outages(flight: Flight) -> list[tuple[float, float]]:
    """The flight's vision outages (s): gaps of more than :data:`OUTAGE_FRAMES` frame periods
    without a conic, from the flight's start to its end."""
    vision_times = np.unique(flight.conics.t) if flight.conics is not None and len(flight.conics) else np.array([])
    return find_outages(vision_times, OUTAGE_FRAMES / flight.config.camera.fps, flight.start, flight.end)


def fix_consistency(flight: Flight, filter_options=None) -> FixConsistency | None:
    """The two-ring disagreement of the fixes the UKF uses (its measurement options), or None when
    the flight has no conics."""
    from fgloc.estimation.measurements import CALIBRATED_FIXES, fiducial_fixes

    if flight.conics is None or len(flight.conics) == 0:
        return None
    options = CALIBRATED_FIXES if filter_options is None else filter_options.measurements
    try:
        fixes = fiducial_fixes(flight, options)
    except FglocError:  # the estimators have said what is wrong with these conics
        return None
    if not fixes:
        return None
    return FixConsistency(np.array([f.t for f in fixes]), np.array([f.marker for f in fixes]), np.array([f.ring_agreement for f in fixes]))


def visibility(flight: Flight) -> dict[str, np.ndarray] | None:
    """Per camera frame (``t``) whether each marker's outer and inner ring has a conic."""
    if flight.frames is None or len(flight.frames) == 0:
        return None
    out: dict[str, np.ndarray] = {"t": np.asarray(flight.frames.t, float)}
    index = {int(f): k for k, f in enumerate(flight.frames.frame)}
    for marker in flight.config.marker_ids:
        for ring in ("outer", "inner"):
            seen = np.zeros(len(flight.frames), bool)
            if flight.conics is not None and len(flight.conics):
                rows = (flight.conics.marker == marker) & (flight.conics.ring.astype(str) == ring)
                seen[[index[int(f)] for f in flight.conics.frame[rows] if int(f) in index]] = True
            out[f"m{marker}_{ring}"] = seen
    return out


def _overlay(directory: Path) -> dict:
    """The contact sheet and the video's path of a ``fgloc vision --overlay`` run on the flight."""
    from vision.overlay import CONTACT_SHEET, OVERLAY_VIDEO

    sheet, video = directory / CONTACT_SHEET, directory / OVERLAY_VIDEO
    return {"contact_sheet": sheet.read_bytes() if sheet.is_file() else None, "overlay_video": str(video) if video.is_file() else None}


def attach_points(flight: Flight, t: np.ndarray) -> np.ndarray:
    """The rope's attach point under the UAV (m, in G) at times ``t``: ``p_B + R_GB p_BA``."""
    R, p = flight.master.interpolate(t)
    return p + R @ flight.config.rope.p_BA


# The costly steps of a comparison, each ``step(flight, *args, report)`` (fgloc.app.isolation): run
# in a process of their own (``compare(processes=True)``) or here on the loaded flight.


def _method_step(flight: Flight, method: "Method", measurement: str, filter_options, smoother_options, report: Progress) -> MethodRun:
    return run_method(flight, method, measurement, filter_options, smoother_options, progress=lambda fraction: report(method.value, fraction))


def _bound_step(flight: Flight, measurement: str, smoother_options, report: Progress) -> tuple[Trajectory | None, str | None, float | None]:
    return _bound(flight, measurement, smoother_options, report)


def _fix_consistency_step(flight: Flight, filter_options, report: Progress) -> FixConsistency | None:
    return fix_consistency(flight, filter_options)


def _isolated_step(directory: Path, scratch: Path, step, args: tuple, report: Progress, label: str, truth: bool = False):
    """A step in its own process; a method whose process ended without a result is a failed run."""
    try:
        return run_isolated(step, directory, args, scratch, report, truth=truth, label=label)
    except EstimationError as error:
        if step is _method_step:
            return MethodRun(args[0].value, None, 0.0, error_text(error))
        if step is _bound_step:
            return None, error_text(error), None
        return None  # the fixes' consistency: the report stands without it


def _step_here(flight: Flight, step, args: tuple, report: Progress, label: str, truth: bool = False):
    return run_here(step, flight, args, report)


def _check_out(out: Path, flight_directory: Path, force: bool) -> None:
    """A previous comparison is replaced without ``force``; anything else as every command's ``--out``
    (:func:`fgloc.app.outputs.check_output`: never the flight, never what fgloc did not write)."""
    previous = out.is_dir() and read_output_marker(out) is OutputKind.REPORT
    check_output(out, OutputKind.REPORT, [flight_directory], force=force or previous)


def compare(
    flight_directory: Path | str,
    out: Path | str,
    methods: Sequence[Method | str] = ALL_METHODS,
    measurement: str = "position",
    use_video: VideoMode | bool | str = VideoMode.AUTO,
    progress: Progress | None = None,
    force: bool = False,
    filter_options=None,
    smoother_options=None,
    bound: bool = True,
    processes: bool | None = None,
) -> ComparisonResult:
    """Compare filter and smoothers on a flight and write the report folder ``out`` (see the module
    docstring for what is written and the failure policy).

    ``methods``: any of ukf, ukf-bias, fixed-lag, batch (run in the order given). ``measurement``: the
    smoothers' vision factor, ``position`` (marker-centre fixes, the filter's measurement) or
    ``conic`` (direct conic factor); the UKF always uses fixes. ``use_video``: :class:`VideoMode`
    or a bool. ``progress(stage, fraction)`` with stages vision, ukf, fixed-lag, batch, bound,
    fixes (the fixes' two-ring check), report. ``filter_options``/``smoother_options``: :class:`fgloc.estimation.ukf.options.FilterOptions` and
    :class:`fgloc.estimation.smoothing.SmootherOptions` (defaults when None). ``bound``: compute the
    Cramer-Rao bound (needs truth). ``processes``: run each method, the bound and the fixes' two-ring
    check in a process of its own, one after another (:mod:`fgloc.app.isolation`), so that each one's
    memory is released before the next; False runs them here, with the same results; None (default)
    isolates them on flights longer than :data:`ISOLATE_ABOVE_S`.
    Raises :class:`FlightFormatError` for an unreadable flight, :class:`OutputExistsError` for an
    OUT that must not be replaced, :class:`EstimationError` when every method failed."""
    directory, out = Path(flight_directory), Path(out)
    report = progress or (lambda stage, fraction: None)
    try:
        methods = [Method(m) for m in methods]
    except ValueError as error:
        raise EstimationError(f"{error}; known methods: {[m.value for m in Method]}") from error
    if str(getattr(measurement, "value", measurement)) not in MEASUREMENTS:
        raise EstimationError(f"unknown measurement {measurement!r}; use one of {list(MEASUREMENTS)}")
    measurement = str(getattr(measurement, "value", measurement))
    if not methods:
        raise EstimationError("no method to compare")
    mode = _video_mode(use_video)
    _check_out(out, directory, force)
    flight = load_flight(directory, truth=False)  # the truth is read where it is used: the bound, the evaluation
    check_flight(flight)
    notes: list[str] = []
    vision_stats = None
    video = has_video(directory) and flight.frames is not None
    vision_available = True
    try:
        import vision.pipeline  # noqa: F401
    except ImportError as error:
        vision_available = False
        vision_problem = str(error)
    if mode is VideoMode.ON and not video:
        raise FlightFormatError("no video.mp4 or images/ (with frames.csv) to run the vision pipeline on", file=str(directory))
    if mode is VideoMode.ON and not vision_available:
        raise EstimationError(f"the vision pipeline is not available ({vision_problem})")
    if mode is not VideoMode.OFF and video and vision_available:
        vision_stats = _run_vision(directory, report)
        flight = load_flight(directory, truth=False)
        conics_source = f"vision pipeline on the flight's video ({vision_stats['conics']} conics, written to conics.csv)"
    else:
        count = 0 if flight.conics is None else len(flight.conics)
        conics_source = f"conics.csv as found ({count} conics)"
        if mode is VideoMode.AUTO and video and not vision_available:
            notes.append(f"The flight has a video but the vision pipeline is not available ({vision_problem}); conics.csv was used.")
    if measurement == "conic" and any(isinstance(m.estimator, FilterMethod) for m in methods):
        notes.append("The UKF always uses marker-position fixes (the paper's filter); 'conic' applies to the smoothers.")
    # What the report needs of the flight itself is small: taken now, so that with ``processes``
    # this process holds no flight while the steps run.
    duration = flight.end - flight.start
    gaps = vision_outages(flight)
    uav = resample_for_plots(Trajectory(flight.master.t, flight.master.position, flight.master.quaternion))
    attach = attach_points(flight, uav.t)
    seen = visibility(flight)
    has_truth = (directory / TRUTH_CSV).is_file()
    if processes is None:  # the child's progress pipe is passed as a POSIX file descriptor (fgloc.app.isolation)
        processes = duration > ISOLATE_ABOVE_S and os.name == "posix"
    with atomic_directory(out, OutputKind.REPORT, force=True) as temporary:
        if processes:
            del flight
            release_memory()
            step = partial(_isolated_step, directory, temporary)
        else:
            if has_truth:  # the bound linearizes at the truth
                flight.truth = read_trajectory(directory / TRUTH_CSV)
            step = partial(_step_here, flight)
        runs = []
        for method in methods:
            report(method.value, 0.0)
            run = step(_method_step, (method, measurement, filter_options, smoother_options), report, method.value)
            report(method.value, 1.0)
            runs.append(run)
            if "std_not_reported" in run.diagnostics:
                notes.append(f"{run.name} reported no finite one-sigma for {run.diagnostics['std_not_reported']}; those std columns are left out.")
        if not any(run.ok for run in runs):
            raise EstimationError("every method failed: " + "; ".join(f"{r.name}: {r.error}" for r in runs))
        crb, bound_error, bound_runtime = (None, "not requested", None)
        if bound:
            crb, bound_error, bound_runtime = step(_bound_step, (measurement, smoother_options), report, "bound", truth=True)
        report("fixes", 0.0)
        consistency = step(_fix_consistency_step, (filter_options,), report, "fixes")
        report("fixes", 1.0)
        truth = (flight.truth if not processes else read_trajectory(directory / TRUTH_CSV)) if has_truth else None
        del step
        if not processes:
            del flight
        evaluations: dict[str, MethodEvaluation] = {}
        if truth is not None:
            for run in runs:
                if run.ok:
                    try:
                        evaluations[run.name] = evaluate_method(run, truth, crb)
                    except ValueError as error:
                        notes.append(f"{run.name} could not be evaluated: {error}")
        comparison = Comparison(
            flight=str(directory),
            duration=duration,
            measurement=str(measurement),
            conics_source=conics_source,
            runs=runs,
            evaluations=evaluations,
            truth=None if truth is None else resample_for_plots(truth),
            uav_t=uav.t,
            uav_position=uav.position,
            bound=crb,
            bound_error=bound_error,
            bound_runtime=bound_runtime,
            outages=gaps,
            vision=vision_stats,
            notes=notes,
            created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            attach_position=attach,
            fix_consistency=consistency,
            visibility=seen,
            **_overlay(directory),
        )
        del truth
        report("report", 0.0)
        from evaluation.report import ReportPaths, write_report  # matplotlib: not for the steps' processes

        save_comparison(comparison, temporary)
        paths = write_report(comparison, temporary)
    report("report", 1.0)
    final = ReportPaths(out / paths.markdown.name, out / paths.html.name, tuple(out / p.name for p in paths.figures))
    return ComparisonResult(out, comparison, final)


# --------------------------------------------------------------------------------------------
# Command-line helpers (``fgloc compare`` and ``fgloc demo``): rich progress and tables

DEMO_SCENARIO = "flight2"
DEMO_FLIGHT = "flight"
DEMO_REPORT = "report"


def run_compare_with_progress(directory: Path | str, out: Path | str, console, **kwargs) -> ComparisonResult:
    """:func:`compare` with a rich progress bar per stage on ``console`` (a rich Console)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (TextColumn("{task.description:<10}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn())
    with Progress(*columns, console=console) as bar:
        tasks: dict[str, int] = {}

        def update(stage: str, fraction: float) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=1.0)
            bar.update(tasks[stage], completed=min(max(fraction, 0.0), 1.0))

        return compare(directory, out, progress=update, **kwargs)


def print_comparison(result: ComparisonResult, console) -> None:
    """Print the paper-format table, the summary table and the report's paths (rich Console)."""
    from rich.table import Table

    from rich.markup import escape

    from evaluation.report import accuracy_rows, failure_lines, summary_rows

    comparison = result.comparison
    if not console.is_terminal:  # piped or captured: rich would assume 80 columns and wrap the tables
        console.width = max(console.width, 124)
    if comparison.evaluations:
        header, rows = accuracy_rows(comparison)
        table = Table(*header, title=f"Bird position error, {comparison.duration:.0f} s of flight (paper format)")
        for k, row in enumerate(rows):
            table.add_row(*row, end_section=k + 1 < len(rows) and rows[k + 1][0] != "")
        console.print(table)
    header, rows = summary_rows(comparison)
    table = Table(*header, title="Summary")
    for row in rows:
        table.add_row(*row)
    console.print(table)
    for line in failure_lines(comparison):
        console.print(f"[red]{escape(line)}[/]")
    for note in comparison.notes:
        console.print(f"note: {escape(note)}")
    console.print(f"report: {result.report.html}")
    console.print(f"report (Markdown): {result.report.markdown}")


def simulate_demo_flight(out: Path | str, console, duration: float | None = None, seed: int | None = None, video: bool = False,
                         force: bool = False) -> Path:
    """Simulate the demo flight (flight2, ``duration`` s, default the scenario's) into OUT/flight with rich progress; with
    ``video`` also render its frames (needs :func:`fgloc.sim.render.render_flight`). OUT may be
    empty, absent or a previous demo (only flight/ and report/ in it) unless ``force``."""
    import importlib

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from fgloc.base.errors import SimulationError
    from fgloc.sim import simulate, write_simulation_files

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"{out} exists and is not a folder")
    if out.exists() and not force:
        foreign = [p.name for p in out.iterdir() if p.name not in (DEMO_FLIGHT, DEMO_REPORT) and not p.name.startswith(".")]
        if foreign:
            raise OutputExistsError(f"{out} holds other files than a previous demo ({foreign[:3]}); use --force or another --out")
    render_flight = None
    if video:
        try:
            render_flight = importlib.import_module("fgloc.sim.render").render_flight
        except (ImportError, AttributeError) as error:
            raise SimulationError(f"--video needs fgloc.sim.render.render_flight, which is not available ({error})") from error
    flight_directory = out / DEMO_FLIGHT
    columns = (TextColumn("{task.description:<10}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn())
    with atomic_directory(flight_directory, OutputKind.FLIGHT, force=True) as temporary, Progress(*columns, console=console) as bar:
        task = bar.add_task("simulate", total=1.0)
        simulation = simulate(DEMO_SCENARIO, seed=seed, duration=duration, progress=lambda f: bar.update(task, completed=f))
        write_simulation_files(simulation, temporary)
        if render_flight is not None:
            task = bar.add_task("render", total=1.0)
            render_flight(simulation.world, simulation.flight, temporary, lambda f: bar.update(task, completed=f))
    flight = simulation.flight
    console.print(f"simulated {DEMO_SCENARIO} (seed {simulation.seed}, {flight.end - flight.start:.0f} s) into {flight_directory}")
    return flight_directory
