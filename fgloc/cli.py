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
