"""The proposal network: a small fully-convolutional heatmap model in plain torch.

Input: one grey channel, normalized as ``(gray / 255 - 0.5) / 0.25`` (:func:`normalize`), any size.
Output at stride 4: channel 0 the probability that a marker centre lies in the cell (sigmoid),
channel 1 the log of the marker's outer radius in input pixels. Two stride-2 convolutions then
dilated convolutions give a ~60 px receptive field at about 0.1 GMAC per 676 x 380 frame, which
OpenCV's dnn module runs in a few milliseconds on the CPU.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

STRIDE = 4


def normalize(gray: np.ndarray) -> np.ndarray:
    """uint8 grey image (H, W) -> float32 network input (1, 1, H, W)."""
    return ((gray.astype(np.float32) / 255.0 - 0.5) / 0.25)[None, None]


def _block(inputs: int, outputs: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(inputs, outputs, 3, stride=stride, padding=dilation, dilation=dilation),
        nn.BatchNorm2d(outputs),
        nn.ReLU(inplace=True),
    )


class HeatmapNet(nn.Module):
    """Marker-centre heatmap + log-radius at stride 4 (see module doc)."""

    def __init__(self, width: int = 16):
        super().__init__()
        self.features = nn.Sequential(
            _block(1, 8, stride=2),
            _block(8, width, stride=2),
            _block(width, width),
            _block(width, 2 * width, dilation=2),
            _block(2 * width, width, dilation=4),
            _block(width, width, dilation=1),
        )
        self.head = nn.Conv2d(width, 2, 1)
        # Start the heatmap near the prior of a sparse target (CenterNet's bias trick).
        nn.init.constant_(self.head.bias, 0.0)
        with torch.no_grad():
            self.head.bias[0] = -4.0
            self.head.bias[1] = float(np.log(6.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.head(self.features(x))
        return torch.cat([torch.sigmoid(out[:, :1]), out[:, 1:]], dim=1)

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """Raw head output (heatmap logit, log radius), for a numerically stable loss."""
        return self.head(self.features(x))
