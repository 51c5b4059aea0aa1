"""Shared records and helpers of the proposal methods."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Inner / outer diameter of the paper's markers (9/21.96 and 11/26.84 cm): both 0.41.
DEFAULT_INNER_RATIO = 0.41


@dataclass(frozen=True)
class Proposal:
    """A candidate marker in the (downscaled) image it was found in: centre (x, y) and outer radius
    in that image's pixels, and a method-specific confidence (higher is better)."""

    center: tuple[float, float]
    radius: float
    score: float

    def scaled(self, factor: float) -> "Proposal":
        """The same proposal in an image ``factor`` times larger (e.g. full resolution)."""
        return Proposal((self.center[0] * factor, self.center[1] * factor), self.radius * factor, self.score)


def to_gray(image: np.ndarray) -> np.ndarray:
    """A uint8 single-channel view of a grey or BGR image."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    return image


def local_maxima(score: np.ndarray, radius: int, threshold: float, max_count: int) -> list[tuple[int, int]]:
    """(row, col) of the ``max_count`` strongest local maxima of ``score`` above ``threshold``,
    at least ``radius`` cells apart (greedy non-maximum suppression)."""
    size = 2 * max(int(radius), 1) + 1
    dilated = cv2.dilate(score, cv2.getStructuringElement(cv2.MORPH_RECT, (size, size)))
    rows, cols = np.nonzero((score >= dilated) & (score > threshold))
    order = np.argsort(-score[rows, cols])
    picked: list[tuple[int, int]] = []
    for k in order:
        r, c = int(rows[k]), int(cols[k])
        if all((r - pr) ** 2 + (c - pc) ** 2 > radius**2 for pr, pc in picked):
            picked.append((r, c))
            if len(picked) == max_count:
                break
    return picked
