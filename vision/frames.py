"""Grey frames converted only where they are looked at.

A video decoded straight to its luma plane (:func:`vision.video.open_gray_video`) is in video range
(16..235); the pipeline works on full-range grey, as OpenCV's BGR decode made grey gives it. The
conversion is a per-pixel table, and converting a whole 2704 x 1520 frame and downscaling it with OpenCV
cost ~4 ms of CPU, as much as re-measuring a tracked frame's four rings. :class:`LumaFrame` converts on
demand: the downscaled working image is built from the luma in one fused pass
(:func:`luma_area_downscale`: the table, then OpenCV's area average, to the bit), and full-resolution
pixels are converted tile by tile when a consumer asks for a rectangle (:func:`pixels_in`).
Untouched tiles are never converted. The result is the same image, pixel for pixel, wherever it is
read.

Consumers that take a grey image call :func:`pixels_in` with the rectangle they will read; a plain
array passes through unchanged, so images from files and BGR decodes need nothing special.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numba import njit

# Video-range luma (16..235) to full-range grey, as OpenCV's BGR decode + BGR2GRAY gives it.
LUMA_TO_GRAY = np.clip(np.round((np.arange(256) - 16.0) * 255.0 / 219.0), 0, 255).astype(np.uint8)

# Side (px) of the squares converted at once: large enough that a ROI is a few calls, small enough
# that a tracked frame converts ~1-2 % of the image.
TILE = 64


def pair_table(table: np.ndarray) -> np.ndarray:
    """``table[lo] + table[hi]`` for every 16-bit word of two 8-bit pixels: one lookup converts and
    adds two neighbours (the sum is symmetric, so the byte order does not matter)."""
    word = np.arange(65536)
    return (table[word & 255].astype(np.uint16) + table[word >> 8]).astype(np.uint16)


_LUMA_PAIRS = pair_table(LUMA_TO_GRAY)


@njit(cache=True, nogil=True)
def _pair_area_mean(words: np.ndarray, pairs: np.ndarray, factor: int, out: np.ndarray) -> None:
    """``out = area_mean(table[raw])`` over ``factor`` x ``factor`` blocks (``factor`` even), from
    the frame seen as 16-bit words (``words``) and the table's :func:`pair_table`; rounded half to
    even as OpenCV's INTER_AREA integer-scale path (``saturate_cast`` of ``sum * (1 / area)``)."""
    h, w = out.shape
    half = factor // 2
    scale = np.float32(1.0) / np.float32(factor * factor)
    acc = np.zeros(w, np.int32)
    for i in range(h):
        acc[:] = 0
        for a in range(factor):
            row = words[i * factor + a]
            for j in range(w):
                s = 0
                for b in range(half):
                    s += pairs[row[j * half + b]]
                acc[j] += s
        for j in range(w):
            out[i, j] = np.uint8(np.rint(np.float32(acc[j]) * scale))


def downscaled_size(shape: tuple[int, ...], downscale: float) -> tuple[int, int]:
    """(width, height) of the working image of a frame of ``shape`` (rows, cols)."""
    return int(round(shape[1] / downscale)), int(round(shape[0] / downscale))


def luma_area_downscale(raw: np.ndarray, downscale: float, out: np.ndarray | None = None) -> np.ndarray:
    """``cv2.resize(cv2.LUT(raw, LUMA_TO_GRAY), size, INTER_AREA)`` without the full-size
    converted image: one compiled pass over the luma when the frame divides into whole blocks of an
    even integer ``downscale`` of at least 4 (2704 x 1520 by 4: ~1 ms against OpenCV's ~4 ms of
    CPU), else exactly that OpenCV call (which by 2 has its own kernel, rounding halves up)."""
    width, height = downscaled_size(raw.shape, downscale)
    factor = int(round(downscale))
    fused = (
        raw.ndim == 2 and raw.dtype == np.uint8 and abs(downscale - factor) < 1e-12 and factor >= 4 and factor % 2 == 0
        and raw.shape == (height * factor, width * factor) and raw.strides[1] == 1 and raw.strides[0] % 2 == 0
    )
    if not fused:
        return cv2.resize(cv2.LUT(raw, LUMA_TO_GRAY), (width, height), interpolation=cv2.INTER_AREA)
    if out is None or out.shape != (height, width) or out.dtype != np.uint8:
        out = np.empty((height, width), np.uint8)
    _pair_area_mean(raw.view(np.uint16), _LUMA_PAIRS, factor, out)
    return out


class LumaFrame:
    """A decoded luma frame converted to full-range grey on demand (see module doc).

    ``raw``: the video-range luma (rows, cols), uint8. ``out``: a buffer of that shape to convert
    into (reused from frame to frame by the reader; allocated when None)."""

    def __init__(self, raw: np.ndarray, out: np.ndarray | None = None):
        self.raw = raw
        self.out = out if out is not None and out.shape == raw.shape and out.dtype == np.uint8 else np.empty_like(raw)
        self.done = np.zeros((math.ceil(raw.shape[0] / TILE), math.ceil(raw.shape[1] / TILE)), bool)
        self.converted_pixels = 0

    @property
    def shape(self) -> tuple[int, ...]:
        return self.raw.shape

    def pixels(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The full-size grey image, converted at least in columns ``x0:x1`` and rows ``y0:y1``
        clamped into the frame as a replicated border reads it (a rectangle beside the frame
        converts the edge pixels next to it, which ``BORDER_REPLICATE`` sampling there returns);
        other pixels are undefined."""
        h, w = self.raw.shape
        x0, y0 = min(max(int(x0), 0), w - 1), min(max(int(y0), 0), h - 1)
        x1, y1 = max(min(int(x1), w), x0 + 1), max(min(int(y1), h), y0 + 1)
        ty0, ty1, tx0, tx1 = y0 // TILE, (y1 - 1) // TILE + 1, x0 // TILE, (x1 - 1) // TILE + 1
        block = self.done[ty0:ty1, tx0:tx1]
        if block.all():
            return self.out
        # The tile-aligned rows of the block that still hold unconverted tiles, each converted
        # over the span of its unconverted tiles (re-converting a done tile gives the same pixels).
        for r in np.flatnonzero(~block.all(axis=1)):
            cols = np.flatnonzero(~block[r])
            a, b = (ty0 + r) * TILE, min((ty0 + r + 1) * TILE, h)
            c, d = (tx0 + cols[0]) * TILE, min((tx0 + cols[-1] + 1) * TILE, w)
            cv2.LUT(self.raw[a:b, c:d], LUMA_TO_GRAY, dst=self.out[a:b, c:d])
            self.converted_pixels += (b - a) * (d - c)
        block[:] = True
        return self.out

    def array(self) -> np.ndarray:
        """The whole converted frame."""
        return self.pixels(0, 0, self.raw.shape[1], self.raw.shape[0])


def pixels_in(image: np.ndarray | LumaFrame, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """A grey image whose pixels in columns ``x0:x1``, rows ``y0:y1`` are valid (full-image
    coordinates, half-open, clamped into the image as :meth:`LumaFrame.pixels` says): a plain
    array itself, a :class:`LumaFrame` converted there."""
    if isinstance(image, LumaFrame):
        return image.pixels(math.floor(x0), math.floor(y0), math.ceil(x1), math.ceil(y1))
    return image


def full_array(image: np.ndarray | LumaFrame) -> np.ndarray:
    """The whole grey image (a :class:`LumaFrame` converted everywhere)."""
    return image.array() if isinstance(image, LumaFrame) else image


__all__ = ["LUMA_TO_GRAY", "LumaFrame", "downscaled_size", "full_array", "luma_area_downscale", "pair_table", "pixels_in"]
