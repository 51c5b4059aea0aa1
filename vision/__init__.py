"""Vision: images -> conics (proposals, correlation tracking with PSR, arc-based ellipse detection)."""
