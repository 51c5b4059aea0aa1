"""``fgloc export``: an estimate in the formats other tools read, at its own samples or at a survey
sensor's times (``--at``), written atomically to one file.

RUN is a folder with estimate.csv (``fgloc filter``/``smooth``), a comparison folder (``fgloc
compare``; ``method`` picks the estimate, its summary names the flight) or a trajectory CSV file
(estimate.csv or truth.csv). The flight directory gives the geodetic origin (flight.yaml) and the
vision outages (conics.csv) that ``--at`` flags.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evaluation.comparison import SUMMARY_JSON
from fgloc.base.atomic import atomic_write_text
from fgloc.base.errors import FlightFormatError, OutputExistsError, OutputOverlapsInputError
from fgloc.base.flight import ESTIMATE_CSV, Flight, Trajectory, load_flight, read_trajectory
from fgloc.base.flight.exchange import ExportFormat, csv_text, geodetic_text, geojson_text, kitti_text, kml_text, read_times, tum_text
from fgloc.base.flight.survey import SurveySamples, samples_at


@dataclass(frozen=True)
class ExportRequest:
    """What to export: ``run`` (see the module docstring), ``format``, ``out`` (a file), the times
    file of ``--at``, the flight directory (None: the comparison's, when RUN is one), the
    comparison's ``method``, the sensor's ``lever_arm`` in L (m), GeoJSON/KML point spacing (s) and
    whether an existing ``out`` may be replaced."""

    run: Path
    format: ExportFormat
    out: Path
    at: Path | None = None
    flight: Path | None = None
    method: str | None = None
    lever_arm: tuple[float, float, float] | None = None
    point_interval: float = 1.0
    force: bool = False


@dataclass(frozen=True)
class ExportResult:
    """What was written: the file, its rows, the estimate file it came from, sample counts per
    status (with ``--at``) and notes for the user."""

    out: Path
    rows: int
    source: Path
    counts: dict[str, int] | None
    notes: tuple[str, ...]


def locate_estimate(run: Path, method: str | None) -> tuple[Path, Path | None]:
    """The estimate file of RUN and the flight directory RUN names (a comparison's), if any."""
    if run.is_file():
        return run, None
    if not run.is_dir():
        raise FlightFormatError("no such file or folder", file=str(run))
    if (run / ESTIMATE_CSV).is_file() and method is None:
        return run / ESTIMATE_CSV, None
    summary = run / SUMMARY_JSON
    if summary.is_file():
        try:
            data = json.loads(summary.read_text())
        except json.JSONDecodeError as error:
            raise FlightFormatError(f"not valid JSON ({error})", file=str(summary)) from error
        names = [r["name"] for r in data.get("runs", []) if (run / r["name"] / ESTIMATE_CSV).is_file()]
        if method is None or method not in names:
            raise FlightFormatError(f"a comparison folder: choose the estimate with --method ({', '.join(names) or 'none written'})", file=str(summary))
        flight = data.get("flight")
        return run / method / ESTIMATE_CSV, None if flight is None else Path(flight)
    raise FlightFormatError(f"no {ESTIMATE_CSV} (not an estimate, a comparison or a trajectory file)", file=str(run))


def _check_out(out: Path, inputs: list[Path], force: bool) -> None:
    resolved = out.expanduser().resolve()
    for source in inputs:
        source = source.expanduser().resolve()
        if resolved == source or resolved in source.parents:
            raise OutputOverlapsInputError(f"--out {out} {'is' if resolved == source else 'holds'} the input {source}")
    if out.is_dir():
        raise OutputExistsError(f"--out {out} is a folder; export writes one file")
    if out.exists() and not force:
        raise OutputExistsError(f"--out {out} exists (use --force to replace it)")


def export(request: ExportRequest) -> ExportResult:
    """Read the estimate (and the flight when the format or ``--at`` needs it), resample, render the
    format and write ``out`` atomically. Raises :class:`FlightFormatError` for unreadable inputs or a
    missing flight, :class:`OutputExistsError`/:class:`OutputOverlapsInputError` for a bad ``out``."""
    source, named_flight = locate_estimate(request.run, request.method)
    flight_dir = request.flight or named_flight
    inputs = [source] + ([request.at] if request.at else []) + ([flight_dir] if flight_dir else [])
    _check_out(request.out, inputs, request.force)
    estimate = read_trajectory(source)
    notes: list[str] = []
    flight: Flight | None = None
    if flight_dir is not None:
        flight = load_flight(flight_dir)
    elif request.format.needs_origin:
        raise FlightFormatError(f"--format {request.format.value} needs the flight's origin: give --flight DIR (its flight.yaml)", file=str(source))
    data: SurveySamples | Trajectory = estimate
    counts = None
    if request.at is not None or request.lever_arm is not None:
        times = read_times(request.at) if request.at is not None else estimate.t
        outages: list[tuple[float, float]] = []
        if flight is not None:
            from fgloc.app.pipeline import vision_outages

            outages = vision_outages(flight)
        else:
            notes.append("no --flight: samples in vision outages are not flagged")
        data = samples_at(estimate, times, outages, None if request.lever_arm is None else np.asarray(request.lever_arm, float))
        counts = data.counts()
        if request.lever_arm is not None and not data.lever_arm_attitude_sigma:
            notes.append("the estimate has no rotation sigmas (std_roll/pitch/yaw): the lever arm's attitude share is not in the sigmas")
    name = f"{source.parent.name}/{source.name}"
    origin = None if flight is None else flight.config.origin
    fmt = request.format
    if fmt is ExportFormat.TUM:
        text = tum_text(data.trajectory if isinstance(data, SurveySamples) else data)
    elif fmt is ExportFormat.KITTI:
        text = kitti_text(data.trajectory if isinstance(data, SurveySamples) else data)
    elif fmt is ExportFormat.CSV:
        text = csv_text(data)
    elif fmt is ExportFormat.GEODETIC:
        text = geodetic_text(data, origin)
    elif fmt is ExportFormat.GEOJSON:
        text = geojson_text(data, origin, name, request.point_interval)
    else:
        text = kml_text(data, origin, name, request.point_interval)
    atomic_write_text(request.out, text)
    rows = len(data.trajectory) if isinstance(data, SurveySamples) else len(data)
    return ExportResult(request.out, rows, source, counts, tuple(notes))
