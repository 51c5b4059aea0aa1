"""Line segments (OpenCV's LSD) with their support's covariance and the PCA straightness indicator.

OpenCV's ``LineSegmentDetector`` returns endpoints, width, precision and NFA but not the support
region the paper's straightness indicator is computed from. We rebuild it: across each segment, at
one-pixel steps along it, the gradient component normal to the segment (with the segment's
polarity) weights a centroid that locates the edge ridge to subpixel precision. The weighted 2x2
covariance of these ridge points gives the eigenvalues ``l1 >= l2`` and the indicator
``l1 / l2`` (paper III-A-2: the straighter, the larger). A straight edge's ``l2`` is its edge noise
alone; an arc adds the variance of its sagitta ``4 s^2 / 45``. The noise is measured on the segment
itself, as the residual variance of a parabola through the ridge points, so the limit on the ratio
is derived per segment (an F-test at ~99.8 % plus a minimal sagitta) rather than hand-set.

Orientation convention (enforced here, not taken from OpenCV): the gradient (dark to bright) lies
on the right of ``p0 -> p1``, where ``left(d) = (-d_y, d_x)`` is the normal with
``cross(d, left(d)) = +1`` and ``right = -left``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vision.ellipse.kernels import chain_segments, segment_ridges
from vision.ellipse.sampling import ImageData, Workspace, bilinear_many
from vision.ellipse.types import DetectorConfig, EdgeSource

# F(1, n) quantile near 99.8 %: a sagitta test that a straight edge fails about once in 500.
F_CRIT = 10.0
_HALF_WIDTH = 3.0  # px across the segment searched for the edge ridge
_ACROSS_STEP = 0.5
ACROSS = np.arange(-_HALF_WIDTH, _HALF_WIDTH + 1e-9, _ACROSS_STEP)  # offsets across a segment (px)


@dataclass(frozen=True)
class SegmentSet:
    """Oriented line segments with their ridge points and shape statistics (arrays over N segments).

    ``points``/``owner``: ridge points (M, 2) sorted by owning segment; ``first``: (N + 1) offsets
    into them. ``ratio``: PCA straightness indicator ``l1/l2``; ``ratio_limit``: the ratio a
    straight segment with the measured edge noise would not fall below; ``curved = ratio <
    ratio_limit``. ``side``: +1 when the centre of curvature is on the left of the direction, -1 on
    the right, 0 when not curved. ``curvature``: signed, positive to the left (1/px).
    ``tangent0``/``tangent1``: unit tangents at the two ends from the parabola through the ridge;
    ``strength``: mean peak gradient across the segment (gray levels / px).
    """

    p0: np.ndarray
    p1: np.ndarray
    direction: np.ndarray
    length: np.ndarray
    ratio: np.ndarray
    ratio_limit: np.ndarray
    curved: np.ndarray
    side: np.ndarray
    curvature: np.ndarray
    tangent0: np.ndarray
    tangent1: np.ndarray
    strength: np.ndarray
    points: np.ndarray
    owner: np.ndarray
    first: np.ndarray

    def __len__(self) -> int:
        return len(self.length)

    def segment_points(self, index: int) -> np.ndarray:
        """Ridge points of one segment, in order from ``p0`` to ``p1``."""
        return self.points[self.first[index] : self.first[index + 1]]


def left_normal(direction: np.ndarray) -> np.ndarray:
    """``(-d_y, d_x)`` for (N, 2) or (2,) directions: ``cross(d, left) = +1``."""
    direction = np.asarray(direction)
    return np.stack([-direction[..., 1], direction[..., 0]], axis=-1)


def cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z-component of the 2D cross product, broadcast over leading axes."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


_LSD_QUANT = 2.0  # OpenCV's defaults (those of the LSD paper)
_LSD_ANGLE = np.deg2rad(22.5)


def run_lsd(gray_u8: np.ndarray, config: DetectorConfig, min_gradient: float = 0.0) -> np.ndarray:
    """LSD segments ``(N, 4)`` as ``x0, y0, x1, y1`` (OpenCV's detector, standard refinement, which
    splits curved regions into shorter, straighter pieces). With ``config.lsd_upsample = k > 1``
    LSD runs on the image enlarged k times (bilinear) and the segments are mapped back: LSD's
    a-contrario test rejects the few-pixel segments of ellipses only ~5 px across, which it accepts
    when they are k times longer. ``min_gradient``: pixels with a weaker gradient norm (gray levels
    per px) start or join no region."""
    k = int(config.lsd_upsample)
    # LSD grows regions only over pixels whose gradient norm exceeds rho = quant / sin(ang_th)
    # (quant = 2: 8-bit quantization). Pixels far weaker than any edge the detector will link are
    # ground texture: a floor of ``min_gradient`` (gray levels per px of the input image, per
    # enlarged px below) on rho saves growing their regions; LSD is otherwise as by default.
    quant = max(_LSD_QUANT, min_gradient / max(k, 1) * np.sin(_LSD_ANGLE))
    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD, config.lsd_scale, 0.6, quant, np.rad2deg(_LSD_ANGLE))
    image = gray_u8 if k <= 1 else cv2.resize(gray_u8, None, fx=k, fy=k, interpolation=cv2.INTER_LINEAR)
    if config.lsd_presmooth > 0:
        # Light smoothing stops LSD growing regions on pixel noise (fewer, cleaner segments, about
        # half the time); the ridge is still located on the unsmoothed image's gradients.
        image = cv2.GaussianBlur(image, (0, 0), config.lsd_presmooth * k)
    lines = lsd.detect(image)[0]
    if lines is None:
        return np.zeros((0, 4), np.float64)
    lines = lines.reshape(-1, 4).astype(np.float64)
    return lines if k <= 1 else (lines + 0.5) / k - 0.5  # pixel centres: u = (u_k + 0.5) / k - 0.5


def run_chains(gray_u8: np.ndarray, config: DetectorConfig, min_gradient: float = 0.0, workspace: Workspace | None = None) -> np.ndarray:
    """Segments ``(N, 4)`` as :func:`run_lsd` gives them, from Canny's edge map instead: its pixels
    chained and split by Douglas-Peucker at ``config.chain_tolerance`` px. Canny keeps the edges of
    rings a few pixels across that LSD's a-contrario test rejects, and costs a fraction of LSD on
    a whole image. Hysteresis: pixels above ``min_gradient`` (gray levels per px) continue an edge,
    twice that starts one. ``workspace``: buffers for the smoothed image and the edge map."""
    shape = np.shape(gray_u8)
    if config.lsd_presmooth > 0:
        blurred = workspace.array("blurred", shape, np.uint8) if workspace is not None else None
        image = cv2.GaussianBlur(gray_u8, (0, 0), config.lsd_presmooth, dst=blurred)
    else:
        image = gray_u8
    low = 8.0 * max(min_gradient, 1.0)  # Canny's 3x3 Sobel is 8 times the gradient per px
    edges = cv2.Canny(image, low, 2.0 * low, edges=workspace.array("edges", shape, np.uint8) if workspace is not None else None, L2gradient=True)
    return chain_segments(edges, float(config.chain_tolerance))


def edge_segments(gray_u8: np.ndarray, config: DetectorConfig, min_gradient: float = 0.0, workspace: Workspace | None = None) -> np.ndarray:
    """The segments of ``config.edge_source``: :func:`run_lsd` or :func:`run_chains`."""
    if EdgeSource(config.edge_source) is EdgeSource.CANNY:
        return run_chains(gray_u8, config, min_gradient, workspace)
    return run_lsd(gray_u8, config, min_gradient)


def empty_segments() -> SegmentSet:
    """No segments (a patch without edges)."""
    z2 = np.zeros((0, 2))
    z1 = np.zeros(0)
    return SegmentSet(z2, z2, z2, z1, z1, z1, z1.astype(bool), z1.astype(int), z1, z2, z2, z1, z2, z1.astype(int), np.zeros(1, int))


def bending(ratio: np.ndarray, ratio_limit: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Curved flag, side of the centre of curvature (+1 left, -1 right, 0 straight) and signed
    curvature of segments from their PCA ratio, its limit and the parabola's ``a``."""
    curved = ratio < ratio_limit
    # o grows to the right: a < 0 bulges right, i.e. the centre of curvature is on the left.
    side = np.where(curved, np.where(a < 0, 1, -1), 0)
    return curved, side, -2.0 * a


@dataclass(frozen=True)
class OrientedSegments:
    """LSD segments long enough to analyse, oriented with the gradient on the right (arrays over N):
    ends, unit direction, length and the right normal."""

    p0: np.ndarray
    p1: np.ndarray
    direction: np.ndarray
    length: np.ndarray
    right: np.ndarray


def orient_segments(lines: np.ndarray, data: ImageData, config: DetectorConfig) -> OrientedSegments | None:
    """The LSD segments at least ``config.min_segment_length`` long, oriented with the gradient on
    the right (None when none is left)."""
    if len(lines) == 0:
        return None
    p0 = lines[:, :2].copy()
    p1 = lines[:, 2:].copy()
    length = np.linalg.norm(p1 - p0, axis=1)
    keep = length >= config.min_segment_length
    p0, p1, length = p0[keep], p1[keep], length[keep]
    if len(length) == 0:
        return None
    direction = (p1 - p0) / length[:, None]

    # Polarity: flip segments whose gradient points to the left, so it is always on the right.
    mids = (p0[:, None, :] + (p1 - p0)[:, None, :] * np.array([0.25, 0.5, 0.75])[None, :, None])
    gxm, gym = bilinear_many((data.gx, data.gy), mids[..., 0], mids[..., 1])
    nl = left_normal(direction)
    flip = (gxm * nl[:, None, 0] + gym * nl[:, None, 1]).sum(axis=1) > 0
    p0[flip], p1[flip] = p1[flip].copy(), p0[flip].copy()
    direction[flip] *= -1.0
    return OrientedSegments(p0, p1, direction, length, -left_normal(direction))


def analyse_segments(lines: np.ndarray, data: ImageData, config: DetectorConfig, min_strength: float = 0.0) -> SegmentSet:
    """Orient LSD segments by gradient polarity, locate their edge ridge to subpixel precision and
    compute the PCA straightness indicator and curvature of each (fully vectorized). Segments
    whose edge strength is below ``min_strength`` are dropped as soon as it is known (the
    detector links only stronger ones; in ground texture they are most of LSD's output), the
    others are analysed exactly as with all segments present."""
    oriented = orient_segments(lines, data, config)
    if oriented is None:
        return empty_segments()
    p0, p1, direction, length, right = oriented.p0, oriented.p1, oriented.direction, oriented.length, oriented.right

    # Ridge, straightness and curvature of every segment: one compiled call (its oracle, one
    # segment at a time, is tests/oracles/ellipse.py).
    kept, counts, points, strength, ratio, ratio_limit, a, tangents = segment_ridges(
        data.gx, data.gy, p0, direction, length, right, ACROSS, float(min_strength), float(config.min_sagitta), F_CRIT,
    )
    if len(kept) == 0:
        return empty_segments()
    if len(kept) < len(length):
        p0, p1, direction, length = p0[kept], p1[kept], direction[kept], length[kept]
    counts = counts[kept]
    owner = np.repeat(np.arange(len(length)), counts)
    first = np.concatenate([[0], np.cumsum(counts)])
    curved, side, curvature = bending(ratio, ratio_limit, a)
    tangent0 = np.ascontiguousarray(tangents[:, 0])
    tangent1 = np.ascontiguousarray(tangents[:, 1])
    return SegmentSet(p0, p1, direction, length, ratio, ratio_limit, curved, side, curvature, tangent0, tangent1, strength, points, owner, first)
