"""Ring measurement in one full-resolution ROI: the arc-based detector then ring pairing, or the
re-measurement of a tracked marker's previous rings (:mod:`vision.tracking.refine`)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from fgloc.base.flight import FlightConfig
from fgloc.base.geometry.camera import Camera
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, ellipse_to_conic
from vision.frames import LumaFrame, pixels_in
from vision.tracking.refine import refine_ring, undistort_pixels
from vision.types import RingDetection

# A lone outer ellipse (inner ring occluded or unresolved) counts only with this much edge support.
_SINGLE_OUTER_MIN_SCORE = 0.6
# Largest inner/outer centre offset (px) of a refined marker (perspective offsets are ~0.05 px here).
_CONCENTRIC_TOLERANCE_PX = 0.3


def _default_detector():
    from vision import detect_ellipses

    return detect_ellipses


def choose_ring(ellipses: list, near: tuple[float, float] | None = None):
    """The (outer, inner-or-None) ellipses of the one marker a ROI holds: among the concentric
    pairs of :func:`vision.ellipse.pair_rings` the one nearest ``near`` (undistorted px), else a
    lone well-supported outer edge (inner ring occluded or unresolved), else None."""
    from vision.ellipse import pair_rings

    def distance(ellipse) -> float:
        return 0.0 if near is None else float(np.hypot(ellipse.center[0] - near[0], ellipse.center[1] - near[1]))

    pairs = pair_rings(ellipses)
    if pairs:
        best = min(pairs, key=lambda p: distance(p.outer) / p.outer.axes[0] - 0.5 * (p.outer.score + p.inner.score))
        return best.outer, best.inner
    singles = [e for e in ellipses if _is_dark_inside(e) and e.score >= _SINGLE_OUTER_MIN_SCORE]
    if not singles:
        return None
    return min(singles, key=lambda e: distance(e) / e.axes[0] - e.score), None


def _is_dark_inside(ellipse) -> bool:
    """A marker's outer edge; an ellipse from a detector without polarities may be one."""
    from vision.ellipse import Polarity  # (lazily, as the detector: importing vision.pipeline stays light)

    polarity = getattr(ellipse, "polarity", None)
    return polarity is None or polarity == Polarity.DARK_INSIDE


class RingDetector:
    """Ellipse detection in a full-resolution ROI, then ring pairing; returns a
    :class:`RingDetection` or None."""

    def __init__(self, config: FlightConfig, detector: Callable | None = None):
        self.camera: Camera = config.camera.model
        self.inner_ratio = float(np.mean([m.inner_diameter / m.outer_diameter for m in config.markers]))
        self._detect = detector or _default_detector()

    def detect(self, image: np.ndarray | LumaFrame, center: tuple[float, float], half_size: float) -> RingDetection | None:
        """Rings in the square ROI of ``half_size`` px around ``center`` (raw full-image px)."""
        h, w = image.shape[:2]
        x0, y0 = max(int(center[0] - half_size), 0), max(int(center[1] - half_size), 0)
        x1, y1 = min(int(center[0] + half_size) + 1, w), min(int(center[1] + half_size) + 1, h)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        ellipses = self._detect(pixels_in(image, x0, y0, x1, y1), roi=(x0, y0, x1 - x0, y1 - y0), camera=self.camera)
        near = tuple(undistort_pixels(self.camera, np.array([center]))[0])
        pair = choose_ring(ellipses, near)
        if pair is None:
            return None
        outer, inner = pair
        raw = self.camera.distort_pixels(np.array([outer.center]))[0]
        score = float(np.mean([outer.score, inner.score])) if inner is not None else float(outer.score)
        radius = float(np.sqrt(outer.axes[0] * outer.axes[1]))
        return RingDetection(outer.conic, None if inner is None else inner.conic, (float(raw[0]), float(raw[1])), radius, score,
                             outer_covariance=self.ring_uncertainty(image, outer.conic, True),
                             inner_covariance=None if inner is None else self.ring_uncertainty(image, inner.conic, False))

    def ring_uncertainty(self, image: np.ndarray, conic: np.ndarray, dark_inside: bool) -> np.ndarray | None:
        """The covariance of a detected ring's theta: its edge re-measured in place by the tracker's
        refinement (edge points along the ellipse's normals, sub-pixel), then the first-order
        covariance of the fit to them (:func:`vision.tracking.refine.ring_covariance`). The
        detector's own arcs are not kept, and the re-measured edge is what the next frame's
        tracking measures, so both sources of a row state their precision the same way."""
        refined = refine_ring(image, conic, (0.0, 0.0), dark_inside, self.camera)
        return None if refined is None else refined.covariance

    def refine(self, image: np.ndarray | LumaFrame, previous: RingDetection, shift: tuple[float, float]) -> RingDetection | None:
        """Re-measure a tracked marker's rings from its previous detection moved by ``shift`` (raw
        px) (:func:`vision.tracking.refine.refine_ring`); None unless the outer edge is found."""
        if previous.outer is None:
            return None
        outer = refine_ring(image, previous.outer, shift, True, self.camera)
        if outer is None:
            return None
        ellipse = conic_to_ellipse(outer.conic)
        if previous.inner is not None:
            inner = refine_ring(image, previous.inner, shift, False, self.camera)
        else:
            # Inner edge lost last frame (rope): predict it from this frame's outer edge, scaled by
            # the markers' inner/outer ratio about its centre (the same circle plane).
            q = self.inner_ratio
            guess = ellipse_to_conic(EllipseParameters(ellipse.center, q * ellipse.major, q * ellipse.minor, ellipse.angle))
            inner = refine_ring(image, guess, (0.0, 0.0), False, self.camera)
        publish_outer = True
        if inner is not None:
            # The two edges of one marker are concentric to far below a pixel at these sizes. When
            # they are not, the rope pulled one fit off centre: the edge with the smaller support is
            # the one the rope covers. A covered outer edge is kept for tracking but not published
            # (on rendered flight2 such outer-only fixes were 50-140 mm long in range, NEES 200-1000,
            # while the inner edge they had dropped was unoccluded; benchmarks/fix_consistency.py).
            inner_ellipse = conic_to_ellipse(inner.conic)
            offset = np.hypot(inner_ellipse.center[0] - ellipse.center[0], inner_ellipse.center[1] - ellipse.center[1])
            if offset > max(_CONCENTRIC_TOLERANCE_PX, 0.02 * ellipse.major):
                if inner.support > outer.support:
                    publish_outer = False
                else:
                    inner = None
        raw = self.camera.distort_pixels(np.array([ellipse.center]))[0]
        published = [r.support for r, shown in ((outer, publish_outer), (inner, inner is not None)) if shown]
        score = float(np.mean(published))
        return RingDetection(outer.conic, None if inner is None else inner.conic, (float(raw[0]), float(raw[1])),
                             float(np.sqrt(ellipse.major * ellipse.minor)), score, publish_outer,
                             outer.covariance, None if inner is None else inner.covariance)


__all__ = ["RingDetector", "choose_ring"]
