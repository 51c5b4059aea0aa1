"""The visual processing module (paper §III-A): a flight directory's frames -> ring conics.

Per frame: decode (:mod:`vision.video`, in a background thread), downscale (e.g. 2704 x 1520 ->
676 x 380), then the per-frame state machine of :mod:`vision.processor`: correlation trackers on
the downscaled frame, ring measurement at full resolution (:mod:`vision.ring_detection`),
proposals for the markers not tracked and identities from the flight geometry. Conics are in
undistorted full-image pixels (edge points are undistorted before fitting), one row per (frame,
marker, ring), ``source`` "detect" (found by proposal) or "track".
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Sequence

import cv2
import numpy as np

from fgloc.base.errors import EstimationError, FlightFormatError
from fgloc.base.flight import FRAMES_CSV, ConicSeries, FrameIndex, Ring, load_flight
from vision.processor import VisionProcessor
from vision.proposals import Proposer
from vision.tracking import TRACKER_NAMES, LayoutPredictor
from vision.types import FrameRecord, MarkerFix, PipelineConfig, Source, Stage, VisionStats
from vision.video import iterate_frames, take_inventory

Progress = Callable[[int, int], None]
PREVIOUS_CONICS_CSV = "conics.previous.csv"


class _ConicRows:
    """The conics.csv rows of a run, collected frame by frame."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.frame: list[int] = []
        self.marker: list[int] = []
        self.ring: list[str] = []
        self.coefficients: list[list[float]] = []
        self.score: list[float] = []
        self.source: list[str] = []
        self.covariance: list[np.ndarray] = []

    def add(self, t: float, frame: int, marker: int, fix: MarkerFix) -> None:
        """One row per measured ring edge of a marker's fix, the conic at unit Frobenius norm."""
        detection = fix.detection
        rings = ((Ring.OUTER, detection.outer, detection.outer_covariance), (Ring.INNER, detection.inner, detection.inner_covariance))
        for ring, conic, covariance in rings:
            if conic is None or (ring is Ring.OUTER and not detection.outer_published):
                continue
            # theta (and so its covariance) does not depend on the conic's scale.
            self.covariance.append(np.full((5, 5), np.nan) if covariance is None else covariance)
            C = conic / np.linalg.norm(conic)
            self.t.append(t)
            self.frame.append(frame)
            self.marker.append(marker)
            self.ring.append(ring.value)
            self.coefficients.append([C[0, 0], C[0, 1], C[1, 1], C[0, 2], C[1, 2], C[2, 2]])
            self.score.append(detection.score)
            self.source.append(fix.source.value)

    def series(self) -> ConicSeries:
        return ConicSeries(
            np.asarray(self.t, float),
            np.asarray(self.frame, int),
            np.asarray(self.marker, int),
            np.asarray(self.ring, dtype=object).astype(str),
            np.asarray(self.coefficients, float).reshape(-1, 6),
            np.asarray(self.score, float),
            np.asarray(self.source, dtype=object),
            np.asarray(self.covariance, float).reshape(-1, 5, 5),
        )


def _rows_to_process(directory: Path, frames: FrameIndex, rows: Sequence[int] | None, settings: PipelineConfig, stats: VisionStats) -> list[int] | None:
    """The frames.csv rows to decode (None: all), after checking that the frames source holds the
    frames frames.csv lists: a disagreement fails, or with ``allow_frame_mismatch`` keeps the rows
    the source has and records a warning listing them."""
    inventory = take_inventory(directory, frames)
    if inventory.consistent:
        return None if rows is None else list(rows)
    if not settings.allow_frame_mismatch:
        raise inventory.error()
    available = set(inventory.available)
    kept = [r for r in (range(len(frames)) if rows is None else rows) if r in available]
    stats.warnings.append(inventory.warning(sorted(kept), frames))
    return kept


def run_vision(
    flight_directory: Path | str,
    progress: Progress | None = None,
    settings: PipelineConfig = PipelineConfig(),
    rows: Sequence[int] | None = None,
    proposer: Proposer | None = None,
    detector: Callable | None = None,
    on_frame: Callable[[np.ndarray, float, int, object], None] | None = None,
) -> tuple[ConicSeries, VisionStats]:
    """Extract ring conics from a flight directory's frames (video.mp4, or images/ per
    frames.csv). Returns the conics (undistorted full-image pixels, ``source`` "detect" or
    "track") and run statistics with per-frame records. ``progress(done, total)`` is called after
    each frame; ``rows`` restricts the run to those frames.csv rows (a segment). Raises
    :class:`fgloc.base.errors.InconsistentFlightError` when the video or image folder does not
    hold the frames frames.csv lists (see :attr:`PipelineConfig.allow_frame_mismatch`).
    ``on_frame(image, t, frame, result)`` sees each full-resolution frame and its
    :class:`vision.types.FrameResult` (the overlay of :mod:`vision.overlay`)."""
    if settings.tracker not in TRACKER_NAMES:  # refused before the work, not at the first tracked marker
        raise EstimationError(f"tracker {settings.tracker!r}: use one of {list(TRACKER_NAMES)}")
    directory = Path(flight_directory)
    flight = load_flight(directory, conics_file="__none__")
    if flight.frames is None:
        raise FlightFormatError("file is missing (no frames to process)", file=str(directory / FRAMES_CSV))
    frames = flight.frames
    stats = VisionStats()
    rows = _rows_to_process(directory, frames, rows, settings, stats)
    cv2.setNumThreads(settings.threads)
    layout = LayoutPredictor(flight.config, flight.master, flight.ahrs)
    processor = VisionProcessor(flight.config, layout, settings, proposer, detector)
    total = len(frames) if rows is None else len(rows)
    conics = _ConicRows()
    start = time.perf_counter()
    for done, decoded in enumerate(iterate_frames(directory, settings.downscale, rows), start=1):
        stats.stage_seconds[Stage.DECODE.value] += decoded.decode_seconds
        t = float(frames.t[decoded.row])
        frame = int(frames.frame[decoded.row])
        result = processor.process(decoded.full, decoded.small, t)
        if on_frame is not None:
            on_frame(decoded.full, t, frame, result)
        stats.records.append(FrameRecord(decoded.row, frame, t, result.regions))
        if any(r.source is Source.DETECT for r in result.regions):
            stats.detection_frames += 1
        for marker in sorted(result.fixes):
            fix = result.fixes[marker]
            stats.tracked_markers += fix.source is Source.TRACK
            stats.detected_markers += fix.source is Source.DETECT
            conics.add(t, frame, marker, fix)
        stats.frames = done
        if progress is not None:
            progress(done, total)
    stats.seconds = time.perf_counter() - start
    stats.stage_seconds.update(processor.timing)
    return conics.series(), stats


def write_conics(directory: Path | str, conics: ConicSeries) -> Path:
    """Write DIR/conics.csv atomically, keeping an existing one as conics.previous.csv."""
    from fgloc.base.flight import CONICS_CSV, atomic_write_bytes, atomic_write_csv, conics_frame

    directory = Path(directory)
    path = directory / CONICS_CSV
    if path.is_file():
        # Copy, not move: conics.csv stays complete at every instant.
        atomic_write_bytes(directory / PREVIOUS_CONICS_CSV, path.read_bytes())
    atomic_write_csv(path, conics_frame(conics))
    return path


# The settings and records a caller of run_vision needs come with it.
__all__ = ["PREVIOUS_CONICS_CSV", "PipelineConfig", "Source", "VisionStats", "run_vision", "write_conics"]
