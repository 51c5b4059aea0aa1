"""The visual processing module (paper §III-A): a flight directory's frames -> ring conics.

Per frame: decode (:mod:`vision.video`, in a background thread, with the downscaling e.g. 2704 x
1520 -> 676 x 380; full-resolution pixels are made grey only where they are read,
:mod:`vision.frames`), then the per-frame state machine of :mod:`vision.processor`: correlation trackers on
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
from vision.frames import full_array
from vision.processor import VisionProcessor
from vision.proposals import Proposer
from vision.tracking import TRACKER_NAMES, LayoutPredictor
from vision.types import FrameRecord, MarkerFix, PipelineConfig, Source, Stage, VisionStats
from vision.video import iterate_frames, take_inventory

Progress = Callable[[int, int], None]
PREVIOUS_CONICS_CSV = "conics.previous.csv"


class _ConicRows:
    """The conics.csv rows of a run, collected frame by frame into compact arrays (about 290 bytes a
    row with the conic's own 5x5 covariance, grown by doubling; a row of Python objects took
    several times that, which a survey-length video would feel)."""

    _RINGS = (Ring.OUTER, Ring.INNER)
    _SOURCES = (Source.DETECT, Source.TRACK)

    def __init__(self, capacity: int = 1024) -> None:
        self.size = 0
        self.t = np.empty(capacity)
        self.index = np.empty((capacity, 4), np.int64)  # frame, marker, ring code, source code
        self.values = np.empty((capacity, 7))  # the 6 conic coefficients and the score
        self.covariance = np.empty((capacity, 5, 5))  # theta's covariance (NaN where the fit gave none)

    def _grow(self) -> None:
        capacity = 2 * len(self.t)
        self.t = np.resize(self.t, capacity)
        self.index = np.resize(self.index, (capacity, 4))
        self.values = np.resize(self.values, (capacity, 7))
        self.covariance = np.resize(self.covariance, (capacity, 5, 5))

    def add(self, t: float, frame: int, marker: int, fix: MarkerFix) -> None:
        """One row per measured ring edge of a marker's fix, the conic at unit Frobenius norm."""
        detection = fix.detection
        rings = ((Ring.OUTER, detection.outer, detection.outer_covariance), (Ring.INNER, detection.inner, detection.inner_covariance))
        for code, (ring, conic, covariance) in enumerate(rings):
            if conic is None or (ring is Ring.OUTER and not detection.outer_published):
                continue
            if self.size == len(self.t):
                self._grow()
            C = conic / np.linalg.norm(conic)
            k = self.size
            self.t[k] = t
            self.index[k] = (frame, marker, code, self._SOURCES.index(fix.source))
            self.values[k] = (C[0, 0], C[0, 1], C[1, 1], C[0, 2], C[1, 2], C[2, 2], detection.score)
            # theta (and so its covariance) does not depend on the conic's scale.
            self.covariance[k] = np.nan if covariance is None else covariance
            self.size += 1

    def series(self) -> ConicSeries:
        n = self.size
        index = self.index[:n]
        rings = np.array([ring.value for ring in self._RINGS], dtype=object)
        sources = np.array([source.value for source in self._SOURCES], dtype=object)
        return ConicSeries(
            self.t[:n].copy(),
            index[:, 0].astype(int),
            index[:, 1].astype(int),
            rings[index[:, 2]].astype(str),
            self.values[:n, :6].copy(),
            self.values[:n, 6].copy(),
            sources[index[:, 3]],
            self.covariance[:n].copy(),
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
    start, cpu_start = time.perf_counter(), time.process_time()
    output_wall = output_cpu = 0.0
    for done, decoded in enumerate(iterate_frames(directory, settings.downscale, rows, roi_conversion=settings.roi_conversion), start=1):
        for stage, wall, cpu in ((Stage.DECODE, decoded.decode_seconds, decoded.decode_cpu), (Stage.CONVERT, decoded.convert_seconds, decoded.convert_cpu)):
            stats.stage_seconds[stage.value] += wall
            stats.stage_cpu_seconds[stage.value] += cpu
        t = float(frames.t[decoded.row])
        frame = int(frames.frame[decoded.row])
        result = processor.process(decoded.full, decoded.small, t)
        if on_frame is not None:
            on_frame(full_array(decoded.full), t, frame, result)
        began, began_cpu = time.perf_counter(), time.thread_time()
        if settings.keep_records:
            stats.records.append(FrameRecord(decoded.row, frame, t, result.regions))
        if any(r.source is Source.DETECT for r in result.regions):
            stats.detection_frames += 1
        for marker in sorted(result.fixes):
            fix = result.fixes[marker]
            stats.tracked_markers += fix.source is Source.TRACK
            stats.detected_markers += fix.source is Source.DETECT
            conics.add(t, frame, marker, fix)
        stats.frames = done
        output_wall += time.perf_counter() - began
        output_cpu += time.thread_time() - began_cpu
        if progress is not None:
            progress(done, total)
    stats.seconds = time.perf_counter() - start
    stats.cpu_seconds = time.process_time() - cpu_start
    stats.stage_seconds.update(processor.timing)
    stats.stage_cpu_seconds.update(processor.cpu_timing)
    stats.stage_seconds[Stage.OUTPUT.value] = output_wall
    stats.stage_cpu_seconds[Stage.OUTPUT.value] = output_cpu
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
