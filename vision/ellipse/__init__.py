"""Arc-based ellipse detector (paper III-A-2), one module per stage.

``segments`` (LSD + PCA straightness) -> ``arcs`` (linking) -> ``span`` (Yuen span angle) ->
``grouping`` (mutual region constraint, direct fit, on-the-fly pruning) -> ``clustering`` (mean
shift) -> ``refine`` (subpixel edges along normals) -> ``validation`` -> ``partner`` (guided search
for a ring's missing edge) -> ``detector`` (the chain and the output conics); ``rings`` pairs the
outer and inner edges of ring markers. ``sampling`` and ``types`` hold shared helpers and records.
"""

from vision.ellipse.detector import detect_ellipses
from vision.ellipse.rings import RingPair, pair_rings
from vision.ellipse.types import DetectedEllipse, DetectorConfig, EdgeSource, Polarity, Preset

__all__ = ["detect_ellipses", "DetectedEllipse", "DetectorConfig", "EdgeSource", "Polarity", "Preset", "RingPair", "pair_rings"]
