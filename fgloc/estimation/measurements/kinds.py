"""The kinds of measurement the estimators use (one module each in this package)."""

from __future__ import annotations

from enum import Enum


class MeasurementKind(str, Enum):
    """A kind of measurement: the marker-centre fix from a marker's conics (``FIDUCIAL``), the
    marker's conics themselves (``CONIC``, the smoothers' direct Sampson factor), the virtual rope
    length (``ROPE``) and the bird's AHRS rotation (``AHRS``). The values name the UKF's
    used/gated/forced tallies."""

    FIDUCIAL = "fiducial"
    CONIC = "conic"
    ROPE = "rope"
    AHRS = "ahrs"
