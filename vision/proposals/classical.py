"""Classical ring proposals (no network): a dark-annulus contrast response at a few radii.

A ring marker is a dark annulus with bright inside (the inner disc) and bright outside. For each
trial radius ``r`` three disc/annulus means are taken with filter kernels: the centre disc, the black
annulus and a surround annulus. The response ``min(centre - annulus, surround - annulus)`` is large
only where both the hole and the surround are brighter than the annulus, which a solid dark blob,
an edge or a line (the rope) does not give. It is the fallback when the trained model is absent.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vision.proposals.common import DEFAULT_INNER_RATIO, Proposal, local_maxima, to_gray


def _annulus_kernel(inner: float, outer: float) -> np.ndarray:
    """Normalized (sum 1) kernel averaging the annulus ``inner <= rho < outer`` (px)."""
    half = int(np.ceil(outer)) + 1
    y, x = np.mgrid[-half : half + 1, -half : half + 1]
    # Supersample the radius test 4x per axis so that small kernels are not blocky.
    offsets = (np.arange(4) + 0.5) / 4 - 0.5
    weight = np.zeros(x.shape, dtype=np.float64)
    for oy in offsets:
        for ox in offsets:
            rho = np.hypot(x + ox, y + oy)
            weight += (rho >= inner) & (rho < outer)
    return (weight / weight.sum()).astype(np.float32)


@dataclass(frozen=True)
class ClassicalConfig:
    """Trial outer radii (px of the image searched), inner/outer ratio of the markers, the minimum
    contrast (grey levels) of a proposal, and how many proposals at most."""

    radii: tuple[float, ...] = (3.5, 5.0, 7.0, 10.0)
    inner_ratio: float = DEFAULT_INNER_RATIO
    min_contrast: float = 25.0
    max_count: int = 8


class ClassicalProposer:
    """Ring proposals from the dark-annulus response (see module doc)."""

    def __init__(self, config: ClassicalConfig = ClassicalConfig()):
        self.config = config
        q = config.inner_ratio
        self._kernels = []
        for r in config.radii:
            # Margins keep each region inside its true band despite blur and radius mismatch.
            centre = _annulus_kernel(0.0, max(0.75 * q * r, 0.8))
            annulus = _annulus_kernel(1.2 * q * r, 0.9 * r)
            surround = _annulus_kernel(1.15 * r, 1.6 * r)
            self._kernels.append((r, centre, annulus, surround))

    def response(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel best response (grey levels) and the radius that gave it."""
        gray = to_gray(image).astype(np.float32)
        best = np.full(gray.shape, -np.inf, np.float32)
        radius = np.zeros(gray.shape, np.float32)
        for r, centre, annulus, surround in self._kernels:
            dark = cv2.filter2D(gray, -1, annulus, borderType=cv2.BORDER_REPLICATE)
            value = np.minimum(
                cv2.filter2D(gray, -1, centre, borderType=cv2.BORDER_REPLICATE) - dark,
                cv2.filter2D(gray, -1, surround, borderType=cv2.BORDER_REPLICATE) - dark,
            )
            better = value > best
            best[better] = value[better]
            radius[better] = r
        return best, radius

    def propose(self, image: np.ndarray, max_count: int | None = None) -> list[Proposal]:
        """The strongest ring candidates of a grey (or BGR) image, best first."""
        c = self.config
        best, radius = self.response(image)
        peaks = local_maxima(best, int(round(min(c.radii))), c.min_contrast, max_count or c.max_count)
        return [Proposal((float(col), float(row)), float(radius[row, col]), float(best[row, col])) for row, col in peaks]
