"""The ``fgloc`` command line: a thin typer layer over the library.

Each command parses its options, calls one library function and prints with rich. Library errors
(:class:`fgloc.base.errors.FglocError`) become a one-line message and exit code 2, never a traceback.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Callable, Optional

import typer
from rich.console import Console

from fgloc.base.errors import FglocError

EXIT_ERROR = 2  # a typed error: nothing was estimated
EXIT_SUSPECT = 3  # an estimate was written but its own diagnostics say it failed
MAX_GATED_SHARE = 0.5  # of the vision fixes gated, beyond which a filter run is marked failed

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Visual cooperative localization of a slung magnetometer bird.")
console = Console(stderr=True, soft_wrap=True)  # messages name files: a path must not break across lines


def friendly_errors(command: Callable) -> Callable:
    """Turn fgloc's typed errors into a clear message and exit code 2."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except FglocError as error:
            console.print(f"[bold red]error:[/] {error}")
            raise typer.Exit(code=EXIT_ERROR) from error

    return wrapper


@app.callback()
def main() -> None:
    """fgloc: simulate survey flights, extract conics from video, filter and smooth the bird's trajectory."""


@app.command()
def version() -> None:
    """Print the fgloc version."""
    from fgloc import __version__

    typer.echo(__version__)


# Commands are added below, one block per command; keep each block self-contained and small.


# --- simulate (fgloc.sim) --------------------------------------------------------------------
@app.command()
@friendly_errors
def simulate(
    scenario: str = typer.Option("flight2", help="Built-in scenario (flight1/2/3) or a scenario YAML file."),
    out: Path = typer.Option(..., help="Output flight directory (must be empty unless --force)."),
    seed: int | None = typer.Option(None, help="Random seed (default: the scenario's)."),
    duration: float | None = typer.Option(None, help="Override the scenario's duration (s)."),
    render: bool = typer.Option(False, "--render/--no-render", help="Also render the camera images."),
    video: str = typer.Option("gopro", help="Camera realism of --render: gopro (defocus, sensor noise under the gamma curve, "
                              "H.264 at 60 Mbit/s) or clean (exact frames, mp4v); docs/rendering.md."),
    perfect: bool = typer.Option(False, help="No sensor noise, biases, offsets or misalignments."),
    plot: bool = typer.Option(False, help="Write simulation.png: both paths and the swing angle."),
    force: bool = typer.Option(False, help="Overwrite a non-empty output directory."),
) -> None:
    """Simulate a survey flight into a flight directory (conic level; images with --render)."""
    import importlib

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from fgloc.base.errors import SimulationError
    from fgloc.app.outputs import check_output
    from fgloc.base.atomic import OutputKind, atomic_directory
    from fgloc.sim import simulate as run_simulation
    from fgloc.sim import write_simulation_files
    from fgloc.sim.summary import plot_simulation

    render_flight = None
    if render:
        try:
            render_module = importlib.import_module("fgloc.sim.render")
            camera_module = importlib.import_module("fgloc.sim.render_camera")
            render_flight = render_module.render_flight
        except (ImportError, AttributeError) as error:
            raise SimulationError(f"--render needs fgloc.sim.render.render_flight, which is not available ({error})") from error
        presets = [p.value for p in camera_module.VideoPreset]
        if video not in presets:
            raise SimulationError(f"--video {video!r} is not one of {', '.join(presets)}")
        realism = camera_module.VideoRealism.preset_named(camera_module.VideoPreset(video))
    check_output(out, OutputKind.FLIGHT, [], force)
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn())
    with atomic_directory(out, OutputKind.FLIGHT, force=force) as temporary, Progress(*columns, console=console) as bar:
        task = bar.add_task("simulating", total=1.0)
        simulation = run_simulation(scenario, seed=seed, duration=duration, perfect=perfect, progress=lambda f: bar.update(task, completed=f))
        write_simulation_files(simulation, temporary)
        if plot:
            plot_simulation(simulation, temporary / "simulation.png")
        if render_flight is not None:
            task = bar.add_task("rendering", total=1.0)
            scene = render_module.Scene.from_seed(simulation.seed, realism=realism)
            render_flight(simulation.world, simulation.flight, temporary, lambda f: bar.update(task, completed=f), scene=scene)
    flight = simulation.flight
    console.print(
        f"wrote {out}: {flight.end - flight.start:.1f} s, {len(flight.frames)} frames, {len(flight.conics)} conics, "
        f"scenario {simulation.scenario.name}, seed {simulation.seed}{' (perfect)' if perfect else ''}"
    )


# --- info ------------------------------------------------------------------------------------
@app.command()
@friendly_errors
def info(directory: Path = typer.Argument(..., help="A flight directory.")) -> None:
    """Summarize a flight directory: duration, file rates, marker visibility, rope, provenance."""
    from rich.table import Table

    from fgloc.sim.summary import summarize_directory

    summary = summarize_directory(directory)
    out = Console()
    out.print(f"[bold]{directory}[/]: {summary.duration:.2f} s, scenario {summary.scenario}, seed {summary.seed}, perfect {summary.perfect}")
    table = Table("file", "rows", "start (s)", "end (s)", "rate (Hz)")
    for f in summary.files:
        table.add_row(f.name, str(f.rows), f"{f.start:.3f}", f"{f.end:.3f}", f"{f.rate:.2f}")
    out.print(table)
    for marker_id, share in summary.marker_visibility.items():
        out.print(f"marker {marker_id}: both rings in {100 * share:.1f} % of frames")
    true = f" (truth {summary.true_rope_length:.3f} m)" if summary.true_rope_length is not None else ""
    out.print(f"rope length (nominal): {summary.rope_length:.3f} m{true}")
    rejects = ", ".join(f"{count} {reason}" for reason, count in summary.conic_rejects.items())
    out.print(f"conic rows rejected on reading: {rejects or 'none'}")
    out.print(f"consistency across files: {summary.consistency or 'ok'}")


# --- vision (vision.pipeline) ----------------------------------------------------------------
@app.command("vision")
@friendly_errors
def vision_command(
    directory: Path = typer.Argument(..., help="Flight directory with frames.csv and video.mp4 or images/."),
    tracker: str = typer.Option("kcf", help="Correlation tracker: mosse, kcf, dsst or kcf-dsst."),
    model: Path | None = typer.Option(None, help="ONNX proposal model (default: the shipped one)."),
    allow_frame_mismatch: bool = typer.Option(
        False, "--allow-frame-mismatch", help="When frames.csv and the video or images/ disagree in frame count, process the frames both have (with a warning)."
    ),
    overlay: bool = typer.Option(False, "--overlay", help="Also write DIR/vision_overlay.mp4 and DIR/vision_contact_sheet.jpg (regions, ellipses, ids)."),
    overlay_every: int = typer.Option(10, "--overlay-every", help="--overlay: draw every N-th frame."),
) -> None:
    """Extract ring conics from the flight's frames into DIR/conics.csv (the old one is kept as
    conics.previous.csv)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from vision.pipeline import PipelineConfig, run_vision, write_conics

    writer = None
    if overlay:
        from fgloc.base.flight import FLIGHT_YAML, FRAMES_CSV, read_config, read_frames
        from vision.overlay import OverlayWriter

        config = read_config(directory / FLIGHT_YAML)
        writer = OverlayWriter(directory, config.camera.model, config.camera.fps, len(read_frames(directory / FRAMES_CSV)), overlay_every)

    columns = (TextColumn("vision"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=console) as bar:
        task = bar.add_task("frames", total=None)
        conics, stats = run_vision(
            directory, progress=lambda done, total: bar.update(task, completed=done, total=total), settings=PipelineConfig(tracker=tracker, model=model, allow_frame_mismatch=allow_frame_mismatch, keep_records=False),
            on_frame=None if writer is None else writer.add,
        )
    for warning in stats.warnings:
        console.print(f"[bold yellow]warning:[/] {warning}")
    path = write_conics(directory, conics)
    console.print(
        f"wrote {path}: {len(conics)} conics from {stats.frames} frames in {stats.seconds:.1f} s ({stats.fps:.1f} frames/s; "
        f"{stats.cpu_fps:.1f} frames per CPU second, {stats.cores_used:.2f} cores busy); "
        f"markers tracked {stats.tracked_markers}, detected {stats.detected_markers}"
    )
    if writer is not None:
        drawn = writer.close()
        console.print(f"wrote {', '.join(str(p) for p in drawn.paths)}: {drawn.frames} overlay frames, "
                      f"{(drawn.video_bytes + drawn.sheet_bytes) / 1e6:.1f} MB, {drawn.seconds:.1f} s added")


# --- train-detector (vision.proposals.train on frames rendered by fgloc.sim) ------------------
@app.command("train-detector")
@friendly_errors
def train_detector(
    out: Path = typer.Option(..., help="Output ONNX file (a .json recipe is written beside it)."),
    seed: int = typer.Option(0, help="Random seed of the flights, scenes and training."),
    minutes: float = typer.Option(4.0, help="Training wall time (min)."),
    frames: int = typer.Option(60, help="Rendered training frames per (scenario, seed)."),
) -> None:
    """Train the marker-proposal network on rendered frames of simulated flights (CPU, minutes)."""
    import numpy as np
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from fgloc.base.geometry.conics import conic_to_ellipse
    from fgloc.sim import simulate as run_simulation
    from fgloc.sim.render import Scene, render_frame
    from vision.proposals.train import TrainConfig, export_onnx, recipe_of, sample_from_image, train_heatmap

    rng = np.random.default_rng(seed)
    # Training flights and one more flight (another seed: other path, swing, scene) held out whole.
    runs = [(name, 1000 + seed * 10 + k) for name in ("flight1", "flight2", "flight3") for k in range(2)]
    runs.append(("flight2", 1000 + seed * 10 + 9))
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[note]}"), TimeElapsedColumn())
    samples, validation = [], []
    with Progress(*columns, console=console) as bar:
        task = bar.add_task("rendering", total=len(runs) * frames, note="")
        for index, (name, run_seed) in enumerate(runs):
            simulation = run_simulation(name, seed=run_seed, duration=45.0)
            scene = Scene.from_seed(run_seed)
            times = np.sort(rng.choice(simulation.flight.frames.t[30:], size=frames, replace=False))
            for k, t in enumerate(times):
                rendered = render_frame(simulation.world, scene, float(t))
                outer = [r for r in rendered.rings if r.ring.value == "outer"]
                radii = [np.sqrt(e.major * e.minor) for e in (conic_to_ellipse(r.conic) for r in outer)]
                sample = sample_from_image(rendered.image, np.array([r.center_raw for r in outer]), np.array(radii), 4.0)
                (validation if index == len(runs) - 1 else samples).append(sample)
                bar.update(task, advance=1)
        config = TrainConfig(seed=seed, minutes=minutes)
        task = bar.add_task("training", total=1.0, note="")
        model, report = train_heatmap(samples, config, validation, progress=lambda f, loss: bar.update(task, completed=f, note=f"loss {loss:.3f}"))
    data = {"runs": [{"scenario": n, "seed": s, "duration": 45.0} for n, s in runs[:-1]], "validation_run": {"scenario": runs[-1][0], "seed": runs[-1][1]}, "frames_per_run": frames, "downscale": 4.0, "train_frames": len(samples), "validation_frames": len(validation)}
    export_onnx(model, out, recipe_of(config, report, data))
    console.print(f"wrote {out}: {report.iterations} iterations in {report.seconds:.0f} s, validation {report.validation}")


# --- detect-ellipses (fgloc.app.detect over vision.ellipse) -----------------------------------
@app.command("detect-ellipses")
@friendly_errors
def detect_ellipses_command(
    images: list[str] = typer.Argument(..., help="Image files, folders of images or glob patterns (quoted)."),
    out: Path = typer.Option(..., help="Output folder: detections.csv and one overlay PNG per image."),
    preset: str = typer.Option("general", help="Detector settings: general (any image), frame (whole coarse flight frames, rings of a few px) or marker (ring-marker crops, the vision pipeline's)."),
    force: bool = typer.Option(False, help="Replace an earlier detect-ellipses output in OUT."),
) -> None:
    """Detect ellipses in images: OUT/detections.csv (image,xc,yc,a,b,theta,score,polarity,pair;
    OpenCV pixel-centre coordinates, a >= b, theta of the major axis in rad, pair = ring-pair id)."""
    from fgloc.app.detect import CSV_NAME, detect_images
    from fgloc.base.errors import FlightFormatError
    from vision.ellipse import Preset

    try:
        Preset(preset)
    except ValueError:
        raise FlightFormatError(f"unknown preset {preset!r} (one of {', '.join(p.value for p in Preset)})", column="--preset") from None
    done = detect_images(images, out, preset, force, progress=lambda d: console.print(f"{d.path.name}: {d.ellipses} ellipses, {d.pairs} ring pairs"))
    console.print(f"wrote {out / CSV_NAME} ({sum(d.ellipses for d in done)} ellipses in {len(done)} images) and {len(done)} overlays")


# --- compare (fgloc.app.pipeline) ----------------------------------------------------------------
@app.command()
@friendly_errors
def compare(
    directory: Path = typer.Argument(..., help="Flight directory (conics.csv, or a video for the vision pipeline)."),
    out: Path = typer.Option(..., help="Report folder; replaced whole on success, left as it was on failure."),
    measurement: str = typer.Option("position", help="Smoothers' vision factor: position (marker fixes) or conic."),
    video: bool | None = typer.Option(None, "--video/--no-video", help="Run the vision pipeline on the flight's video first (default: when it has one)."),
    methods: str = typer.Option("ukf,fixed-lag,batch", help="Comma-separated methods: ukf, ukf-bias, fixed-lag, batch."),
    force: bool = typer.Option(False, help="Replace a non-empty OUT that is not a previous comparison."),
    isolate: bool | None = typer.Option(None, "--isolate/--no-isolate", help="Run each method, the bound and the fixes' check in a "
                                        "process of its own, so that each one's memory is freed before the next (default: on flights "
                                        "longer than 5 minutes, ISOLATE_ABOVE_S in fgloc.app.pipeline; the same results either way)."),
) -> None:
    """Run the UKF, fixed-lag and batch smoothers on one flight's conics, evaluate them against the
    truth and write OUT/report.md, OUT/report.html and OUT/<method>/estimate.csv."""
    from fgloc.app.pipeline import print_comparison, run_compare_with_progress

    result = run_compare_with_progress(
        directory, out, console, methods=[m.strip() for m in methods.split(",") if m.strip()],
        measurement=measurement, use_video="auto" if video is None else video, force=force, processes=isolate,
    )
    print_comparison(result, Console())


# --- campaign (fgloc.app.campaign, on Dask) -----------------------------------------------------
@app.command()
@friendly_errors
def campaign(
    spec: Path = typer.Argument(..., help="Campaign spec (YAML): scenarios, seeds, duration, methods (docs/campaigns.md)."),
    out: Path = typer.Option(..., help="Campaign folder: a new one, or an earlier run of the campaign to resume."),
    workers: int | None = typer.Option(None, help="Worker processes of the local Dask cluster (default: one per core)."),
    scheduler: str | None = typer.Option(None, help="Address of a running Dask scheduler (tcp://host:8786) instead of a local cluster."),
    retry_failed: bool = typer.Option(False, help="Run the runs that failed in an earlier run of the campaign again."),
) -> None:
    """Run every (scenario, seed, duration, method) of SPEC as a Dask task; write OUT/runs.parquet,
    OUT/runs.csv and OUT/summary.md/.html. A rerun skips finished runs."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from fgloc.app.campaign import load_spec, run_campaign

    parsed = load_spec(spec)
    with Progress(TextColumn("campaign"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("{task.description}"), console=console) as bar:
        task = bar.add_task("", total=None)

        def progress(done: int, total: int, row: dict | None) -> None:
            last = "" if row is None else f"{row['scenario']} seed {row['seed']} {row['method']}: {row['status']}"
            bar.update(task, completed=done, total=total, description=last)

        result = run_campaign(parsed, out, workers=workers, scheduler=scheduler, retry_failed=retry_failed,
                              spec_file=spec, progress=progress)
    console.print(f"{len(result.table)} runs in {result.out}: {result.ran} run now, {result.reused} from before, "
                  f"{result.failed} failed; {result.wall_s:.0f} s")
    if len(result.code_versions) > 1:
        console.print(f"[yellow]warning:[/] the rows were made by {len(result.code_versions)} code versions "
                      f"({', '.join(result.code_versions)}): start a new --out to compare like with like")
    if result.failed:
        raise typer.Exit(code=EXIT_SUSPECT)


# --- demo (fgloc.sim + fgloc.app.pipeline) -------------------------------------------------------
@app.command()
@friendly_errors
def demo(
    out: Path = typer.Option(Path("demo"), help="Demo folder: OUT/flight (simulated) and OUT/report."),
    duration: float | None = typer.Option(None, help="Seconds of flight2 to simulate (default: all 180)."),
    seed: int | None = typer.Option(None, help="Random seed (default: the scenario's)."),
    video: bool = typer.Option(False, "--video/--no-video", help="Render the camera video and run the vision pipeline (slow)."),
    measurement: str = typer.Option("position", help="Smoothers' vision factor: position or conic."),
    force: bool = typer.Option(False, help="Use a non-empty OUT that is not a previous demo."),
) -> None:
    """Simulate flight2 into OUT/flight, compare filter and smoothers into OUT/report, print the table."""
    from fgloc.app.pipeline import print_comparison, run_compare_with_progress, simulate_demo_flight

    flight = simulate_demo_flight(out, console, duration=duration, seed=seed, video=video, force=force)
    result = run_compare_with_progress(flight, out / "report", console, measurement=measurement, use_video=video, force=True)
    print_comparison(result, Console())


# Help of the fix options `fgloc filter` and `fgloc smooth` share (one text for both).
FIX_CORRELATION_HELP = ("Inflate each vision fix's covariance by its errors' integrated correlation, estimated from the flight's "
                        "own ring-difference series (time-correlated fix errors counted once; docs/design.md).")
RADIUS_SCALE_HELP = ("Estimate one apparent-radius scale per marker (a Gauss-Markov state the fixes' range error shares over "
                     "~1 s on video; docs/real-flights.md). Default: on for conics measured in images, off for the simulator's "
                     "conic level; ")


def _fix_front_end(correlation: bool):
    """The estimators' fix front end, with the fixes' error-correlation inflation when asked for
    (``--fix-correlation``)."""
    from dataclasses import replace

    from fgloc.estimation.measurements import CALIBRATED_FIXES

    return replace(CALIBRATED_FIXES, error_correlation=True) if correlation else CALIBRATED_FIXES


# --- smooth (fgloc.estimation.smoothing) ----------------------------------------------------------------
@app.command()
@friendly_errors
def smooth(
    directory: Path = typer.Argument(..., help="Flight directory (conics.csv, imu.csv, master.csv, ahrs.csv, flight.yaml)."),
    out: Path = typer.Option(..., help="Output folder: OUT/estimate.csv (+ head.csv for fixed-lag, diagnostics.json)."),
    method: str = typer.Option("batch", help="batch (Levenberg-Marquardt over all keyframes), fixed-lag or isam2."),
    lag: float = typer.Option(2.0, help="Fixed-lag window (s)."),
    solver: str = typer.Option("sliding-window", help="Fixed-lag solver: sliding-window (default) or isam2 (gtsam's IncrementalFixedLagSmoother)."),
    measurement: str = typer.Option("position", help="Vision factor: position (marker fixes) or conic (direct conic factor)."),
    robust: str = typer.Option("huber", help="Robust kernel on the vision factors: huber (default), cauchy or none."),
    batch_window: float = typer.Option(180.0, help="Batch: a longer flight is smoothed in overlapping windows of this length (s), "
                                       "in the memory of one window; 0: one batch over the whole flight."),
    batch_overlap: float = typer.Option(30.0, help="Batch: overlap of consecutive windows (s); they hand over in its middle."),
    fix_correlation: bool = typer.Option(False, "--fix-correlation", help=FIX_CORRELATION_HELP),
    radius_scale: Optional[bool] = typer.Option(None, "--radius-scale/--no-radius-scale", help=RADIUS_SCALE_HELP + "batch and isam2 only (the sliding-window fixed lag has none)."),
    force: bool = typer.Option(False, help="Overwrite a non-empty OUT."),
    accept_gated: bool = typer.Option(False, "--accept-gated", help="Exit 0 even when the estimate cannot explain most vision fixes."),
    rig_drift: float = typer.Option(0.0, "--rig-drift", help="Random-walk density (m/sqrt(s)) of the rope length, camera offset and marker centres, as for `fgloc filter`: 0 (default) for a rig constant within the flight (the batch graph's floor); set it for one that creeps."),
) -> None:
    """Smooth a flight with the GTSAM factor graph and write OUT/estimate.csv (the filter's format)."""
    import json
    from dataclasses import replace

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from fgloc.base.errors import EstimationError
    from fgloc.app.outputs import check_output
    from fgloc.base.atomic import OutputKind, atomic_directory, atomic_write_text
    from fgloc.base.flight import load_flight, write_trajectory
    from fgloc.base.flight.consistency import check_flight
    from fgloc.estimation.measurements.heading import HeadingAlignment
    from fgloc.estimation.smoothing import FixedLagSolver, RobustKernel, SmootherMethod, SmootherOptions, VisionFactor, run_smoother
    from fgloc.estimation.smoothing.options import RIG_WALK_FLOOR, RigWalks

    def choice(kind, value, name):
        try:
            return kind(value)
        except ValueError as error:
            raise EstimationError(f"--{name} {value!r}: use one of {[k.value for k in kind]}") from error

    if not (math.isfinite(rig_drift) and 0.0 <= rig_drift <= 1.0):
        raise EstimationError(f"--rig-drift {rig_drift!r}: a random-walk density in m/sqrt(s), from 0 to 1")
    options = SmootherOptions(
        measurement=choice(VisionFactor, measurement, "measurement"), robust=choice(RobustKernel, robust, "robust"), lag=lag,
        fixed_lag_solver=choice(FixedLagSolver, solver, "solver"),
        batch_window=batch_window if batch_window > 0.0 else None, batch_window_overlap=batch_overlap,
        measurements=_fix_front_end(fix_correlation), radius_scale_state=radius_scale,
    )
    walk = max(rig_drift, RIG_WALK_FLOOR)
    options = options.with_walks(RigWalks(rope=walk, offset=walk, marker=walk, time_offset=options.time_offset_walk))
    smoother_method = choice(SmootherMethod, method, "method")
    if lag <= 0.0:
        raise EstimationError(f"--lag must be positive, got {lag}")
    if batch_window > 0.0 and not 0.0 <= batch_overlap < batch_window:
        raise EstimationError(f"--batch-overlap must be in [0, --batch-window), got {batch_overlap} with a window of {batch_window}")
    check_output(out, OutputKind.ESTIMATE, [directory], force)  # before the work, not after
    flight = load_flight(directory, truth=False)  # an estimator never reads the truth
    check_flight(flight)
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn())
    with Progress(*columns, console=console) as bar:
        task = bar.add_task(f"smoothing ({smoother_method.value}, {options.measurement.value})", total=1.0)
        result = run_smoother(flight, smoother_method, options, progress=lambda f: bar.update(task, completed=f), keep_fixes=True)

    def finite(trajectory):  # estimate.csv holds finite numbers only: drop sigmas that were not computed
        return replace(trajectory, std={k: v for k, v in trajectory.std.items() if np.all(np.isfinite(v))})

    import numpy as np

    verdict = judge_estimate(flight, result.trajectory, fixes=result.fixes)  # on the fixes the smoother was fed
    with atomic_directory(out, OutputKind.ESTIMATE, force=force) as temporary:
        write_trajectory(temporary / "estimate.csv", finite(result.trajectory))
        if result.head is not None:
            write_trajectory(temporary / "head.csv", finite(result.head))
        diagnostics = {"runtime": result.runtime, "rig_drift": rig_drift, "conic_rejects": flight.conic_rejects, **result.diagnostics, **verdict}
        atomic_write_text(temporary / "diagnostics.json", json.dumps(diagnostics, indent=2, default=str))
    d = result.diagnostics
    console.print(
        f"wrote {out}/estimate.csv: {d.get('keyframes')} keyframes, {smoother_method.value}, {options.measurement.value}, "
        f"robust {options.robust.value}, {result.runtime:.1f} s"
        + (f", {len(d['recoveries'])} recoveries" if d.get("recoveries") else "")
    )
    alignment = d.get("heading_alignment")
    warn_heading(None if alignment is None else HeadingAlignment(**alignment))
    if verdict["status"] == "failed" and not accept_gated:
        console.print(f"[bold red]failed:[/] {verdict['diagnosis']} (outputs marked failed; --accept-gated to accept them)")
        raise typer.Exit(code=EXIT_SUSPECT)


@app.command("filter")
@friendly_errors
def filter_command(
    directory: Path = typer.Argument(..., help="Flight directory with conics.csv."),
    out: Path = typer.Option(..., "--out", help="Output folder for estimate.csv (must be empty unless --force)."),
    method: str = typer.Option("ukf", "--method", help="ukf (UKF on Lie groups, the paper's state), ukf-bias (plus IMU bias states) or ukf-vector (additive-quaternion baseline)."),
    imu_bias: bool = typer.Option(False, "--imu-bias", help="Same as --method ukf-bias (kept for existing scripts)."),
    fix_correlation: bool = typer.Option(False, "--fix-correlation", help=FIX_CORRELATION_HELP),
    radius_scale: Optional[bool] = typer.Option(None, "--radius-scale/--no-radius-scale", help=RADIUS_SCALE_HELP + "not with ukf-vector."),
    force: bool = typer.Option(False, "--force", help="Overwrite a non-empty output folder."),
    accept_gated: bool = typer.Option(False, "--accept-gated", help=f"Exit 0 even when more than {MAX_GATED_SHARE:.0%} of the vision fixes were gated."),
    rig_drift: float = typer.Option(0.0, "--rig-drift", help="Random-walk density (m/sqrt(s)) of the rope length, camera offset and marker centres: 0 (default) for a rig that is constant within the flight; set it for one that creeps (1e-4 was the filter's walk before)."),
) -> None:
    """Filter a flight with the paper's UKF: writes OUT/estimate.csv (with std_ columns) and filter.json.

    When the filter gated more than half of the vision fixes, its estimate does not follow the
    camera: the outputs are still written, marked ``status: failed`` in filter.json with a
    diagnosis, and the command exits with code 3 (unless ``--accept-gated``)."""
    import json
    from dataclasses import asdict

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from fgloc.base.errors import EstimationError
    from fgloc.app.outputs import check_output
    from fgloc.base.atomic import OutputKind, atomic_directory, atomic_write_text
    from fgloc.base.flight import load_flight, write_trajectory
    from fgloc.base.flight.consistency import check_flight
    from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter

    try:
        chosen = FilterMethod(method)
    except ValueError as error:
        raise EstimationError(f"--method {method!r}: use one of {[m.value for m in FilterMethod]}") from error
    if imu_bias:
        if chosen is FilterMethod.UKF_VECTOR:
            raise EstimationError("--imu-bias: the vector baseline keeps the paper's state (use --method ukf-bias)")
        chosen = FilterMethod.UKF_BIAS
    if not (math.isfinite(rig_drift) and 0.0 <= rig_drift <= 1.0):
        raise EstimationError(f"--rig-drift {rig_drift!r}: a random-walk density in m/sqrt(s), from 0 to 1")
    check_output(out, OutputKind.ESTIMATE, [directory], force)  # before the work, not after
    flight = load_flight(directory, truth=False)  # an estimator never reads the truth
    check_flight(flight)
    options = FilterOptions(rope_density=rig_drift, dt_density=rig_drift, tf_density=rig_drift, measurements=_fix_front_end(fix_correlation),
                            radius_scale_state=radius_scale)
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn())
    with Progress(*columns, console=console) as bar:
        task = bar.add_task(f"filtering ({chosen.value})", total=1.0)
        result = run_filter(flight, chosen, options, progress=lambda f: bar.update(task, completed=f), keep_fixes=True)
    summary = {
        "method": chosen.value, "imu_bias": chosen is FilterMethod.UKF_BIAS, "rig_drift": rig_drift, "runtime_s": result.runtime, "used": result.used, "gated": result.gated,
        "forced": result.forced, "edge_noise_px": result.edge_noise_px,
        "cholesky_repairs": result.diagnostics.jitter_repairs + result.diagnostics.eigen_clips,
        "nonfinite_rejections": result.diagnostics.nonfinite_rejections,
        "fix_times": sorted({round(u[0], 6) for u in result.updates if u[1] == "fiducial"}),
        "conic_rejects": flight.conic_rejects,
        "imu_gaps": [] if result.imu_gaps is None else result.imu_gaps.tolist(),
        "heading_alignment": None if result.heading_alignment is None else asdict(result.heading_alignment),
    }
    fixes = result.used.get("fiducial", 0) + result.gated.get("fiducial", 0)
    summary["gated_share"] = result.gated.get("fiducial", 0) / max(fixes, 1)
    summary.update(judge_estimate(flight, result.trajectory, summary["gated_share"], result.fixes))
    result.fixes = None  # ~200 MB at 30 minutes, not needed for writing
    with atomic_directory(out, OutputKind.ESTIMATE, force=force) as temporary:
        write_trajectory(temporary / "estimate.csv", result.trajectory)
        atomic_write_text(temporary / "filter.json", json.dumps(summary, indent=1))
    console.print(
        f"wrote {out}/estimate.csv: {len(result.trajectory)} samples, {chosen.value}, {result.runtime:.1f} s; "
        f"used {result.used}, gated {result.gated}"
    )
    warn_heading(result.heading_alignment)
    if summary["status"] == "failed" and not accept_gated:
        console.print(f"[bold red]failed:[/] {summary['diagnosis']} (outputs marked failed; --accept-gated to accept them)")
        raise typer.Exit(code=EXIT_SUSPECT)


def judge_estimate(flight, trajectory, gated_share: float = 0.0, fixes=None) -> dict:
    """``status`` (ok / failed), the share of fixes the estimate cannot explain and, when failed, a
    diagnosis: a run that gated, or cannot explain, more than half of the vision fixes has lost the
    camera, however small its sigmas. ``fixes``: the estimator's own fixes (the UKF's records, the
    smoothers' ``FixTable``), judged as they are instead of made again span by span (12 s of a
    30-minute flight's filter stage)."""
    from fgloc.estimation.measurements import CALIBRATED_FIXES
    from fgloc.estimation.measurements.explained import flight_vision_consistency, vision_consistency

    consistency = (flight_vision_consistency(flight, trajectory, CALIBRATED_FIXES) if fixes is None
                   else vision_consistency(flight, trajectory, fixes))
    share = max(consistency.share, gated_share)
    verdict = {"unexplained_share": consistency.share, "status": "failed" if share > MAX_GATED_SHARE else "ok"}
    if verdict["status"] == "failed":
        verdict["diagnosis"] = (
            f"{share:.0%} of the vision fixes were gated or are unexplained by the estimate: it does not follow the "
            "camera. Likely causes: camera calibration or mount (R_BC) that do not fit, clocks that do not overlap, "
            "or an attitude reference far off (see fgloc info)")
    return verdict


def warn_heading(alignment) -> None:
    """Say so when the AHRS heading was corrected from vision: the same disagreement would come from
    a camera mount (R_BC) turned by that angle, which no estimator can tell apart from it."""
    if alignment is not None and alignment.applied:
        import numpy as np

        console.print(
            f"[bold yellow]warning:[/] the AHRS heading disagrees with the camera by {np.degrees(alignment.offset):+.1f} deg; "
            "corrected as an AHRS heading offset (if the AHRS is right, the camera mount R_BC is off by that much)")


@app.command("evaluate")
@friendly_errors
def evaluate_command(
    out: Path = typer.Argument(..., help="Folder with estimate.csv (from fgloc filter or fgloc smooth)."),
    truth: Path | None = typer.Option(None, "--truth", help="Flight directory with truth.csv."),
    plot: bool = typer.Option(False, "--plot", help="Also write OUT/errors.png (E/N/U error, vision outages shaded)."),
    settle: float = typer.Option(30.0, "--settle", help="Seconds after the start before parameter errors count (s)."),
    reference: Path | None = typer.Option(None, "--reference", help="A reference trajectory (TUM file, or CSV in the flight format) instead of a truth."),
    t_max_diff: float = typer.Option(0.01, "--t-max-diff", help="--reference: largest time difference of a pose pair (s), as evo."),
    t_offset: float = typer.Option(0.0, "--t-offset", help="--reference: added to the estimate's times before pairing (s)."),
    association: str = typer.Option("nearest", "--association", help="--reference: nearest (pair closest poses) or interpolate (resample the denser)."),
    align: str = typer.Option("none", "--align", help="--reference: none, se3 (evo -a) or sim3 (with scale, evo -as)."),
    n_to_align: int | None = typer.Option(None, "--n-to-align", help="--reference: align on the first N pairs (default all)."),
    json_out: Path | None = typer.Option(None, "--json", help="Also write the results to this JSON file."),
) -> None:
    """Print the paper's accuracy table (ME, SD per E/N/U), RMSE, 3D error, NEES with its 95 % band and
    the parameter errors (rope length, dt, t_F) of an estimate against the simulated truth; or, with
    --reference, evo's absolute pose error against a reference trajectory."""
    import json

    import numpy as np
    from rich.table import Table

    from evaluation import metrics
    from evaluation.plots import plot_position_errors
    from evaluation.tables import summarize
    from fgloc.base.atomic import atomic_write_text
    from fgloc.base.errors import FlightFormatError
    from fgloc.base.flight import ESTIMATE_CSV, TRUTH_CSV, load_flight, read_trajectory

    estimate = read_trajectory(out / ESTIMATE_CSV)
    if reference is not None:
        from fgloc.app.reference import evaluate_reference

        evaluate_reference(out / ESTIMATE_CSV, estimate, reference, t_max_diff, t_offset, association, align, n_to_align, json_out, console)
        return
    if truth is None:
        raise FlightFormatError("give --truth FLIGHT (a simulated flight) or --reference FILE (a reference trajectory)")
    flight = load_flight(truth)
    if flight.truth is None:
        raise FlightFormatError("no truth.csv: evaluation needs a simulated flight", file=str(truth / TRUTH_CSV))
    try:
        s = summarize(estimate, flight.truth, settle_time=settle)
    except ValueError as error:
        raise FlightFormatError(f"cannot evaluate: {error}", file=str(out / ESTIMATE_CSV)) from error
    table = Table(title=f"Accuracy of {out / ESTIMATE_CSV} ({s.duration:.0f} s)")
    for name in ("", "East", "North", "Up"):
        table.add_column(name, justify="right")
    table.add_row("ME (m)", *(f"{v:.4f}" for v in s.me))
    table.add_row("SD (m)", *(f"{v:.4f}" for v in s.sd))
    table.add_row("RMSE (m)", *(f"{v:.4f}" for v in s.rmse))
    table.add_row("bias (m)", *(f"{v:+.4f}" for v in s.bias))
    console.print(table)
    consistency = "inside" if s.nees_consistent else "OUTSIDE"
    console.print(
        f"3D error: RMSE {s.rmse_3d:.4f} m, mean {s.mean_3d:.4f} m, max {s.max_3d:.4f} m; attitude {s.rotation_deg:.3f} deg\n"
        f"position NEES {s.nees:.2f} (3 dof; 95 % band [{s.nees_band[0]:.2f}, {s.nees_band[1]:.2f}] for "
        f"{s.nees_samples:.0f} effectively independent samples) -> {consistency}"
    )
    params = Table(title=f"Parameters (error = estimate - truth; max after {settle:g} s)")
    params.add_column("column")
    params.add_column("final error (m)", justify="right")
    params.add_column("max |error| after settle (m)", justify="right")
    for name, value in s.final.items():
        params.add_row(name, f"{value:+.4f}", f"{s.settled_max.get(name, float('nan')):.4f}")
    console.print(params)
    if json_out is not None:
        data = {"estimate": str(out / ESTIMATE_CSV), "truth": str(truth / TRUTH_CSV), "duration": s.duration,
                "me": s.me.tolist(), "sd": s.sd.tolist(), "rmse": s.rmse.tolist(), "bias": s.bias.tolist(), "rmse_3d": s.rmse_3d,
                "mean_3d": s.mean_3d, "max_3d": s.max_3d, "rotation_deg": s.rotation_deg, "nees": s.nees, "nees_band": list(s.nees_band),
                "nees_samples": s.nees_samples, "final": s.final, "settled_max": s.settled_max, "settle": settle}
        from evaluation.comparison import jsonable

        atomic_write_text(json_out, json.dumps(jsonable(data), indent=1) + "\n")
        console.print(f"wrote {json_out}")
    if plot:
        fix_times = np.asarray(flight.conics.t if flight.conics is not None else [])
        info = out / "filter.json"
        if info.is_file():
            fix_times = np.asarray(json.loads(info.read_text()).get("fix_times", fix_times))
        gaps = metrics.outages(fix_times, 0.5, start=float(estimate.t[0]), end=float(estimate.t[-1])) if len(fix_times) else []
        path = plot_position_errors(estimate, flight.truth, out / "errors.png", gaps, title=str(out))
        console.print(f"wrote {path}")


# --- import (fgloc.importers) --------------------------------------------------------------------
@app.command("import")
@friendly_errors
def import_command(
    spec: Path = typer.Argument(..., help="Import spec YAML (docs/real-flights.md): which raw file holds what, units, conventions, time bases."),
    out: Path = typer.Option(..., help="Output flight directory (must be empty unless --force)."),
    force: bool = typer.Option(False, help="Replace an earlier flight directory written by fgloc."),
) -> None:
    """Convert raw logs (CSV exports, ROS bags, PX4 ULog, MP4 chapters) into a flight directory."""
    from rich.table import Table

    from fgloc.app.outputs import check_output
    from fgloc.base.atomic import OutputKind
    from fgloc.importers.build import run_import
    from fgloc.importers.spec import load_spec

    parsed = load_spec(spec)
    inputs = [spec, *(path for source in parsed.sources.values() for path in source.files)]
    check_output(out, OutputKind.FLIGHT, inputs, force)
    report = run_import(spec, out, force=force)
    table = Table("file", "from", "rows", "start (s)", "end (s)", "repeated stamps dropped", "converted")
    for f in report.files:
        table.add_row(f.name, f.source, str(f.rows), f"{f.start:.3f}", f"{f.end:.3f}", str(f.duplicates), f.conversions)
    Console().print(table)
    o = report.origin
    console.print(f"wrote {out} (validated): origin {o.latitude:.7f} {o.longitude:.7f} {o.height:.2f} m, t = 0 at GPS {report.time_zero_gps:.3f} s")


# --- sync (fgloc.estimation.sync, fgloc.app.sync) ---------------------------------------------------
@app.command("sync")
@friendly_errors
def sync_command(
    directory: Path = typer.Argument(..., help="Flight directory with conics.csv (run `fgloc vision` first on video)."),
    out: Path = typer.Option(..., help="Output flight directory: the flight with frame and conic times aligned."),
    max_offset: float = typer.Option(3.0, help="Search window (s, either sign) for the camera clock's offset."),
    lag: float = typer.Option(0.3, help="Time between the frames whose rotations are compared (s)."),
    force: bool = typer.Option(False, help="Replace an earlier flight directory written by fgloc."),
) -> None:
    """Estimate the camera-to-IMU clock offset from the bird's rotation (vision against gyro) and
    write the aligned flight (frames.csv, conics.csv and camera.time_offset shifted)."""
    from fgloc.app.outputs import check_output
    from fgloc.app.sync import run_sync
    from fgloc.base.atomic import OutputKind
    from fgloc.estimation.sync import SyncOptions

    check_output(out, OutputKind.FLIGHT, [directory], force)
    result = run_sync(directory, out, SyncOptions(max_offset=max_offset, lag=lag), force)
    Console().print(
        f"camera clock offset {result.offset:+.4f} s +- {result.std * 1e3:.2f} ms (frame period {result.frame_period * 1e3:.1f} ms), "
        f"contrast {result.contrast:.3f}, halves {result.halves[0]:+.4f} / {result.halves[1]:+.4f} s, {result.pairs} frame pairs"
    )
    console.print(f"wrote {out}: frame and conic times + {result.offset:+.4f} s, camera.time_offset updated")
    if not result.confident:
        console.print("[bold yellow]warning:[/] the offset is not well determined (see docs/real-flights.md, 'Clock alignment'); check it before use")
        raise typer.Exit(code=EXIT_SUSPECT)


# --- calibrate-camera (vision.calibration, fgloc.importers.kalibr) -----------------------------------
@app.command("calibrate-camera")
@friendly_errors
def calibrate_camera_command(
    source: Path = typer.Argument(..., help="Folder of board images, a video of the board, or a Kalibr camchain YAML."),
    out: Path = typer.Option(..., help="camera.yaml to write (flight.yaml's camera section, plus the calibration's evidence)."),
    board: str = typer.Option("chessboard:9x6:0.03", help="KIND:COLUMNSxROWS:SPACING (chessboard inner corners, circles, acircles, rings[:INNER/OUTER]; m)."),
    model: str = typer.Option("pinhole", help="Lens model: pinhole (OpenCV k1 k2 p1 p2 k3) or fisheye (equidistant k1..k4)."),
    step: int = typer.Option(1, help="Use every STEP-th frame of a video (or image of a folder)."),
    fps: float = typer.Option(30.0, help="Frame rate written to the camera section (Hz)."),
    readout: float = typer.Option(0.0, help="Rolling-shutter readout, first to last row (s)."),
    kalibr_camera: str = typer.Option("cam0", help="Camchain import: which camera."),
    imu_body: str = typer.Option("flu", help="Camchain import: the IMU's axes (flu, frd, rfu)."),
) -> None:
    """Calibrate the camera from board views (outlier views rejected, RMS per view, coverage plot
    beside OUT) or import a Kalibr camchain; writes camera.yaml for `fgloc import`."""
    import yaml

    from fgloc.base.atomic import atomic_write_text
    from fgloc.base.errors import CalibrationError
    from fgloc.base.geometry.camera import LensModel

    if source.suffix.lower() in (".yaml", ".yml"):
        from fgloc.importers.conventions import BodyFrame
        from fgloc.importers.kalibr import read_camchain

        try:
            body = BodyFrame(imu_body)
        except ValueError:
            raise CalibrationError(f"--imu-body {imu_body!r} is not one of {[b.value for b in BodyFrame]}") from None
        document = read_camchain(source, kalibr_camera, body, fps)
        atomic_write_text(out, yaml.safe_dump(document, sort_keys=False))
        console.print(f"wrote {out} from the Kalibr camchain {source} ({kalibr_camera})")
        return
    from rich.table import Table

    from vision.calibration import calibrate_source, camera_document, coverage_plot, parse_board

    try:
        lens = LensModel(model)
    except ValueError:
        raise CalibrationError(f"--model {model!r} is not one of {[m.value for m in LensModel]}") from None
    result = calibrate_source(source, parse_board(board), lens, step)
    atomic_write_text(out, yaml.safe_dump(camera_document(result, fps, readout), sort_keys=False))
    plot = out.with_name(out.stem + "_coverage.png")
    coverage_plot(result, plot)
    table = Table("view", "RMS (px)", "kept")
    for view in result.views:
        table.add_row(view.name, f"{view.rms:.3f}", "yes" if view.kept else "[red]rejected[/]")
    Console().print(table)
    K = result.K
    console.print(f"wrote {out} and {plot}: {lens.value}, fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f} px, "
                  f"RMS {result.rms:.3f} px over {sum(v.kept for v in result.views)} of {len(result.views)} views")
# --- export (fgloc.app.export) ------------------------------------------------------------------
@app.command("export")
@friendly_errors
def export_command(
    run: Path = typer.Argument(..., help="Folder with estimate.csv, a comparison folder (with --method) or a trajectory CSV."),
    format: str = typer.Option(..., "--format", help="tum, kitti, csv, geodetic, geojson or kml."),
    out: Path = typer.Option(..., "--out", help="Output file (written atomically)."),
    at: Path | None = typer.Option(None, "--at", help="CSV with a column t: the estimate at these times (e.g. the magnetometer's)."),
    flight: Path | None = typer.Option(None, "--flight", help="Flight directory: flight.yaml's origin, vision outages for --at."),
    method: str | None = typer.Option(None, "--method", help="Which estimate of a comparison folder (ukf, fixed-lag, batch)."),
    lever_arm: str | None = typer.Option(None, "--lever-arm", help="The sensor's position on the bird, x,y,z in L (m)."),
    point_interval: float = typer.Option(1.0, "--point-interval", help="GeoJSON/KML: seconds between points with sigmas."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file."),
) -> None:
    """Write an estimate as TUM or KITTI (evo), CSV, geodetic CSV, GeoJSON or KML; with --at at
    arbitrary times (interpolated with the bird's motion, sigmas interpolated, samples flagged)."""
    from fgloc.app.export import ExportRequest, export
    from fgloc.base.errors import FlightFormatError
    from fgloc.base.flight.exchange import ExportFormat

    try:
        chosen = ExportFormat(format)
    except ValueError as error:
        raise FlightFormatError(f"--format {format!r}: use one of {[f.value for f in ExportFormat]}") from error
    arm = None
    if lever_arm is not None:
        try:
            arm = tuple(float(v) for v in lever_arm.split(","))
        except ValueError:
            arm = ()
        if len(arm) != 3:
            raise FlightFormatError(f"--lever-arm {lever_arm!r}: give three numbers x,y,z in metres")
    result = export(ExportRequest(run, chosen, out, at, flight, method, arm, point_interval, force))
    counts = "" if result.counts is None else " (" + ", ".join(f"{v} {k}" for k, v in result.counts.items() if v) + ")"
    console.print(f"wrote {result.out}: {result.rows} rows, {chosen.value}, from {result.source}{counts}")
    for note in result.notes:
        console.print(f"[bold yellow]note:[/] {note}")


# --- plan (fgloc.app.plan) ---------------------------------------------------------------------
@app.command("plan")
@friendly_errors
def plan_command(
    scenario: str = typer.Argument(..., help="Built-in scenario, scenario YAML file, or a flight directory already flown."),
    out: Path = typer.Option(..., "--out", help="Output folder: plan.csv, windows.csv, plan.json, plan.md, plan.png."),
    duration: float | None = typer.Option(None, "--duration", help="Survey duration (s) after any manoeuvre (default: the scenario's)."),
    seed: int | None = typer.Option(None, "--seed", help="Seed of the simulated planned flight (default: the scenario's)."),
    manoeuvre: str = typer.Option("none", "--manoeuvre", help="Calibration manoeuvre flown first: none, zigzag, figure-eight or wobble."),
    speed: float = typer.Option(4.0, "--speed", help="Zig-zag / figure-eight speed (m/s): sets its bank and swing."),
    repeats: int = typer.Option(2, "--repeats", help="Manoeuvre cycles (zig-zag left-right cycles, figure-eight pairs of circles, wobble circles)."),
    bank: float = typer.Option(12.0, "--bank", help="Wobble: the UAV's tilt (deg) at full amplitude (sets the circles' radius)."),
    period: float = typer.Option(2.0, "--period", help="Wobble: seconds per circle (well under the pendulum's period)."),
    calibrate: bool = typer.Option(False, "--calibrate", help="Size the manoeuvre (--manoeuvre kind) to reach --target-sigma."),
    target_sigma: float = typer.Option(0.005, "--target-sigma", help="With --calibrate: one-sigma (m) of l and every dt axis to reach."),
    max_swing: float = typer.Option(30.0, "--max-swing", help="With --calibrate: largest rope swing from the vertical (deg)."),
    max_extra: float = typer.Option(60.0, "--max-extra", help="With --calibrate: most extra flight time (s) for the manoeuvre."),
    window: float = typer.Option(10.0, "--window", help="Observability window (s)."),
    step: float = typer.Option(1.0, "--step", help="Seconds between plan.csv rows."),
    keyframe_stride: int = typer.Option(1, "--keyframe-stride", help="Every n-th camera frame a keyframe (faster, checked in docs/planning.md)."),
    force: bool = typer.Option(False, "--force", help="Replace an earlier plan in --out."),
) -> None:
    """Predict, before the flight, the batch's one-sigma of the bird's position and of l, dt, t_F over
    time (the Cramer-Rao bound of the planned flight), the weakest parameter directions, the
    observability of sliding windows and the rope's excitation; optionally size a calibration
    manoeuvre flown first."""
    from fgloc.app.plan import (PlanOptions, is_flight_directory, plan_directory, plan_scenario, size_manoeuvre, tuned_manoeuvre,
                                wobble_manoeuvre, write_plan)
    from fgloc.base.errors import SimulationError
    from fgloc.sim.paths import Manoeuvre, ManoeuvreKind
    from fgloc.sim.scenarios import load_scenario

    try:
        kind = ManoeuvreKind(manoeuvre)
    except ValueError as error:
        raise SimulationError(f"--manoeuvre {manoeuvre!r}: use one of {[k.value for k in ManoeuvreKind]}") from error
    if step <= 0 or window <= 0 or keyframe_stride < 1 or repeats < 0 or speed <= 0 or period <= 0 or not 0 < bank < 45:
        raise SimulationError("--step, --window, --speed and --period must be positive, --bank in (0, 45) deg, "
                              "--keyframe-stride and --repeats at least 1 and 0")
    options = PlanOptions(duration=duration, seed=seed, step=step, window=window, keyframe_stride=keyframe_stride)
    trials = None
    if is_flight_directory(scenario):
        if kind is not ManoeuvreKind.NONE or calibrate:
            raise SimulationError("a flight already flown cannot be given a manoeuvre: plan its scenario instead")
        plan = plan_directory(scenario, options)
        inputs = (scenario,)
    else:
        chosen = load_scenario(scenario)
        chosen_manoeuvre = Manoeuvre()
        if calibrate:
            if kind is ManoeuvreKind.NONE:
                raise SimulationError("--calibrate needs --manoeuvre zigzag, figure-eight or wobble")
            chosen_manoeuvre, trials = size_manoeuvre(chosen, kind, target_sigma, max_swing, max_extra, seed=seed, options=options,
                                                      period=period)
            for t in trials:
                size = (f"{t.manoeuvre.repeats} circles at {t.manoeuvre.bank_deg():.0f} deg bank" if kind is ManoeuvreKind.WOBBLE
                        else f"{t.manoeuvre.repeats} x at {t.manoeuvre.speed:.1f} m/s")
                console.print(f"trial: {size} ({t.extra_s:.1f} s): "
                              f"sigma l {100 * t.sigma_rope_length:.2f} cm, dt {100 * t.sigma_dt:.2f} cm, swing {t.max_swing_deg:.1f} deg"
                              f"{' - meets the target' if t.met else ''}")
            if chosen_manoeuvre is None:
                floor = trials[-1].rope_floor if trials else float("nan")
                why = (f"the rope length cannot get below {100 * floor:.2f} cm with these priors (the markers' z: measure them better)"
                       if floor > target_sigma else "see the trials above")
                raise SimulationError(f"no {kind.value} within {max_extra:.0f} s and {max_swing:.0f} deg of swing reaches "
                                      f"{100 * target_sigma:.2f} cm: {why}")
        elif kind is ManoeuvreKind.WOBBLE:
            chosen_manoeuvre = wobble_manoeuvre(bank, period, repeats)
        elif kind is not ManoeuvreKind.NONE:
            chosen_manoeuvre = tuned_manoeuvre(kind, speed, repeats, chosen.rope_length)
        from dataclasses import replace

        plan = plan_scenario(chosen, replace(options, manoeuvre=chosen_manoeuvre))
        inputs = ()
    written = write_plan(plan, out, force=force, trials=trials, inputs=inputs)
    final = plan.final()
    console.print(f"wrote {written}: {plan.duration:.0f} s planned; at the end sigma l {100 * final['sigma_rope_length']:.2f} cm, "
                  f"dt_z {100 * final['sigma_dt_z']:.2f} cm; weakest {plan.directions[0].label} "
                  f"({100 * plan.directions[0].sigma:.2f} cm, prior {100 * plan.directions[0].prior_sigma:.2f} cm); "
                  f"CPU {sum(plan.cpu.values()):.1f} s")
