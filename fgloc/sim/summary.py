"""Summaries and plots of flights: ``fgloc info`` and ``fgloc simulate --plot``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fgloc.base.errors import InconsistentFlightError
from fgloc.base.flight import Flight, Ring, load_flight
from fgloc.base.flight.consistency import check_flight

if TYPE_CHECKING:  # the simulator imports this module's users, not the other way round
    from fgloc.sim.simulator import Simulation


@dataclass(frozen=True)
class FileRate:
    """One time series file: rows, time span (s) and median rate (Hz)."""

    name: str
    rows: int
    start: float
    end: float
    rate: float


@dataclass(frozen=True)
class FlightSummary:
    """What ``fgloc info`` prints."""

    directory: str
    duration: float
    files: tuple[FileRate, ...]
    marker_visibility: dict[int, float]  # share of frames with both rings of the marker
    rope_length: float
    true_rope_length: float | None
    scenario: str | None
    seed: int | None
    perfect: bool | None
    conic_rejects: dict[str, int]  # conic rows dropped on reading, per reason
    consistency: str | None  # why the files do not fit together, None when they do


def _rate(name: str, t: np.ndarray) -> FileRate:
    steps = np.diff(np.unique(t))
    rate = float(1.0 / np.median(steps)) if len(steps) else float("nan")
    return FileRate(name, int(len(t)), float(t[0]), float(t[-1]), rate)


def summarize_flight(flight: Flight) -> FlightSummary:
    """Durations, rates, marker visibility and provenance of a loaded flight."""
    files = [_rate("master.csv", flight.master.t), _rate("imu.csv", flight.imu.t), _rate("ahrs.csv", flight.ahrs.t)]
    if flight.frames is not None:
        files.append(_rate("frames.csv", flight.frames.t))
    visibility: dict[int, float] = {}
    if flight.conics is not None and len(flight.conics):
        files.append(_rate("conics.csv", flight.conics.t))
    if flight.truth is not None:
        files.append(_rate("truth.csv", flight.truth.t))
    n_frames = len(flight.frames) if flight.frames is not None else len(np.unique(flight.conics.frame)) if flight.conics is not None else 0
    for marker_id in flight.config.marker_ids:
        if flight.conics is None or n_frames == 0:
            visibility[marker_id] = 0.0
            continue
        mine = flight.conics.marker == marker_id
        outer = set(flight.conics.frame[mine & (flight.conics.ring == Ring.OUTER.value)].tolist())
        inner = set(flight.conics.frame[mine & (flight.conics.ring == Ring.INNER.value)].tolist())
        visibility[marker_id] = len(outer & inner) / n_frames
    meta = flight.config.metadata
    true_length = None
    if flight.truth is not None and "rope_length" in flight.truth.columns:
        true_length = float(np.median(flight.truth.columns["rope_length"]))
    return FlightSummary(
        conic_rejects=dict(flight.conic_rejects),
        consistency=_consistency(flight),
        directory=str(flight.directory) if flight.directory else "",
        duration=float(flight.end - flight.start),
        files=tuple(files),
        marker_visibility=visibility,
        rope_length=float(flight.config.rope.length),
        true_rope_length=true_length,
        scenario=meta.get("scenario"),
        seed=meta.get("seed"),
        perfect=meta.get("perfect"),
    )


def _consistency(flight: Flight) -> str | None:
    try:
        check_flight(flight)
    except InconsistentFlightError as error:
        return str(error)
    return None


def summarize_directory(directory: Path | str) -> FlightSummary:
    """:func:`summarize_flight` of a flight directory (validated by :func:`load_flight`)."""
    return summarize_flight(load_flight(directory))


def plot_simulation(simulation: "Simulation", path: Path | str) -> None:
    """PNG of the UAV and bird paths (plan view and height) and the rope's swing angle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = simulation.flight.truth
    master = simulation.flight.master
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    ax = axes[0]
    ax.plot(master.position[:, 0], master.position[:, 1], color="tab:purple", lw=1.0, label="UAV (GNSS/INS)")
    ax.plot(truth.position[:, 0], truth.position[:, 1], color="tab:green", lw=1.0, label="bird (truth)")
    ax.set_xlabel("East (m)")
    ax.set_ylabel("North (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best")
    ax.set_title(f"{simulation.scenario.name}, seed {simulation.seed}")
    ax = axes[1]
    ax.plot(master.t, master.position[:, 2], color="tab:purple", lw=1.0, label="UAV")
    ax.plot(truth.t, truth.position[:, 2], color="tab:green", lw=1.0, label="bird")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("Up (m)")
    ax.legend(loc="best")
    ax = axes[2]
    ax.plot(truth.t, np.degrees(truth.columns["swing"]), color="tab:orange", lw=1.0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("rope swing from vertical (deg)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
