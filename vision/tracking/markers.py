"""One correlation tracker per marker, keyed by marker id so identities persist over frames."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from vision.tracking.correlation import CorrelationTracker, TrackState, make_tracker


class MarkerTracks:
    """The active trackers of a sequence, one per marker id.

    ``update`` advances every tracker on the next image and drops those whose PSR fell below the
    threshold (their markers go back to detection); ``start`` (re)initializes a marker's tracker
    from a verified detection; ``correct`` moves a tracker onto a measured position (the ellipse
    detector's centre, more accurate than the correlation peak) without retraining it.
    """

    def __init__(self, tracker: str = "kcf", **overrides):
        self.tracker_name = tracker
        self.overrides = overrides
        self.trackers: dict[int, CorrelationTracker] = {}

    def __contains__(self, marker: int) -> bool:
        return marker in self.trackers

    def positions(self) -> dict[int, np.ndarray]:
        """Marker id -> current centre (x, y) of every active tracker."""
        return {marker: np.asarray(t.center) for marker, t in self.trackers.items()}

    def start(self, marker: int, image: np.ndarray, center: tuple[float, float], size: tuple[float, float]) -> None:
        """Initialize (or re-initialize) the tracker of ``marker`` on ``image``."""
        tracker = make_tracker(self.tracker_name, **self.overrides)
        tracker.init(image, center, size)
        self.trackers[marker] = tracker

    def update(self, image: np.ndarray) -> dict[int, TrackState]:
        """Track every active marker into ``image``; lost markers are removed and not returned."""
        states = {}
        for marker in list(self.trackers):
            state = self.trackers[marker].update(image)
            if state.ok:
                states[marker] = state
            else:
                del self.trackers[marker]
        return states

    def correct(self, marker: int, center: tuple[float, float], size: tuple[float, float] | None = None) -> None:
        """Move the tracker of ``marker`` to a measured centre (and size)."""
        tracker = self.trackers.get(marker)
        if tracker is None:
            return
        tracker.center = (float(center[0]), float(center[1]))
        if size is not None:
            side = max(float(max(size)), tracker.config.min_size)
            tracker.size = (side, side)
        if tracker.last is not None:
            tracker.last = replace(tracker.last, center=tracker.center, size=tracker.size)

    def drop(self, marker: int) -> None:
        """Stop tracking ``marker``."""
        self.trackers.pop(marker, None)
