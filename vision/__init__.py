"""Vision: images -> conics (proposals, correlation tracking with PSR, arc-based ellipse detection)."""

from __future__ import annotations

_ELLIPSE_NAMES = ("detect_ellipses", "DetectedEllipse", "DetectorConfig", "Polarity", "Preset", "RingPair", "pair_rings")


def __getattr__(name: str):
    # Lazy, so that importing another vision subpackage does not load the ellipse detector.
    if name in _ELLIPSE_NAMES:
        import vision.ellipse

        return getattr(vision.ellipse, name)
    raise AttributeError(f"module 'vision' has no attribute {name!r}")


__all__ = list(_ELLIPSE_NAMES)
