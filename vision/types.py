"""Records and settings of the visual processing pipeline (frames -> ring conics)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np


class Source(str, Enum):
    """How a marker's ROI was found in a frame."""

    DETECT = "detect"
    TRACK = "track"


class Stage(str, Enum):
    """The timed stages of a run (keys of :attr:`VisionStats.stage_seconds` and
    :attr:`VisionStats.stage_cpu_seconds` by value)."""

    DECODE = "decode"  # the reader thread: video decoding or image reading
    CONVERT = "convert"  # the reader thread: grey conversion and downscaling
    TRACK = "track"  # correlation trackers (PSR) on the downscaled frame
    REFINE = "refine"  # tracked markers' rings re-measured from the previous frame's ellipses
    PROPOSALS = "proposals"  # coarse detection on the downscaled frame (markers not tracked)
    DETECT = "detect"  # the arc-based ellipse detector in full-resolution ROIs
    OUTPUT = "output"  # conic rows and frame records


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of :func:`vision.pipeline.run_vision`.

    ``downscale``: full / working image size ratio (proposals and tracking run on the working
    image). ``roi_scale``: ROI half-side in outer radii. ``tracker``: name for
    :func:`vision.tracking.make_tracker`. ``max_proposals``: proposals verified per detection
    frame. ``detect_every``: with a marker missing, run proposals every this many frames.
    ``max_track_misses``: frames a tracked marker may go without a verified ellipse before its
    tracker is dropped. ``model``: ONNX proposal model (None: the shipped one, or the classical
    method when absent). ``use_tracking``: False detects from proposals in every frame.
    ``refine``: in tracked frames re-measure the rings from the previous frame's ellipses
    (:mod:`vision.tracking.refine`) before falling back to the arc-based detector. ``threads``:
    OpenCV threads. ``roi_conversion``: convert a luma-decoded video's frames to grey only where
    they are read, into reused buffers (:mod:`vision.frames`); False converts each frame whole (the
    reference; the conics are the same). ``keep_records``: keep a :class:`FrameRecord` of every
    frame in :attr:`VisionStats.records` (the ROIs, for evaluation: ~1 KB a frame, 100 MB over a
    30-minute video; ``fgloc vision`` does without). ``allow_frame_mismatch``: when frames.csv and the video (or image folder)
    disagree in frame count, process the frames both have with a warning instead of failing.
    """

    downscale: float = 4.0
    roi_scale: float = 2.0
    tracker: str = "kcf"
    max_proposals: int = 4
    detect_every: int = 1
    max_track_misses: int = 3
    model: Path | None = None
    use_tracking: bool = True
    refine: bool = True
    threads: int = 2
    roi_conversion: bool = True
    keep_records: bool = True
    allow_frame_mismatch: bool = False


@dataclass(frozen=True)
class RingDetection:
    """The ring conics of one marker in undistorted full-image pixels (either may be None when that
    edge was not measured), the marker centre in raw (distorted) full-image pixels, the outer radius
    (px) and a confidence score. ``outer_published`` False: the outer edge is kept for tracking the
    marker into the next frame but not published (the rope pulled its fit off the inner edge's
    centre, and the inner edge had the better support)."""

    outer: np.ndarray | None
    inner: np.ndarray | None
    raw_center: tuple[float, float]
    radius: float
    score: float
    outer_published: bool = True
    # (5, 5) covariance of each ring's theta from its own edge points (conics.csv cov_* columns);
    # None: no estimate (the fix front end then uses its edge model for that ring).
    outer_covariance: np.ndarray | None = None
    inner_covariance: np.ndarray | None = None


@dataclass(frozen=True)
class MarkerFix:
    """A marker's rings in one frame and how its ROI was found."""

    detection: RingDetection
    source: Source


@dataclass
class RegionRecord:
    """One full-resolution ROI of a frame: centre (raw distorted px), half side (px), the marker it
    belongs to (None for a proposal that no ellipse verified), how it was found, and for a tracker's
    region the peak-to-sidelobe ratio of its correlation response (None otherwise)."""

    center: tuple[float, float]
    half_size: float
    marker: int | None
    source: Source
    verified: bool
    psr: float | None = None


@dataclass(frozen=True)
class FrameResult:
    """What one frame gave: the fixes by marker id and the ROIs examined."""

    fixes: dict[int, MarkerFix]
    regions: list[RegionRecord]


@dataclass
class FrameRecord:
    """What the pipeline did on one frame (for evaluation)."""

    row: int
    frame: int
    t: float
    regions: list[RegionRecord] = field(default_factory=list)


@dataclass
class VisionStats:
    """Counts and timings of a run. ``stage_seconds``: wall time per :class:`Stage` value (decode
    and convert are the reader thread's, overlapped with the rest); ``stage_cpu_seconds``: the CPU
    time of the thread that ran each stage (decode excludes FFmpeg's own decoding threads, which
    ``cpu_seconds`` includes); ``seconds``: wall time of the whole run; ``cpu_seconds``: the
    process's CPU time (user + system, all threads) over the run; ``warnings``: what the run
    accepted but the user should know (e.g. a frame count mismatch allowed by option)."""

    frames: int = 0
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=lambda: {stage.value: 0.0 for stage in Stage})
    stage_cpu_seconds: dict[str, float] = field(default_factory=lambda: {stage.value: 0.0 for stage in Stage})
    detection_frames: int = 0
    tracked_markers: int = 0
    detected_markers: int = 0
    records: list[FrameRecord] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    @property
    def cpu_fps(self) -> float:
        """Frames per CPU second: the rate of a machine with the cores to spare."""
        return self.frames / self.cpu_seconds if self.cpu_seconds > 0 else 0.0

    @property
    def cores_used(self) -> float:
        """Mean number of cores the run kept busy (CPU over wall time)."""
        return self.cpu_seconds / self.seconds if self.seconds > 0 else 0.0


__all__ = ["FrameRecord", "FrameResult", "MarkerFix", "PipelineConfig", "RegionRecord", "RingDetection", "Source", "Stage", "VisionStats"]
