"""Records and settings of the arc-based ellipse detector."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np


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
