"""Correlation trackers (MOSSE, Gaussian-kernel KCF, DSST-style scale), PSR, marker identities."""

from vision.tracking.correlation import (
    TRACKER_NAMES,
    CorrelationTracker,
    TrackerConfig,
    TrackerKind,
    TrackState,
    make_tracker,
    peak_to_sidelobe_ratio,
)
from vision.tracking.identity import LayoutPredictor, assign_identities
from vision.tracking.markers import MarkerTracks

__all__ = [
    "TRACKER_NAMES",
    "CorrelationTracker",
    "LayoutPredictor",
    "MarkerTracks",
    "TrackState",
    "TrackerConfig",
    "TrackerKind",
    "assign_identities",
    "make_tracker",
    "peak_to_sidelobe_ratio",
]
