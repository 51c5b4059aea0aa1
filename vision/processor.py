"""The per-frame state machine of the visual processing: which markers are tracked, which are
looked for, and who is who.

Per frame: advance the correlation tracker of every tracked marker on the downscaled frame
(PSR-gated) and measure its rings at full resolution (first by re-measuring last frame's rings
moved by the tracker's displacement, else by the ellipse detector in the ROI around the tracker);
settle two trackers on one marker; look for the markers that are not tracked with the proposals on
the downscaled frame, verified by the ellipse detector in their full-resolution ROIs, give them
identities from the flight geometry (:mod:`vision.tracking.identity`) and start their trackers;
with every marker in view, re-check the identities the trackers carry against the predicted layout.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from fgloc.base.flight import FlightConfig
from vision.proposals import Proposal, Proposer, default_proposer
from vision.ring_detection import RingDetector
from vision.tracking import LayoutPredictor, MarkerTracks, assign_identities
from vision.tracking.refine import undistort_pixels
from vision.types import FrameResult, MarkerFix, PipelineConfig, RegionRecord, RingDetection, Source, Stage

Fixes = dict[int, MarkerFix]

# Frames after which a marker's last seen position no longer decides its identity.
_RECENT_FRAMES = 5


@dataclass
class _Frame:
    """The frame being processed: full and downscaled grey images, its time, the fixes found so far
    and the ROIs examined."""

    full: np.ndarray
    small: np.ndarray
    t: float
    fixes: Fixes = field(default_factory=dict)
    regions: list[RegionRecord] = field(default_factory=list)


class VisionProcessor:
    """Frame-by-frame visual processing of one flight (see module doc). :meth:`process` takes the
    full and downscaled grey frames with the frame time and returns the fixes by marker id."""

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
        stages = (Stage.TRACK, Stage.REFINE, Stage.PROPOSALS, Stage.DETECT)
        self.timing = {stage.value: 0.0 for stage in stages}  # wall s
        self.cpu_timing = {stage.value: 0.0 for stage in stages}  # this thread's CPU s

    @contextmanager
    def _timed(self, stage: Stage) -> Iterator[None]:
        start, cpu = time.perf_counter(), time.thread_time()
        try:
            yield
        finally:
            self.timing[stage.value] += time.perf_counter() - start
            self.cpu_timing[stage.value] += time.thread_time() - cpu

    def _roi_half(self, radius: float) -> float:
        return self.settings.roi_scale * max(radius, 0.4 * self.nominal_radius)

    def _undistorted(self, raw: tuple[float, float]) -> np.ndarray:
        return undistort_pixels(self.rings.camera, np.array([raw]))[0]

    def _bounds(self) -> tuple[float, float, float]:
        camera = self.rings.camera
        return (float(camera.width), float(camera.height), self.nominal_radius)

    # ----------------------------------------------------------------------------------------
    # One frame

    def process(self, full: np.ndarray, small: np.ndarray, t: float) -> FrameResult:
        """Fixes by marker id and the ROIs examined."""
        self.count += 1
        frame = _Frame(full, small, t)
        self._follow_tracked(frame)
        self._resolve_collisions(frame.fixes)
        missing = [m for m in self.marker_ids if m not in frame.fixes and m not in self.tracks]
        if missing and self.count - self.last_detection >= self.settings.detect_every:
            self.last_detection = self.count
            self._detect_missing(frame, missing)
        frame.fixes = self._check_identities(frame.fixes, t)
        self._label_regions(frame.regions, frame.fixes)
        for marker, fix in frame.fixes.items():
            self.last_position[marker] = (self.count, self._undistorted(fix.detection.raw_center))
        return FrameResult(frame.fixes, frame.regions)

    def _follow_tracked(self, frame: _Frame) -> None:
        """Advance the trackers and measure each tracked marker's rings; a tracker that misses its
        marker too many frames in a row is dropped."""
        s = self.settings
        ds = s.downscale
        with self._timed(Stage.TRACK):
            states = self.tracks.update(frame.small) if s.use_tracking else {}
        for marker, state in states.items():
            center = (state.center[0] * ds, state.center[1] * ds)
            half = self._roi_half(0.5 * state.size[0] * ds)
            detection = None
            previous = self.previous.get(marker)
            if previous is not None and s.refine:
                shift = (center[0] - previous.raw_center[0], center[1] - previous.raw_center[1])
                with self._timed(Stage.REFINE):
                    detection = self.rings.refine(frame.full, previous, shift)
            if detection is None:
                with self._timed(Stage.DETECT):
                    detection = self.rings.detect(frame.full, center, half)
            frame.regions.append(RegionRecord(center, half, marker, Source.TRACK, detection is not None, float(state.psr)))
            if detection is None:
                self.misses[marker] = self.misses.get(marker, 0) + 1
                self.previous.pop(marker, None)
                if self.misses[marker] > s.max_track_misses:
                    self.tracks.drop(marker)
                continue
            self.misses[marker] = 0
            frame.fixes[marker] = MarkerFix(detection, Source.TRACK)
            self.previous[marker] = detection
            # The ellipse centre is sharper than the correlation peak: keep the tracker on it.
            self.tracks.correct(marker, (detection.raw_center[0] / ds, detection.raw_center[1] / ds))

    def _label_regions(self, regions: list[RegionRecord], found: Fixes) -> None:
        """Verified ROIs take the (possibly relabelled) id of the fix they hold."""
        for region in regions:
            if region.marker is not None and region.verified:
                for marker, fix in found.items():
                    detection = fix.detection
                    if np.hypot(region.center[0] - detection.raw_center[0], region.center[1] - detection.raw_center[1]) < region.half_size:
                        region.marker = marker

    # ----------------------------------------------------------------------------------------
    # Identities

    def _check_identities(self, found: Fixes, t: float) -> Fixes:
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
        points = np.array([self._undistorted(found[m].detection.raw_center) for m in markers])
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

    def _resolve_collisions(self, found: Fixes) -> None:
        """Two trackers that ended up on one marker (one drifted onto its neighbour): keep the marker
        whose previous position is closer, send the other back to detection."""
        markers = sorted(found)
        for i, a in enumerate(markers):
            for b in markers[i + 1 :]:
                if a not in found or b not in found:
                    continue
                da, db = found[a].detection, found[b].detection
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

    def _assign(self, points: np.ndarray, missing: list[int], fixed: dict[int, np.ndarray], t: float) -> dict[int, int]:
        """Identities of verified candidates: a marker seen in the last few frames keeps its id when a
        candidate is close to where it was; the rest by the predicted layout."""
        assignment: dict[int, int] = {}
        free = list(missing)
        for marker in list(free):
            seen = self.last_position.get(marker)
            if seen is None or self.count - seen[0] > _RECENT_FRAMES or len(points) == 0:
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

    # ----------------------------------------------------------------------------------------
    # Markers that are not tracked

    def _detect_missing(self, frame: _Frame, missing: list[int]) -> None:
        """Proposals on the downscaled frame, verified by the ellipse detector at full resolution,
        for the markers not tracked; then identities and trackers for what they found."""
        s = self.settings
        with self._timed(Stage.PROPOSALS):
            proposals: list[Proposal] = self.proposer.propose(frame.small, s.max_proposals + len(frame.fixes))
        with self._timed(Stage.DETECT):
            candidates = self._verify_proposals(frame, proposals, missing)
        if len(candidates) == 1 and not frame.fixes and len(missing) >= 2:
            if self._adopt_by_partner(frame, candidates[0], missing):
                return
        if candidates:
            self._adopt(frame, candidates, missing)
        self._search_partners(frame)

    def _verify_proposals(self, frame: _Frame, proposals: list[Proposal], missing: list[int]) -> list[RingDetection]:
        """The rings in the ROIs of the proposals that are not on a marker already had, best
        proposal first, at most one per missing marker."""
        ds = self.settings.downscale
        taken = [np.asarray(fix.detection.raw_center) for fix in frame.fixes.values()] + [np.asarray(c) * ds for c in self.tracks.positions().values()]
        candidates: list[RingDetection] = []
        for proposal in proposals:
            center = np.asarray(proposal.center) * ds
            if any(np.hypot(*(center - p)) < max(1.0 * proposal.radius * ds, 0.5 * self.nominal_radius) for p in taken):
                continue  # a marker we already have
            half = self._roi_half(proposal.radius * ds)
            detection = self.rings.detect(frame.full, (float(center[0]), float(center[1])), half)
            frame.regions.append(RegionRecord((float(center[0]), float(center[1])), half, None, Source.DETECT, detection is not None))
            if detection is None:
                continue
            if any(np.hypot(*(np.asarray(detection.raw_center) - np.asarray(c.raw_center))) < 0.5 * detection.radius for c in candidates):
                continue  # two proposals on one marker
            candidates.append(detection)
            taken.append(np.asarray(detection.raw_center))
            if len(candidates) >= len(missing):
                break  # proposals come best first: the rest would only cost detector time
        return candidates

    def _adopt_by_partner(self, frame: _Frame, candidate: RingDetection, missing: list[int]) -> bool:
        """One marker found, nothing known: each identity hypothesis predicts where the partner is;
        the hypothesis whose partner ROI holds a ring wins and both markers are adopted. False when
        no hypothesis is confirmed (the caller then decides by the layout cost alone)."""
        if self.layout is None:
            return False
        predicted = self.layout.predict(frame.t)
        here = self._undistorted(candidate.raw_center)
        confirmed = []
        for marker in missing:
            partners = [m for m in missing if m != marker and m in predicted]
            if marker not in predicted or not partners:
                continue
            trial: dict[int, RingDetection] = {marker: candidate}
            for partner in partners:
                guess = here + predicted[partner] - predicted[marker]
                raw = self.rings.camera.distort_pixels(guess[None])[0]
                if not self.rings.camera.contains(raw[None], margin=0.5 * self.nominal_radius)[0]:
                    continue
                half = self._roi_half(candidate.radius) * 1.25
                detection = self.rings.detect(frame.full, (float(raw[0]), float(raw[1])), half)
                if detection is not None and np.hypot(detection.raw_center[0] - candidate.raw_center[0], detection.raw_center[1] - candidate.raw_center[1]) > candidate.radius:
                    trial[partner] = detection
            if len(trial) > 1:
                confirmed.append(trial)
        if len(confirmed) != 1:
            return False  # none, or both hypotheses confirmed (ambiguous): no decision here
        for marker, detection in confirmed[0].items():
            frame.regions.append(RegionRecord(detection.raw_center, self._roi_half(detection.radius), marker, Source.DETECT, True))
            self._start(frame, marker, detection)
        return True

    def _search_partners(self, frame: _Frame) -> None:
        """A marker still missing while another is found: the predicted layout says where it sits
        relative to the found one, so its ROI is searched directly (proposals can miss a marker
        right beside another one)."""
        found = frame.fixes
        if self.layout is None or not found:
            return
        missing = [m for m in self.marker_ids if m not in found and m not in self.tracks]
        if not missing:
            return
        predicted = self.layout.predict(frame.t)
        anchors = [(m, self._undistorted(fix.detection.raw_center)) for m, fix in found.items() if m in predicted]
        if not anchors:
            return
        with self._timed(Stage.DETECT):
            for marker in missing:
                if marker not in predicted:
                    continue
                guess = np.mean([p + predicted[marker] - predicted[m] for m, p in anchors], axis=0)
                raw = self.rings.camera.distort_pixels(guess[None])[0]
                if not self.rings.camera.contains(raw[None], margin=0.5 * self.nominal_radius)[0]:
                    continue
                radius = float(np.mean([fix.detection.radius for fix in found.values()]))
                half = self._roi_half(radius) * 1.25  # the layout is good to a fraction of the marker size
                detection = self.rings.detect(frame.full, (float(raw[0]), float(raw[1])), half)
                frame.regions.append(RegionRecord((float(raw[0]), float(raw[1])), half, marker if detection else None, Source.DETECT, detection is not None))
                if detection is None or any(
                    np.hypot(detection.raw_center[0] - fix.detection.raw_center[0], detection.raw_center[1] - fix.detection.raw_center[1]) < 0.5 * fix.detection.radius
                    for fix in found.values()
                ):
                    continue
                self._start(frame, marker, detection)

    def _start(self, frame: _Frame, marker: int, detection: RingDetection) -> None:
        """A marker found by detection: its fix, and its tracker started on the downscaled frame."""
        frame.fixes[marker] = MarkerFix(detection, Source.DETECT)
        if self.settings.use_tracking:
            ds = self.settings.downscale
            center = (detection.raw_center[0] / ds, detection.raw_center[1] / ds)
            self.tracks.start(marker, frame.small, center, (2 * detection.radius / ds, 2 * detection.radius / ds))
            self.misses[marker] = 0
            self.previous[marker] = detection

    def _adopt(self, frame: _Frame, candidates: list[RingDetection], missing: list[int]) -> None:
        """Identities for verified candidates, and their trackers."""
        ds = self.settings.downscale
        points = np.array([self._undistorted(c.raw_center) for c in candidates])
        fixed = {m: self._undistorted(fix.detection.raw_center) for m, fix in frame.fixes.items()}
        fixed.update({m: self._undistorted(tuple(np.asarray(c) * ds)) for m, c in self.tracks.positions().items() if m not in fixed})
        assignment = self._assign(points, missing, fixed, frame.t)
        for index, marker in assignment.items():
            detection = candidates[index]
            for region in frame.regions:
                if region.marker is None and region.verified and np.hypot(region.center[0] - detection.raw_center[0], region.center[1] - detection.raw_center[1]) < region.half_size:
                    region.marker = marker
            self._start(frame, marker, detection)


__all__ = ["VisionProcessor"]
