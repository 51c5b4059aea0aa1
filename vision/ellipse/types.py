"""Records and settings of the arc-based ellipse detector."""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum

import numpy as np


class EdgeSource(str, Enum):
    """Where the line segments come from: OpenCV's LSD (a-contrario, robust in clutter) or Canny's
    edge map chained and split into segments (fast on whole images, keeps rings a few px across)."""

    LSD = "lsd"
    CANNY = "canny"


class Preset(str, Enum):
    """Named settings of :class:`DetectorConfig` (:meth:`DetectorConfig.preset`). ``MARKER``: the
    vision pipeline's default, for regions of interest around the project's ring markers (a few
    ellipses per crop, clutter around them). ``GENERAL``: any image, any number of ellipses
    (photographs of calibration patterns, whole frames): caps that scale with the image area and
    Canny chains as the edge source. ``FRAME``: ``GENERAL`` for whole coarse video frames of a
    flight (rings 4-8 px across over textured ground), where curved edges weaker than 1.75 times
    the contrast floor are ground texture."""

    MARKER = "marker"
    GENERAL = "general"
    FRAME = "frame"


class Polarity(str, Enum):
    """Which side of an ellipse edge is dark: a ring marker's outer edge has the dark annulus inside
    (``DARK_INSIDE``), its inner edge the white centre inside (``BRIGHT_INSIDE``)."""

    DARK_INSIDE = "dark_inside"
    BRIGHT_INSIDE = "bright_inside"


@dataclass(frozen=True, eq=False)  # identity equality: the conic is an array
class DetectedEllipse:
    """One detected ellipse in full-image (undistorted when a camera was given) pixel coordinates.

    ``conic`` is the normalized 3x3 conic (docs/design.md), ``center`` (u, v), ``axes`` (semi-major,
    semi-minor) in px, ``angle`` of the major axis from the u-axis toward v (rad, [0, pi)), ``score``
    the fraction of the perimeter supported by a consistent subpixel edge (0..1). ``polarity`` tells
    which side is dark; ``rms`` is the RMS geometric residual (px) of the edge points of the final
    fit and ``n_points`` their number.
    """

    conic: np.ndarray
    center: tuple[float, float]
    axes: tuple[float, float]
    angle: float
    score: float
    polarity: Polarity = Polarity.DARK_INSIDE
    rms: float = 0.0
    n_points: int = 0


@dataclass(frozen=True)
class DetectorConfig:
    """Settings of :func:`vision.detect_ellipses`. The defaults hold for 8-bit imagery of any size;
    lengths are pixels, angles radians."""

    edge_source: EdgeSource = EdgeSource.LSD
    chain_tolerance: float = 1.0  # px: Douglas-Peucker split of Canny chains (EdgeSource.CANNY)
    # Line segments (OpenCV's LSD; scale 1 keeps small ellipses, refine STD splits curved regions).
    lsd_scale: float = 1.0
    lsd_presmooth: float = 0.8  # Gaussian sigma (px) applied to LSD's input only
    # LSD ignores pixels whose gradient is below this fraction of `segment_strength`'s floor: the
    # ridge of a linkable edge and its flanks a pixel either side (>= 60 % of the peak for a blur
    # of sigma >= 1 px) stay above it.
    lsd_gradient_floor: float = 0.5
    lsd_upsample: int = 1  # 2 finds ellipses ~5 px across (e.g. markers in a whole 676x380 frame), 4x the LSD time
    min_segment_length: float = 3.5
    # Curved segments weaker than this fraction of the edge contrast threshold (peak gradient per
    # px) are ground texture, not marker edges, which are the strongest edges of a patch.
    segment_strength: float = 0.5
    # Straightness (PCA): a segment is straight when its support's smaller eigenvalue is explained by
    # edge noise plus a sagitta below `min_sagitta`.
    min_sagitta: float = 0.25
    # Arc linking (ELSDc-like): end-to-start gap and turn between consecutive segments.
    max_link_gap: float = 4.0
    max_link_turn: float = np.deg2rad(70.0)
    # Grouping and fitting.
    min_group_span: float = np.deg2rad(45.0)
    salient_span: float = np.deg2rad(135.0)
    max_group_rms: float = 1.2
    prune_distance: float = 1.5
    max_candidates_per_arc: int = 6
    max_queries: int = 100  # arcs (largest span first) that start a group; in clutter the rest are texture
    queries_per_megapixel: float = 0.0  # the cap grows with the image: max(max_queries, this x area / 1e6)
    min_query_span: float = np.deg2rad(30.0)  # shorter arcs only join groups started by others
    min_semi_minor: float = 2.5
    min_semi_major: float = 4.0
    min_axis_ratio: float = 0.12
    # Clustering (mean shift) bandwidths.
    cluster_bandwidth_px: float = 3.0
    cluster_bandwidth_rel: float = 0.08
    cluster_bandwidth_angle: float = np.deg2rad(12.0)
    # Subpixel refinement (of at most `max_refined` candidates, widest coverage first).
    max_refined: int = 24
    refined_per_megapixel: float = 0.0  # as queries_per_megapixel, for max_refined
    refine_iterations: int = 3
    profile_half_width: float = 4.0
    max_gradient_misalignment: float = np.deg2rad(30.0)
    # Validation.
    min_support: float = 0.35  # for an edge paired with its ring partner (concentric, opposite polarity)
    min_support_unpaired: float = 0.8  # alone: a capsule's round end covers about half an ellipse
    partner_search_support: float = 0.6  # edges this well supported get their ring partner searched
    min_coverage: float = 0.35
    min_inside_fraction: float = 0.6  # of the perimeter inside the image: a border-cut arc is too loose
    min_contrast: float = 12.0  # gray levels (8-bit) across an edge
    relative_contrast: float = 0.12  # of the patch's 1..99 % intensity range
    max_rms: float = 0.8
    rms_floor: float = 0.25
    rms_noise_factor: float = 6.0
    duplicate_center_rel: float = 0.15

    def caps(self, shape: tuple[int, int]) -> tuple[int, int]:
        """(query arcs, refined candidates) allowed in an image of ``shape`` (h, w): the fixed caps,
        raised in proportion to the area by the per-megapixel rates."""
        megapixels = shape[0] * shape[1] / 1e6
        return (
            max(self.max_queries, int(np.ceil(self.queries_per_megapixel * megapixels))),
            max(self.max_refined, int(np.ceil(self.refined_per_megapixel * megapixels))),
        )

    @classmethod
    def preset(cls, preset: Preset | str, **overrides) -> "DetectorConfig":
        """The settings of ``preset`` (``DetectorConfig()`` is ``MARKER``), with ``overrides``."""
        preset = Preset(preset)
        base = cls(**_PRESETS[preset])
        return replace(base, **overrides) if overrides else base


# The general preset (measured on real photographs: docs/results.md, "Ellipse detector"). No
# assumption of two markers: Canny chains (LSD is most of the time on a whole image and drops rings
# a few px across), caps per megapixel (a 1024x768 photograph of 70 rings gives ~1000 arcs), and
# a lone edge accepted with less support than in a marker crop, where a capsule's round end must
# not pass for a ring.
# The contrast floor: the marker preset's 12 gray levels assume a marker printed black on white; in
# a photograph of a tenth of that contrast (an 18-level step) it rejected every edge (F 0.000,
# benchmarks/ellipse_robustness.py), while 4 levels, a few quantization steps, recover F 0.983: the
# noise (4 sigma) and range (12 %) terms of the threshold bind first on any ordinary photograph.
_GENERAL = dict(
    edge_source=EdgeSource.CANNY,
    queries_per_megapixel=4000.0,
    refined_per_megapixel=2000.0,
    min_support_unpaired=0.6,
    min_segment_length=2.5,
    min_contrast=4.0,
)
# (whole flight frames keep the marker's floor: their weak edges are ground texture)
_PRESETS = {Preset.MARKER: {}, Preset.GENERAL: _GENERAL, Preset.FRAME: {**_GENERAL, "segment_strength": 1.75, "min_contrast": 12.0}}
