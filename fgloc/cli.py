"""The ``fgloc`` command line: a thin typer layer over the library.

Each command parses its options, calls one library function and prints with rich. Library errors
(:class:`fgloc.errors.FglocError`) become a one-line message and exit code 2, never a traceback.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Callable

import typer
from rich.console import Console

from fgloc.errors import FglocError

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Visual cooperative localization of a slung magnetometer bird.")
console = Console(stderr=True)


def friendly_errors(command: Callable) -> Callable:
    """Turn fgloc's typed errors into a clear message and exit code 2."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except FglocError as error:
            console.print(f"[bold red]error:[/] {error}")
            raise typer.Exit(code=2) from error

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
    perfect: bool = typer.Option(False, help="No sensor noise, biases, offsets or misalignments."),
    plot: bool = typer.Option(False, help="Write simulation.png: both paths and the swing angle."),
    force: bool = typer.Option(False, help="Overwrite a non-empty output directory."),
) -> None:
    """Simulate a survey flight into a flight directory (conic level; images with --render)."""
    import importlib

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from fgloc.errors import SimulationError
    from fgloc.flight import atomic_directory
    from fgloc.sim import simulate as run_simulation
    from fgloc.sim import write_simulation_files
    from fgloc.sim.summary import plot_simulation

    render_flight = None
    if render:
        try:
            render_flight = importlib.import_module("fgloc.sim.render").render_flight
        except (ImportError, AttributeError) as error:
            raise SimulationError(f"--render needs fgloc.sim.render.render_flight, which is not available ({error})") from error
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn())
    with atomic_directory(out, force=force) as temporary, Progress(*columns, console=console) as bar:
        task = bar.add_task("simulating", total=1.0)
        simulation = run_simulation(scenario, seed=seed, duration=duration, perfect=perfect, progress=lambda f: bar.update(task, completed=f))
        write_simulation_files(simulation, temporary)
        if plot:
            plot_simulation(simulation, temporary / "simulation.png")
        if render_flight is not None:
            task = bar.add_task("rendering", total=1.0)
            render_flight(simulation.world, simulation.flight, temporary, lambda f: bar.update(task, completed=f))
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


# --- detect-ellipses (vision.ellipse) ---------------------------------------------------------
@app.command("detect-ellipses")
@friendly_errors
def detect_ellipses_command(
    image: Path = typer.Argument(..., help="An image file (grayscale or colour)."),
    out: Path | None = typer.Option(None, help="Write a PNG with the detected ellipses drawn."),
) -> None:
    """Detect ellipses (ring-marker edges) in an image, print a table and optionally draw them."""
    import cv2
    import numpy as np
    from rich.table import Table

    from fgloc.errors import FlightFormatError
    from vision.ellipse import Polarity, detect_ellipses, pair_rings

    picture = cv2.imread(str(image), cv2.IMREAD_UNCHANGED)
    if picture is None:
        raise FlightFormatError("cannot read the image (missing or not an image)", file=str(image))
    found = detect_ellipses(picture)
    marker_of = {id(e): k for k, pair in enumerate(pair_rings(found)) for e in (pair.outer, pair.inner)}
    table = Table(title=f"{len(found)} ellipses in {image.name}")
    for name in ("#", "centre u", "centre v", "semi-major", "semi-minor", "angle deg", "score", "inside", "marker"):
        table.add_column(name, justify="right")
    for k, e in enumerate(found):
        inside = "dark" if e.polarity is Polarity.DARK_INSIDE else "bright"
        marker = str(marker_of.get(id(e), "-"))
        table.add_row(str(k), f"{e.center[0]:.2f}", f"{e.center[1]:.2f}", f"{e.axes[0]:.2f}", f"{e.axes[1]:.2f}", f"{np.degrees(e.angle):.1f}", f"{e.score:.2f}", inside, marker)
    Console(width=120).print(table)
    if out is not None:
        canvas = picture if picture.ndim == 3 else cv2.cvtColor(picture, cv2.COLOR_GRAY2BGR)
        canvas = np.ascontiguousarray(canvas[:, :, :3]).astype(np.uint8)
        for e in found:
            colour = (0, 0, 255) if e.polarity is Polarity.DARK_INSIDE else (0, 200, 0)
            box = ((e.center[0], e.center[1]), (2 * e.axes[0], 2 * e.axes[1]), float(np.degrees(e.angle)))
            cv2.ellipse(canvas, box, colour, 1, cv2.LINE_AA)
            cv2.drawMarker(canvas, (int(round(e.center[0])), int(round(e.center[1]))), colour, cv2.MARKER_CROSS, 5, 1)
        if not cv2.imwrite(str(out), canvas):
            raise FlightFormatError("cannot write the drawing", file=str(out))
        console.print(f"wrote {out}")


# --- compare (fgloc.pipeline) ----------------------------------------------------------------
@app.command()
@friendly_errors
def compare(
    directory: Path = typer.Argument(..., help="Flight directory (conics.csv, or a video for the vision pipeline)."),
    out: Path = typer.Option(..., help="Report folder; replaced whole on success, left as it was on failure."),
    measurement: str = typer.Option("position", help="Smoothers' vision factor: position (marker fixes) or conic."),
    video: bool | None = typer.Option(None, "--video/--no-video", help="Run the vision pipeline on the flight's video first (default: when it has one)."),
    methods: str = typer.Option("ukf,fixed-lag,batch", help="Comma-separated methods: ukf, fixed-lag, batch."),
    force: bool = typer.Option(False, help="Replace a non-empty OUT that is not a previous comparison."),
) -> None:
    """Run the UKF, fixed-lag and batch smoothers on one flight's conics, evaluate them against the
    truth and write OUT/report.md, OUT/report.html and OUT/<method>/estimate.csv."""
    from fgloc.pipeline import print_comparison, run_compare_with_progress

    result = run_compare_with_progress(
        directory, out, console, methods=[m.strip() for m in methods.split(",") if m.strip()],
        measurement=measurement, use_video="auto" if video is None else video, force=force,
    )
    print_comparison(result, Console())


# --- demo (fgloc.sim + fgloc.pipeline) -------------------------------------------------------
@app.command()
@friendly_errors
def demo(
    out: Path = typer.Option(Path("demo"), help="Demo folder: OUT/flight (simulated) and OUT/report."),
    duration: float = typer.Option(90.0, help="Seconds of flight2 to simulate."),
    seed: int | None = typer.Option(None, help="Random seed (default: the scenario's)."),
    video: bool = typer.Option(False, "--video/--no-video", help="Render the camera video and run the vision pipeline (slow)."),
    measurement: str = typer.Option("position", help="Smoothers' vision factor: position or conic."),
    force: bool = typer.Option(False, help="Use a non-empty OUT that is not a previous demo."),
) -> None:
    """Simulate flight2 into OUT/flight, compare filter and smoothers into OUT/report, print the table."""
    from fgloc.pipeline import print_comparison, run_compare_with_progress, simulate_demo_flight

    flight = simulate_demo_flight(out, console, duration=duration, seed=seed, video=video, force=force)
    result = run_compare_with_progress(flight, out / "report", console, measurement=measurement, use_video=video, force=True)
    print_comparison(result, Console())
