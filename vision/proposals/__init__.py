"""Coarse marker proposals on a downscaled frame: the trained heatmap network (ONNX, run by OpenCV's
dnn module) or, when the model file is absent, the classical dark-annulus response."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from vision.proposals.classical import ClassicalConfig, ClassicalProposer
from vision.proposals.common import Proposal
from vision.proposals.heatmap import MODEL_FILE, HeatmapConfig, HeatmapProposer


class Proposer(Protocol):
    """Anything that proposes ring candidates in a grey image."""

    def propose(self, image: np.ndarray, max_count: int | None = None) -> list[Proposal]: ...


def default_proposer(model: Path | str | None = None) -> Proposer:
    """The heatmap network from ``model`` (default: the shipped ``vision/proposals/proposals.onnx``)
    when that file exists, else the classical proposer."""
    path = Path(model) if model is not None else MODEL_FILE
    if path.is_file():
        return HeatmapProposer(path)
    return ClassicalProposer()


__all__ = [
    "ClassicalConfig",
    "ClassicalProposer",
    "HeatmapConfig",
    "HeatmapProposer",
    "MODEL_FILE",
    "Proposal",
    "Proposer",
    "default_proposer",
]
