"""``fgloc evaluate RUN --reference FILE``: an estimate against a reference trajectory that is not
a simulated truth (:mod:`evaluation.reference`), printed as evo prints it and saved to a JSON."""

from __future__ import annotations

import json
from pathlib import Path

from fgloc.base.atomic import atomic_write_text
from fgloc.base.errors import FlightFormatError
from fgloc.base.flight import Trajectory, read_trajectory
from fgloc.base.flight.exchange import read_tum


def read_reference(path: Path) -> Trajectory:
    """A reference trajectory: a CSV in the flight format's trajectory columns (``.csv``) or a TUM
    file (anything else)."""
    return read_trajectory(path) if path.suffix.lower() == ".csv" else read_tum(path)


def evaluate_reference(estimate_path: Path, estimate: Trajectory, reference_path: Path, t_max_diff: float, t_offset: float,
                       association: str, align: str, n_to_align: int | None, json_out: Path | None, console) -> dict:
    """Pair, align and score ``estimate`` against the reference file; print the statistics on
    ``console`` (a rich Console), write them to ``json_out`` when given, and return them."""
    from rich.table import Table

    from evaluation.comparison import jsonable
    from evaluation.reference import Alignment, Association, ReferenceOptions, evaluate_against_reference, reference_to_dict

    try:
        options = ReferenceOptions(t_max_diff, t_offset, Association(association), Alignment(align), n_to_align)
    except ValueError as error:
        raise FlightFormatError(f"{error}: --association is one of {[a.value for a in Association]}, --align one of {[a.value for a in Alignment]}") from error
    if t_max_diff <= 0.0:
        raise FlightFormatError(f"--t-max-diff must be positive, got {t_max_diff}")
    reference = read_reference(reference_path)
    try:
        result = evaluate_against_reference(estimate, reference, options)
    except ValueError as error:
        raise FlightFormatError(f"cannot evaluate against the reference: {error}", file=str(reference_path)) from error
    data = {"estimate": str(estimate_path), "reference": str(reference_path), **reference_to_dict(result)}
    table = Table(title=f"APE of {estimate_path} against {reference_path.name} ({result.pairs} pairs, alignment {align})")
    for name in ("", "rmse", "mean", "median", "std", "min", "max"):
        table.add_column(name, justify="right")
    table.add_row("translation (m)", *(f"{result.statistics[k]:.6f}" for k in ("rmse", "mean", "median", "std", "min", "max")))
    table.add_row("rotation (deg)", *(f"{result.rotation_statistics[k]:.4f}" for k in ("rmse", "mean", "median", "std", "min", "max")))
    console.print(table)
    console.print("RMSE East / North / Up (m): " + " / ".join(f"{v:.6f}" for v in result.rmse_axes)
                  + (f"; scale {result.scale:.6f}" if options.alignment is Alignment.SIM3 else ""))
    if json_out is not None:
        atomic_write_text(json_out, json.dumps(jsonable(data), indent=1) + "\n")
        console.print(f"wrote {json_out}")
    return data
