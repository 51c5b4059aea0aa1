"""The visual processing module (paper §III-A): frames -> ring conics.

Per frame: decode, downscale (e.g. 2704 x 1520 -> 676 x 380), advance the correlation tracker of
every tracked marker on the downscaled frame (PSR-gated), then measure the rings at full
resolution: for a tracked marker, first by re-measuring last frame's ellipses moved by the
tracker's displacement (:mod:`vision.tracking.refine`, sub-pixel edges along normals and a direct
fit, validated), else by the arc-based ellipse detector in the ROI around the tracker. Markers that
are not tracked are looked for with the proposal network (or the classical fallback) on the
downscaled frame; proposals are verified by the ellipse detector in their full-resolution ROIs, get
identities from the flight geometry (:mod:`vision.tracking.identity`) and start trackers. When
every marker is in view the predicted layout re-checks the identities the trackers carry. Conics
are in undistorted full-image pixels (edge points are undistorted before fitting), one row per
(frame, marker, ring), ``source`` "detect" (found by proposal) or "track".

Decoding runs in a background thread (OpenCV releases the GIL), so it overlaps the processing.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Callable, Iterator, Sequence

import cv2
import numpy as np

from fgloc.base.errors import FlightFormatError
from fgloc.base.flight import FRAMES_CSV, ConicSeries, FlightConfig, Ring, load_flight, read_frames
from fgloc.base.geometry.camera import PinholeCamera
from vision.proposals import Proposal, Proposer, default_proposer
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, ellipse_to_conic
from vision.tracking import LayoutPredictor, MarkerTracks, assign_identities
from vision.tracking.refine import refine_ring, undistort_pixels

Progress = Callable[[int, int], None]
PREVIOUS_CONICS_CSV = "conics.previous.csv"
# A lone outer ellipse (inner ring occluded or unresolved) counts only with this much edge support.
_SINGLE_OUTER_MIN_SCORE = 0.6
# Largest inner/outer centre offset (px) of a refined marker (perspective offsets are ~0.05 px here).
_CONCENTRIC_TOLERANCE_PX = 0.3


class Source(str, Enum):
    """How a marker's ROI was found in a frame."""

    DETECT = "detect"
    TRACK = "track"


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of :func:`run_vision`.

    ``downscale``: full / working image size ratio (proposals and tracking run on the working
    image). ``roi_scale``: ROI half-side in outer radii. ``tracker``: name for
    :func:`vision.tracking.make_tracker`. ``max_proposals``: proposals verified per detection
    frame. ``detect_every``: with a marker missing, run proposals every this many frames.
    ``max_track_misses``: frames a tracked marker may go without a verified ellipse before its
    tracker is dropped. ``model``: ONNX proposal model (None: the shipped one, or the classical
    method when absent). ``use_tracking``: False detects from proposals in every frame.
    ``refine``: in tracked frames re-measure the rings from the previous frame's ellipses
    (:mod:`vision.tracking.refine`) before falling back to the arc-based detector. ``threads``:
    OpenCV threads.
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


@dataclass
class RegionRecord:
    """One full-resolution ROI of a frame: centre (raw distorted px), half side (px), the marker it
    belongs to (None for a proposal that no ellipse verified) and how it was found."""

    center: tuple[float, float]
    half_size: float
    marker: int | None
    source: Source
    verified: bool


@dataclass
class FrameRecord:
    """What the pipeline did on one frame (for evaluation)."""

    row: int
    frame: int
    t: float
    regions: list[RegionRecord] = field(default_factory=list)


@dataclass
class VisionStats:
    """Counts and timings of a run. ``stage_seconds``: processing time per stage (decode is the
    reader thread's time, overlapped with the rest); ``seconds``: wall time of the whole run."""

    frames: int = 0
    seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=lambda: {"decode": 0.0, "track": 0.0, "proposals": 0.0, "detect": 0.0})
    detection_frames: int = 0
    tracked_markers: int = 0
    detected_markers: int = 0
    records: list[FrameRecord] = field(default_factory=list)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0


@dataclass(frozen=True)
class RingDetection:
    """The ring conics of one marker in undistorted full-image pixels (either may be None when that
    edge was not measured), the marker centre in raw (distorted) full-image pixels, the outer radius
    (px) and a confidence score."""

    outer: np.ndarray | None
    inner: np.ndarray | None
    raw_center: tuple[float, float]
    radius: float
    score: float


# --------------------------------------------------------------------------------------------
# Frames


# Video-range luma (16..235) to full-range grey, as OpenCV's BGR decode + BGR2GRAY gives it.
_LUMA_TO_GRAY = np.clip(np.round((np.arange(256) - 16.0) * 255.0 / 219.0), 0, 255).astype(np.uint8)


def open_gray_video(path: Path) -> tuple[cv2.VideoCapture, Callable[[np.ndarray], np.ndarray]]:
    """Open a video for grey frames, as cheaply as this OpenCV build allows.

    Decoding straight to the luma plane (FFmpeg with ``CAP_PROP_CONVERT_RGB`` off) skips the
    YUV->BGR conversion and the BGR->grey one, about half of the decode time of a 2704 x 1520
    frame. OpenCV documents that mode as format-dependent, so it is used only when the first frame,
    mapped from video range to full range, agrees with the BGR decode made grey (mean difference
    below 1.5 grey levels); otherwise the video is decoded to BGR and converted."""
    video = str(path)
    reference = cv2.VideoCapture(video)
    if not reference.isOpened():
        raise FlightFormatError("video cannot be opened (and frames.csv names no image files)", file=video)
    ok, first = reference.read()
    reference.release()
    bgr_to_gray = lambda frame: cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame  # noqa: E731
    if ok:
        # OpenCV warns that the raw mode is untested for planar formats: that is what the check
        # below is for, so the warning is silenced while probing (the reader silences its own).
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        try:
            raw = cv2.VideoCapture(video, cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0])
            good, luma = raw.read() if raw.isOpened() else (False, None)
            raw.release()
            expected = bgr_to_gray(first)
            if good and luma is not None and luma.ndim == 2 and luma.shape == expected.shape and luma.dtype == np.uint8:
                if float(np.mean(np.abs(cv2.LUT(luma, _LUMA_TO_GRAY).astype(np.int16) - expected))) < 1.5:
                    capture = cv2.VideoCapture(video, cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0])
                    if capture.isOpened():
                        return capture, lambda frame: cv2.LUT(frame, _LUMA_TO_GRAY)
        finally:
            cv2.utils.logging.setLogLevel(level)
    capture = cv2.VideoCapture(video)
    if not capture.isOpened():
        raise FlightFormatError("video cannot be opened (and frames.csv names no image files)", file=video)
    return capture, bgr_to_gray


def iterate_frames(directory: Path, downscale: float, rows: Sequence[int] | None = None, prefetch: int = 4) -> Iterator[tuple[int, np.ndarray, np.ndarray, float]]:
    """(row, full grey frame, downscaled grey frame, decode seconds) for the frames.csv rows
    ``rows`` (default all), decoded in a background thread from ``images/`` or ``video.mp4``."""
    frames = read_frames(directory / FRAMES_CSV)
    wanted = list(range(len(frames))) if rows is None else sorted(int(r) for r in rows)
    slots: queue.Queue = queue.Queue(maxsize=prefetch)
    stop = threading.Event()

    def shrink(gray: np.ndarray) -> np.ndarray:
        size = (int(round(gray.shape[1] / downscale)), int(round(gray.shape[0] / downscale)))
        return cv2.resize(gray, size, interpolation=cv2.INTER_AREA)

    def put(item) -> bool:
        while not stop.is_set():
            try:
                slots.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def reader() -> None:
        try:
            if frames.file is not None:
                for row in wanted:
                    start = time.perf_counter()
                    path = directory / "images" / frames.file[row]
                    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
                    if gray is None:
                        raise FlightFormatError("image cannot be read", file=str(path))
                    if not put((row, gray, shrink(gray), time.perf_counter() - start)):
                        return
            else:
                video = directory / "video.mp4"
                capture, to_gray = open_gray_video(video)
                # OpenCV logs the raw-mode warning at the first decode of every capture, and
                # counts it only once actually printed: keep it quiet while this reader runs.
                level = cv2.utils.logging.getLogLevel()
                cv2.utils.logging.setLogLevel(min(level, cv2.utils.logging.LOG_LEVEL_ERROR))
                try:
                    position, targets = 0, iter(wanted)
                    target = next(targets, None)
                    while target is not None:
                        start = time.perf_counter()
                        if position < target:
                            if not capture.grab():
                                break
                            position += 1
                            continue
                        ok, frame = capture.read()
                        position += 1
                        if not ok:
                            break
                        gray = to_gray(frame)
                        if not put((target, gray, shrink(gray), time.perf_counter() - start)):
                            return
                        target = next(targets, None)
                finally:
                    capture.release()
                    cv2.utils.logging.setLogLevel(level)
            put(None)
        except BaseException as error:  # handed to the consumer, which re-raises it
            put(error)

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    try:
        while True:
            item = slots.get()
            if item is None:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        thread.join(timeout=5)


# --------------------------------------------------------------------------------------------
# Ring detection in a ROI


def _default_detector():
    from vision import detect_ellipses

    return detect_ellipses


def choose_ring(ellipses: list, near: tuple[float, float] | None = None):
    """The (outer, inner-or-None) ellipses of the one marker a ROI holds: among the concentric
    pairs of :func:`vision.ellipse.pair_rings` the one nearest ``near`` (undistorted px), else a
    lone well-supported outer edge (inner ring occluded or unresolved), else None."""
    from vision.ellipse import pair_rings

    def distance(ellipse) -> float:
        return 0.0 if near is None else float(np.hypot(ellipse.center[0] - near[0], ellipse.center[1] - near[1]))

    pairs = pair_rings(ellipses)
    if pairs:
        best = min(pairs, key=lambda p: distance(p.outer) / p.outer.axes[0] - 0.5 * (p.outer.score + p.inner.score))
        return best.outer, best.inner
    singles = [e for e in ellipses if _is_dark_inside(e) and e.score >= _SINGLE_OUTER_MIN_SCORE]
    if not singles:
        return None
    return min(singles, key=lambda e: distance(e) / e.axes[0] - e.score), None


def _is_dark_inside(ellipse) -> bool:
    polarity = getattr(ellipse, "polarity", None)
    return polarity is None or getattr(polarity, "value", polarity) == "dark_inside"


class RingDetector:
    """Ellipse detection in a full-resolution ROI, then ring pairing; returns a
    :class:`RingDetection` or None."""

    def __init__(self, config: FlightConfig, detector: Callable | None = None):
        self.camera: PinholeCamera = config.camera.model
        self.inner_ratio = float(np.mean([m.inner_diameter / m.outer_diameter for m in config.markers]))
        self._detect = detector or _default_detector()

    def detect(self, image: np.ndarray, center: tuple[float, float], half_size: float) -> RingDetection | None:
        """Rings in the square ROI of ``half_size`` px around ``center`` (raw full-image px)."""
        h, w = image.shape[:2]
        x0, y0 = max(int(center[0] - half_size), 0), max(int(center[1] - half_size), 0)
        x1, y1 = min(int(center[0] + half_size) + 1, w), min(int(center[1] + half_size) + 1, h)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        ellipses = self._detect(image, roi=(x0, y0, x1 - x0, y1 - y0), camera=self.camera)
        near = tuple(undistort_pixels(self.camera, np.array([center]))[0])
        pair = choose_ring(ellipses, near)
        if pair is None:
            return None
        outer, inner = pair
        raw = self.camera.distort_pixels(np.array([outer.center]))[0]
        score = float(np.mean([outer.score, inner.score])) if inner is not None else float(outer.score)
        radius = float(np.sqrt(outer.axes[0] * outer.axes[1]))
        return RingDetection(outer.conic, None if inner is None else inner.conic, (float(raw[0]), float(raw[1])), radius, score)

    def refine(self, image: np.ndarray, previous: RingDetection, shift: tuple[float, float]) -> RingDetection | None:
        """Re-measure a tracked marker's rings from its previous detection moved by ``shift`` (raw
        px) (:func:`vision.tracking.refine.refine_ring`); None unless the outer edge is found."""
        if previous.outer is None:
            return None
        outer = refine_ring(image, previous.outer, shift, True, self.camera)
        if outer is None:
            return None
        ellipse = conic_to_ellipse(outer.conic)
        if previous.inner is not None:
            inner = refine_ring(image, previous.inner, shift, False, self.camera)
        else:
            # Inner edge lost last frame (rope): predict it from this frame's outer edge, scaled by
            # the markers' inner/outer ratio about its centre (the same circle plane).
            q = self.inner_ratio
            guess = ellipse_to_conic(EllipseParameters(ellipse.center, q * ellipse.major, q * ellipse.minor, ellipse.angle))
            inner = refine_ring(image, guess, (0.0, 0.0), False, self.camera)
        if inner is not None:
            # The two edges of one marker are concentric to far below a pixel at these sizes; an inner
            # fit pulled off centre (by the rope) is dropped rather than published.
            inner_ellipse = conic_to_ellipse(inner.conic)
            offset = np.hypot(inner_ellipse.center[0] - ellipse.center[0], inner_ellipse.center[1] - ellipse.center[1])
            if offset > max(_CONCENTRIC_TOLERANCE_PX, 0.02 * ellipse.major):
                inner = None
        raw = self.camera.distort_pixels(np.array([ellipse.center]))[0]
        score = outer.support if inner is None else 0.5 * (outer.support + inner.support)
        return RingDetection(outer.conic, None if inner is None else inner.conic, (float(raw[0]), float(raw[1])), float(np.sqrt(ellipse.major * ellipse.minor)), score)


# --------------------------------------------------------------------------------------------
# The per-frame state machine


class VisionProcessor:
    """Frame-by-frame visual processing of one flight (see module doc). ``process`` takes the full
    and downscaled grey frames with the frame time and returns the ring detections by marker id."""

    def __init__(self, config: FlightConfig, layout: LayoutPredictor | None, settings: PipelineConfig = PipelineConfig(),
                 proposer: Proposer | None = None, detector: Callable | None = None):
        self.config = config
        self.settings = settings
        self.layout = layout
        self.proposer = proposer or default_proposer(settings.model)
        self.rings = RingDetector(config, detector)
        self.tracks = MarkerTracks(settings.tracker)
        self.marker_ids = list(config.marker_ids)
        self.misses: dict[int, int] = {}
        self.last_position: dict[int, tuple[int, np.ndarray]] = {}  # id -> (frame count, undistorted px)
        self.previous: dict[int, RingDetection] = {}  # last frame's detection of each tracked marker
        self.count = 0
        self.relabels = 0
        self.last_detection = -(10**9)
        camera = config.camera.model
        # Expected outer radius (px) of a marker hanging at the rope length below the camera: a floor
        # for ROI sizes when a tracker's box shrinks.
        outer = max(m.outer_diameter for m in config.markers) / 2
        self.nominal_radius = float(camera.K[0, 0] * outer / max(config.rope.length, 1.0))
        self.timing = {"track": 0.0, "proposals": 0.0, "detect": 0.0}

    def _roi_half(self, radius: float) -> float:
        return self.settings.roi_scale * max(radius, 0.4 * self.nominal_radius)

    def process(self, full: np.ndarray, small: np.ndarray, t: float) -> tuple[dict[int, tuple[RingDetection, Source]], list[RegionRecord]]:
        """Detections by marker id (with how they were found) and the ROIs examined."""
        s = self.settings
        ds = s.downscale
        found: dict[int, tuple[RingDetection, Source]] = {}
        regions: list[RegionRecord] = []
        self.count += 1

        start = time.perf_counter()
        states = self.tracks.update(small) if s.use_tracking else {}
        self.timing["track"] += time.perf_counter() - start

        start = time.perf_counter()
        for marker, state in states.items():
            center = (state.center[0] * ds, state.center[1] * ds)
            half = self._roi_half(0.5 * state.size[0] * ds)
            detection = None
            previous = self.previous.get(marker)
            if previous is not None and s.refine:
                shift = (center[0] - previous.raw_center[0], center[1] - previous.raw_center[1])
                detection = self.rings.refine(full, previous, shift)
            if detection is None:
                detection = self.rings.detect(full, center, half)
            regions.append(RegionRecord(center, half, marker, Source.TRACK, detection is not None))
            if detection is None:
                self.misses[marker] = self.misses.get(marker, 0) + 1
                self.previous.pop(marker, None)
                if self.misses[marker] > s.max_track_misses:
                    self.tracks.drop(marker)
                continue
            self.misses[marker] = 0
            found[marker] = (detection, Source.TRACK)
            self.previous[marker] = detection
            # The ellipse centre is sharper than the correlation peak: keep the tracker on it.
            self.tracks.correct(marker, (detection.raw_center[0] / ds, detection.raw_center[1] / ds))
        self.timing["detect"] += time.perf_counter() - start
        self._resolve_collisions(found)

        missing = [m for m in self.marker_ids if m not in found and m not in self.tracks]
        if missing and self.count - self.last_detection >= s.detect_every:
            self.last_detection = self.count
            self._detect_missing(full, small, t, missing, found, regions)
        found = self._check_identities(found, t)
        for region in regions:
            if region.marker is not None and region.verified:
                for marker, (detection, _) in found.items():
                    if np.hypot(region.center[0] - detection.raw_center[0], region.center[1] - detection.raw_center[1]) < region.half_size:
                        region.marker = marker
        for marker, (detection, _) in found.items():
            self.last_position[marker] = (self.count, self._undistorted(detection.raw_center))
        return found, regions

    def _bounds(self) -> tuple[float, float, float]:
        camera = self.rings.camera
        return (float(camera.width), float(camera.height), self.nominal_radius)

    def _check_identities(self, found: dict[int, tuple[RingDetection, Source]], t: float) -> dict[int, tuple[RingDetection, Source]]:
        """With every marker in view, the predicted layout (how the markers sit relative to each
        other, from the attitudes) decides identities reliably: if it prefers another labelling
        than the one carried by the trackers (a marker identified alone earlier, when that was
        ambiguous), relabel the markers and their trackers."""
        if self.layout is None or len(found) < 2 or len(found) != len(self.marker_ids):
            return found
        predicted = self.layout.predict(t)
        if any(m not in predicted for m in found):
            return found
        markers = sorted(found)
        points = np.array([self._undistorted(found[m][0].raw_center) for m in markers])
        best = assign_identities(points, markers, predicted)
        if all(best.get(k) == m for k, m in enumerate(markers)):
            return found
        relabel = {markers[k]: best[k] for k in range(len(markers))}
        trackers, previous = dict(self.tracks.trackers), dict(self.previous)
        self.tracks.trackers = {relabel.get(m, m): tr for m, tr in trackers.items()}
        self.previous = {relabel.get(m, m): d for m, d in previous.items()}
        self.misses = {relabel.get(m, m): v for m, v in self.misses.items()}
        self.last_position = {relabel.get(m, m): v for m, v in self.last_position.items()}
        self.relabels += 1
        return {relabel[m]: found[m] for m in markers}

    def _resolve_collisions(self, found: dict[int, tuple[RingDetection, Source]]) -> None:
        """Two trackers that ended up on one marker (one drifted onto its neighbour): keep the marker
        whose previous position is closer, send the other back to detection."""
        markers = sorted(found)
        for i, a in enumerate(markers):
            for b in markers[i + 1 :]:
                if a not in found or b not in found:
                    continue
                da, db = found[a][0], found[b][0]
                if np.hypot(da.raw_center[0] - db.raw_center[0], da.raw_center[1] - db.raw_center[1]) > 0.5 * max(da.radius, db.radius):
                    continue
                here = self._undistorted(da.raw_center)

                def distance(marker: int) -> float:
                    seen = self.last_position.get(marker)
                    return float(np.linalg.norm(seen[1] - here)) if seen is not None else np.inf

                loser = b if distance(a) <= distance(b) else a
                del found[loser]
                self.tracks.drop(loser)
                self.previous.pop(loser, None)

    def _undistorted(self, raw: tuple[float, float]) -> np.ndarray:
        return undistort_pixels(self.rings.camera, np.array([raw]))[0]

    def _detect_missing(self, full, small, t, missing, found, regions) -> None:
        s = self.settings
        ds = s.downscale
        start = time.perf_counter()
        proposals: list[Proposal] = self.proposer.propose(small, s.max_proposals + len(found))
        self.timing["proposals"] += time.perf_counter() - start

        start = time.perf_counter()
        taken = [np.asarray(d.raw_center) for d, _ in found.values()] + [np.asarray(c) * ds for c in self.tracks.positions().values()]
        candidates: list[RingDetection] = []
        for proposal in proposals:
            center = np.asarray(proposal.center) * ds
            if any(np.hypot(*(center - p)) < max(1.0 * proposal.radius * ds, 0.5 * self.nominal_radius) for p in taken):
                continue  # a marker we already have
            half = self._roi_half(proposal.radius * ds)
            detection = self.rings.detect(full, (float(center[0]), float(center[1])), half)
            regions.append(RegionRecord((float(center[0]), float(center[1])), half, None, Source.DETECT, detection is not None))
            if detection is None:
                continue
            if any(np.hypot(*(np.asarray(detection.raw_center) - np.asarray(c.raw_center))) < 0.5 * detection.radius for c in candidates):
                continue  # two proposals on one marker
            candidates.append(detection)
            taken.append(np.asarray(detection.raw_center))
            if len(candidates) >= len(missing):
                break  # proposals come best first: the rest would only cost detector time
        self.timing["detect"] += time.perf_counter() - start
        if len(candidates) == 1 and not found and len(missing) >= 2:
            if self._adopt_by_partner(candidates[0], missing, full, small, t, found, regions):
                return
        if candidates:
            self._adopt(candidates, missing, found, regions, small, t)
        self._search_partners(full, small, t, found, regions)

    def _adopt_by_partner(self, candidate: RingDetection, missing, full, small, t, found, regions) -> bool:
        """One marker found, nothing known: each identity hypothesis predicts where the partner is;
        the hypothesis whose partner ROI holds a ring wins and both markers are adopted. False when
        no hypothesis is confirmed (the caller then decides by the layout cost alone)."""
        if self.layout is None:
            return False
        predicted = self.layout.predict(t)
        here = self._undistorted(candidate.raw_center)
        confirmed = []
        for marker in missing:
            partners = [m for m in missing if m != marker and m in predicted]
            if marker not in predicted or not partners:
                continue
            trial: dict[int, tuple[RingDetection, Source]] = {marker: (candidate, Source.DETECT)}
            for partner in partners:
                guess = here + predicted[partner] - predicted[marker]
                raw = self.rings.camera.distort_pixels(guess[None])[0]
                if not self.rings.camera.contains(raw[None], margin=0.5 * self.nominal_radius)[0]:
                    continue
                half = self._roi_half(candidate.radius) * 1.25
                detection = self.rings.detect(full, (float(raw[0]), float(raw[1])), half)
                if detection is not None and np.hypot(detection.raw_center[0] - candidate.raw_center[0], detection.raw_center[1] - candidate.raw_center[1]) > candidate.radius:
                    trial[partner] = (detection, Source.DETECT)
            if len(trial) > 1:
                confirmed.append(trial)
        if len(confirmed) != 1:
            return False  # none, or both hypotheses confirmed (ambiguous): no decision here
        for marker, (detection, _) in confirmed[0].items():
            regions.append(RegionRecord(detection.raw_center, self._roi_half(detection.radius), marker, Source.DETECT, True))
            self._start(marker, detection, small, found)
        return True

    def _search_partners(self, full, small, t, found, regions) -> None:
        """A marker still missing while another is found: the predicted layout says where it sits
        relative to the found one, so its ROI is searched directly (proposals can miss a marker
        right beside another one)."""
        if self.layout is None or not found:
            return
        missing = [m for m in self.marker_ids if m not in found and m not in self.tracks]
        if not missing:
            return
        predicted = self.layout.predict(t)
        anchors = [(m, self._undistorted(d.raw_center)) for m, (d, _) in found.items() if m in predicted]
        if not anchors:
            return
        start = time.perf_counter()
        for marker in missing:
            if marker not in predicted:
                continue
            guess = np.mean([p + predicted[marker] - predicted[m] for m, p in anchors], axis=0)
            raw = self.rings.camera.distort_pixels(guess[None])[0]
            if not self.rings.camera.contains(raw[None], margin=0.5 * self.nominal_radius)[0]:
                continue
            radius = float(np.mean([d.radius for d, _ in found.values()]))
            half = self._roi_half(radius) * 1.25  # the layout is good to a fraction of the marker size
            detection = self.rings.detect(full, (float(raw[0]), float(raw[1])), half)
            regions.append(RegionRecord((float(raw[0]), float(raw[1])), half, marker if detection else None, Source.DETECT, detection is not None))
            if detection is None or any(np.hypot(detection.raw_center[0] - d.raw_center[0], detection.raw_center[1] - d.raw_center[1]) < 0.5 * d.radius for d, _ in found.values()):
                continue
            self._start(marker, detection, small, found)
        self.timing["detect"] += time.perf_counter() - start

    def _start(self, marker: int, detection: RingDetection, small: np.ndarray, found) -> None:
        found[marker] = (detection, Source.DETECT)
        if self.settings.use_tracking:
            ds = self.settings.downscale
            center = (detection.raw_center[0] / ds, detection.raw_center[1] / ds)
            self.tracks.start(marker, small, center, (2 * detection.radius / ds, 2 * detection.radius / ds))
            self.misses[marker] = 0
            self.previous[marker] = detection

    def _adopt(self, candidates, missing, found, regions, small, t) -> None:
        """Identities for verified candidates, and their trackers."""
        ds = self.settings.downscale
        points = np.array([self._undistorted(c.raw_center) for c in candidates])
        fixed = {m: self._undistorted(d.raw_center) for m, (d, _) in found.items()}
        fixed.update({m: self._undistorted(tuple(np.asarray(c) * ds)) for m, c in self.tracks.positions().items() if m not in fixed})
        assignment = self._assign(points, missing, fixed, t)
        for index, marker in assignment.items():
            detection = candidates[index]
            for region in regions:
                if region.marker is None and region.verified and np.hypot(region.center[0] - detection.raw_center[0], region.center[1] - detection.raw_center[1]) < region.half_size:
                    region.marker = marker
            self._start(marker, detection, small, found)

    def _assign(self, points: np.ndarray, missing: list[int], fixed: dict[int, np.ndarray], t: float) -> dict[int, int]:
        """Identities of verified candidates: a marker seen in the last few frames keeps its id when a
        candidate is close to where it was; the rest by the predicted layout."""
        assignment: dict[int, int] = {}
        free = list(missing)
        for marker in list(free):
            seen = self.last_position.get(marker)
            if seen is None or self.count - seen[0] > 5 or len(points) == 0:
                continue
            distance = np.linalg.norm(points - seen[1], axis=1)
            for k in np.argsort(distance):
                if k not in assignment and distance[k] < 1.5 * self.nominal_radius:
                    assignment[int(k)] = marker
                    free.remove(marker)
                    fixed[marker] = points[k]
                    break
        rest = [k for k in range(len(points)) if k not in assignment]
        if rest and free:
            predicted = self.layout.predict(t) if self.layout is not None else {}
            if predicted:
                sub = assign_identities(points[rest], free, predicted, fixed, self._bounds())
            else:
                order = np.argsort(points[rest][:, 0])  # no geometry at all: left to right
                sub = {int(k): m for k, m in zip(order, free)}
            assignment.update({rest[k]: m for k, m in sub.items()})
        return assignment


# --------------------------------------------------------------------------------------------
# The whole flight


def run_vision(
    flight_directory: Path | str,
    progress: Progress | None = None,
    settings: PipelineConfig = PipelineConfig(),
    rows: Sequence[int] | None = None,
    proposer: Proposer | None = None,
    detector: Callable | None = None,
) -> tuple[ConicSeries, VisionStats]:
    """Extract ring conics from a flight directory's frames (video.mp4, or images/ per
    frames.csv). Returns the conics (undistorted full-image pixels, ``source`` "detect" or
    "track") and run statistics with per-frame records. ``progress(done, total)`` is called after
    each frame; ``rows`` restricts the run to those frames.csv rows (a segment)."""
    directory = Path(flight_directory)
    flight = load_flight(directory, conics_file="__none__")
    if flight.frames is None:
        raise FlightFormatError("file is missing (no frames to process)", file=str(directory / FRAMES_CSV))
    cv2.setNumThreads(settings.threads)
    layout = LayoutPredictor(flight.config, flight.master, flight.ahrs)
    processor = VisionProcessor(flight.config, layout, settings, proposer, detector)
    frames = flight.frames
    total = len(frames) if rows is None else len(rows)
    stats = VisionStats()
    out_t, out_frame, out_marker, out_ring, out_coef, out_score, out_source = [], [], [], [], [], [], []
    start = time.perf_counter()
    for done, (row, full, small, decode_seconds) in enumerate(iterate_frames(directory, settings.downscale, rows), start=1):
        stats.stage_seconds["decode"] += decode_seconds
        t = float(frames.t[row])
        found, regions = processor.process(full, small, t)
        record = FrameRecord(row, int(frames.frame[row]), t, regions)
        stats.records.append(record)
        if any(r.source is Source.DETECT for r in regions):
            stats.detection_frames += 1
        for marker in sorted(found):
            detection, source = found[marker]
            stats.tracked_markers += source is Source.TRACK
            stats.detected_markers += source is Source.DETECT
            for ring, conic in ((Ring.OUTER, detection.outer), (Ring.INNER, detection.inner)):
                if conic is None:
                    continue
                C = conic / np.linalg.norm(conic)
                out_t.append(t)
                out_frame.append(int(frames.frame[row]))
                out_marker.append(marker)
                out_ring.append(ring.value)
                out_coef.append([C[0, 0], C[0, 1], C[1, 1], C[0, 2], C[1, 2], C[2, 2]])
                out_score.append(detection.score)
                out_source.append(source.value)
        stats.frames = done
        if progress is not None:
            progress(done, total)
    stats.seconds = time.perf_counter() - start
    for key, value in processor.timing.items():
        stats.stage_seconds[key] = value
    conics = ConicSeries(
        np.asarray(out_t, float),
        np.asarray(out_frame, int),
        np.asarray(out_marker, int),
        np.asarray(out_ring, dtype=object).astype(str),
        np.asarray(out_coef, float).reshape(-1, 6),
        np.asarray(out_score, float),
        np.asarray(out_source, dtype=object),
    )
    return conics, stats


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


__all__ = [
    "FrameRecord",
    "PipelineConfig",
    "RegionRecord",
    "RingDetection",
    "RingDetector",
    "Source",
    "VisionProcessor",
    "VisionStats",
    "iterate_frames",
    "choose_ring",
    "run_vision",
    "write_conics",
]
