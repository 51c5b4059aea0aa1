"""Inference of the trained proposal network through OpenCV's dnn module (no torch at run time)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from vision.proposals.common import Proposal, local_maxima, to_gray

MODEL_FILE = Path(__file__).with_name("proposals.onnx")
RECIPE_FILE = Path(__file__).with_name("proposals.json")
STRIDE = 4


def _normalize(gray: np.ndarray) -> np.ndarray:
    # Same as vision.proposals.network.normalize, repeated to keep torch out of inference imports.
    return ((gray.astype(np.float32) / 255.0 - 0.5) / 0.25)[None, None]


@dataclass(frozen=True)
class HeatmapConfig:
    """Detection threshold on the heatmap probability and the maximum number of proposals."""

    # Measured on 33 frames of three unseen flights: recall 1.0 with 0.24 false proposals per frame
    # at 0.5 (2.1 at 0.3); false ones only cost a verification by the ellipse detector.
    threshold: float = 0.5
    max_count: int = 8


class HeatmapProposer:
    """Ring proposals from the ONNX heatmap model (see :mod:`vision.proposals.network`)."""

    def __init__(self, model: Path | str = MODEL_FILE, config: HeatmapConfig = HeatmapConfig()):
        self.path = Path(model)
        self.config = config
        self._net = cv2.dnn.readNetFromONNX(str(self.path))
        recipe = self.path.with_suffix(".json")
        self.recipe = json.loads(recipe.read_text()) if recipe.is_file() else {}

    def heatmap(self, image: np.ndarray) -> np.ndarray:
        """(2, H/4, W/4) network output: centre probability and log radius (input pixels)."""
        gray = to_gray(image)
        h, w = gray.shape
        # The network's two stride-2 layers need sizes divisible by 4; pad by replication.
        ph, pw = (-h) % STRIDE, (-w) % STRIDE
        if ph or pw:
            gray = cv2.copyMakeBorder(gray, 0, ph, 0, pw, cv2.BORDER_REPLICATE)
        self._net.setInput(_normalize(gray))
        return self._net.forward()[0]

    def propose(self, image: np.ndarray, max_count: int | None = None) -> list[Proposal]:
        """The strongest ring candidates of a grey (or BGR) image, best first."""
        out = self.heatmap(image)
        probability, log_radius = out[0], out[1]
        peaks = local_maxima(probability, 2, self.config.threshold, max_count or self.config.max_count)
        proposals = []
        for r, c in peaks:
            dy, dx = _centroid_offset(probability, r, c)
            # Cell (r, c) is centred on input pixel (STRIDE c, STRIDE r): padded stride-2 convolutions.
            center = ((c + dx) * STRIDE, (r + dy) * STRIDE)
            proposals.append(Proposal(center, float(np.exp(log_radius[r, c])), float(probability[r, c])))
        return proposals


def _centroid_offset(probability: np.ndarray, r: int, c: int) -> tuple[float, float]:
    """Sub-cell peak offset: probability-weighted centroid of the 3 x 3 neighbourhood."""
    rows, cols = probability.shape
    r0, r1, c0, c1 = max(r - 1, 0), min(r + 2, rows), max(c - 1, 0), min(c + 2, cols)
    patch = probability[r0:r1, c0:c1].astype(np.float64)
    total = patch.sum()
    if total <= 0:
        return 0.0, 0.0
    yy, xx = np.mgrid[r0:r1, c0:c1]
    return float((patch * yy).sum() / total - r), float((patch * xx).sum() / total - c)
