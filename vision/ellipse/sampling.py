"""Image sampling helpers shared by the detector's stages: bilinear lookup, gradients, noise level."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class ImageData:
    """A grayscale patch as float32 with its Sobel gradients (per pixel, i.e. divided by 8), its noise
    standard deviation and its robust intensity range (1..99 %)."""

    gray: np.ndarray
    gx: np.ndarray
    gy: np.ndarray
    noise: float
    intensity_range: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.gray.shape


class Workspace:
    """Whole-image buffers one thread's detector calls reuse (the float image, its gradients, the
    noise filter's response, Canny's input and output): freshly allocated, every image's ~13 MB of
    them were new pages for the kernel to fault in and zero (~3000 minor faults per 1024x768
    image, several ms of system time on a loaded machine). A buffer grows to the largest image
    seen and is handed out as a view of the size asked for, so crops of varying sizes reuse it
    too. The arrays it hands out are valid until the next request of the same name: only for
    data that does not outlive one detector call."""

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] = {}

    def array(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        """A C-contiguous array of ``shape`` and ``dtype`` (contents undefined)."""
        dtype = np.dtype(dtype)
        size = int(np.prod(shape))
        buffer = self._buffers.get(name)
        if buffer is None or buffer.dtype != dtype or buffer.size < size:
            buffer = self._buffers[name] = np.empty(max(size, 1), dtype)
        return buffer[:size].reshape(shape)


_THREAD = threading.local()


def thread_workspace() -> Workspace:
    """The calling thread's :class:`Workspace` (threads never share buffers)."""
    workspace = getattr(_THREAD, "workspace", None)
    if workspace is None:
        workspace = _THREAD.workspace = Workspace()
    return workspace


def prepare_image(gray: np.ndarray, workspace: Workspace | None = None) -> ImageData:
    """Gradients, noise level (Immerkaer 1996, robust to edges) and intensity range of a patch.
    With a ``workspace`` the arrays are its buffers (the same values; valid until its next use)."""
    # (an 8-bit image is filtered and counted in integers: the same values, a fraction of the time)
    u8 = np.ascontiguousarray(gray) if np.asarray(gray).dtype == np.uint8 else None
    if workspace is None:
        gray = np.ascontiguousarray(gray, dtype=np.float32)
        gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE)
        gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE)
    else:
        source = np.asarray(gray)
        gray = workspace.array("gray", source.shape, np.float32)
        np.copyto(gray, source, casting="unsafe")  # (as astype)
        gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, dst=workspace.array("gx", gray.shape, np.float32), ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE)
        gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, dst=workspace.array("gy", gray.shape, np.float32), ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE)
    h, w = gray.shape
    if h > 3 and w > 3:
        # the median over the absolute Laplacian-of-noise keeps strong edges from inflating it
        noise = _noise_median(gray, u8, workspace) / 0.6745 / 6.0
    else:
        noise = 0.0
    lo, hi = _percentiles_of_integers(gray, (1.0, 99.0), u8) if gray.size else (0.0, 0.0)
    return ImageData(gray, gx, gy, noise, float(hi - lo))


_NOISE_KERNEL = np.array([1.0, -2.0, 1.0], np.float32)  # Immerkaer's mask is its outer product


def _noise_median(gray: np.ndarray, u8: np.ndarray | None, workspace: Workspace | None = None) -> float:
    """Median of |Immerkaer's mask| over the image inside a one-pixel border. An 8-bit image is
    filtered separably in int16 (|response| <= 16 * 255: exact, the same integers as the 3x3 mask)
    and counted with the response saturated to 8 bits: a median below 255 is then the exact one
    (saturation moves only values above it), a third of the time of counting 16-bit values."""
    if u8 is None:
        response = np.abs(cv2.filter2D(gray, cv2.CV_32F, np.outer(_NOISE_KERNEL, _NOISE_KERNEL))[1:-1, 1:-1])
        return _median_of_integers(response)
    h, w = u8.shape
    if workspace is None:
        response = cv2.sepFilter2D(u8, cv2.CV_16S, _NOISE_KERNEL, _NOISE_KERNEL)[1:-1, 1:-1]
        saturated = cv2.convertScaleAbs(response)
    else:
        response = cv2.sepFilter2D(u8, cv2.CV_16S, _NOISE_KERNEL, _NOISE_KERNEL, dst=workspace.array("noise", (h, w), np.int16))[1:-1, 1:-1]
        saturated = cv2.convertScaleAbs(response, dst=workspace.array("noise_u8", (h - 2, w - 2), np.uint8))
    median = _median_of_integers(saturated)
    if median < 255.0:
        return median
    return _median_of_integers(np.abs(response).view(np.uint16))


def _sorted_values_at(counts: np.ndarray, ranks: np.ndarray) -> np.ndarray:
    """Values at 0-based ``ranks`` of the sorted sample whose histogram over 0, 1, 2, ... is ``counts``."""
    return np.searchsorted(np.cumsum(counts), np.asarray(ranks) + 1).astype(np.float64)


def _integer_histogram(values: np.ndarray) -> np.ndarray:
    """``np.bincount`` of non-negative integers (or integer-valued floats): OpenCV's histogram for
    8- and 16-bit arrays (a tenth of the time on a whole image), the same counts."""
    if values.dtype in (np.uint8, np.uint16) and values.size:
        top = 256 if values.dtype == np.uint8 else int(values.max()) + 1
        return cv2.calcHist([np.ascontiguousarray(values)], [0], None, [top], [0, top]).ravel().astype(np.int64)
    return np.bincount(values.astype(np.int64).ravel())


def _median_of_integers(values: np.ndarray) -> float:
    """``np.median`` of non-negative integer-valued floats, by counting instead of sorting (the
    detector's images are 8-bit, so the Laplacian response is an integer); same value."""
    n = values.size
    a, b = _sorted_values_at(_integer_histogram(values), [(n - 1) // 2, n // 2])
    return float(0.5 * (a + b))


def _percentiles_of_integers(values: np.ndarray, q: tuple[float, ...], counted: np.ndarray | None = None) -> np.ndarray:
    """``np.percentile`` (its default linear interpolation, same arithmetic, so the same value) of
    non-negative integer-valued floats, by counting instead of partitioning (``counted``: the same
    values as an 8-bit array, which is counted faster)."""
    n = values.size
    quantiles = np.true_divide(np.asarray(q, np.float64), 100)
    virtual = (n - 1) * quantiles
    previous = np.floor(virtual)
    following = np.minimum(previous + 1, n - 1)
    gamma = virtual - previous
    order = _sorted_values_at(_integer_histogram(values if counted is None else counted), np.concatenate([previous, following]).astype(np.int64))
    a, b = order[: len(q)].astype(values.dtype), order[len(q) :].astype(values.dtype)
    difference = b - a
    return np.where(gamma >= 0.5, b - difference * (1 - gamma), a + difference * gamma)


_REMAP_COLUMNS = 4096  # cv2.remap needs map sides below 32767


def bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at arrays of (x, y) positions (border replicated)."""
    return bilinear_many((image,), x, y)[0]


def bilinear_many(images: tuple[np.ndarray, ...], x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
    """:func:`bilinear` of several images (e.g. both gradient components) at the same positions:
    the maps are converted once and reused (the same samples as one call per image)."""
    shape = np.shape(x)
    n = int(np.prod(shape))
    if n == 0:
        return [np.zeros(shape, np.float32) for _ in images]
    if n <= _REMAP_COLUMNS:  # one row: no padding (most calls, a few hundred points)
        map_x = np.ascontiguousarray(np.ravel(x), dtype=np.float32).reshape(1, n)
        map_y = np.ascontiguousarray(np.ravel(y), dtype=np.float32).reshape(1, n)
        return [cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(shape) for image in images]
    columns = _REMAP_COLUMNS
    rows = -(-n // columns)
    map_x = np.zeros(rows * columns, np.float32)
    map_y = np.zeros(rows * columns, np.float32)
    map_x[:n] = np.ravel(x)
    map_y[:n] = np.ravel(y)
    map_x, map_y = map_x.reshape(rows, columns), map_y.reshape(rows, columns)
    return [
        cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()[:n].reshape(shape) for image in images
    ]


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """Grayscale 8-bit view of a grayscale or BGR(A) image of any numeric type (scaled to 0..255 when
    it is not already 8-bit)."""
    image = np.asarray(image)
    if image.ndim == 3:
        if image.shape[2] == 1:
            image = image[:, :, 0]
        else:
            image = cv2.cvtColor(image[:, :, :3].astype(np.float32), cv2.COLOR_BGR2GRAY)
    if image.dtype == np.uint8:
        return image
    image = image.astype(np.float32)
    if image.size and (image.max() > 255.0 or image.min() < 0.0 or image.max() <= 1.0):
        lo, hi = float(image.min()), float(image.max())
        image = (image - lo) * (255.0 / max(hi - lo, 1e-12))
    return np.clip(np.round(image), 0, 255).astype(np.uint8)
