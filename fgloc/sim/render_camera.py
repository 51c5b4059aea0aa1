"""What a real action camera does to the rendered light before the file is written: lens defocus,
a sensor with photon and read noise in linear light followed by the camera's gamma curve, and H.264
compression at the camera's bitrate (:class:`VideoRealism`; docs/rendering.md).

The renderer draws display-referred (gamma-encoded) values. A real sensor counts electrons in
linear light, so its noise is largest, in encoded values, in the dark parts of the image (the black
ring annulus) and smallest on the white plates; adding the noise after the gamma curve, as the
clean renderer does, misses that. :func:`apply_sensor` decodes to linear light, draws the noise of a
sensor with ``full_well`` electrons at white and ``read_noise`` electrons, and encodes again with the
sRGB curve.

Defaults are a GoPro-class camera in daylight (2.7K at 30 fps): H.264 High profile at 60 Mbit/s
(GoPro HERO 2.7K "standard" bitrate), a 1.55 um-pixel sensor (full well ~5000 e-, read noise
~2.5 e-), the lens's blur at the 7 m bird as a Gaussian of 0.5 px. :meth:`VideoRealism.off`
switches every effect off (today's clean frames, mp4v).
"""

from __future__ import annotations

import fractions
import math
from dataclasses import dataclass, replace
from enum import Enum
from pathlib import Path

import cv2
import numpy as np
from scipy.special import ive as _ive

from fgloc.base.errors import SimulationError

# Linear light is quantized to this many levels before the encoding lookup (12 bits, as the
# camera's pipeline; finer than the 8-bit output everywhere on the sRGB curve).
_LINEAR_LEVELS = 4096


class VideoCodec(str, Enum):
    """How ``render_flight`` writes video.mp4: H.264 through PyAV/FFmpeg (libx264), as a GoPro
    records, or MPEG-4 part 2 (``mp4v``) through OpenCV, the clean renderer's format."""

    H264 = "h264"
    MP4V = "mp4v"


class VideoPreset(str, Enum):
    """Named realism settings for the command line (``fgloc simulate --render --video``)."""

    GOPRO = "gopro"
    CLEAN = "clean"


@dataclass(frozen=True)
class VideoRealism:
    """Camera effects applied to each rendered frame, each off-able on its own.

    ``defocus_sigma`` (px): Gaussian point spread of the lens over the whole frame (0 = off; the
    renderer's motion blur is separate and stays on). ``gamma_sensor``: draw sensor noise in linear
    light (``full_well`` electrons at white, ``read_noise`` electrons rms) and encode with the sRGB
    curve; when False the scene's encoded-domain ``noise_sigma`` / ``shot_noise`` apply as before.
    ``codec``, ``bitrate`` (bit/s), ``preset`` (libx264 speed preset; the camera's hardware encoder
    is modelled by x264 at the same bitrate) and ``gop`` (frames between key frames; GoPro: 0.5 s)
    describe video.mp4."""

    defocus_sigma: float = 0.5
    gamma_sensor: bool = True
    full_well: float = 5000.0
    read_noise: float = 2.5
    codec: VideoCodec = VideoCodec.H264
    bitrate: float = 60e6
    preset: str = "veryfast"
    gop: int = 15

    @staticmethod
    def off() -> "VideoRealism":
        """No defocus, the scene's own noise, mp4v: the clean renderer."""
        return VideoRealism(defocus_sigma=0.0, gamma_sensor=False, codec=VideoCodec.MP4V)

    @staticmethod
    def preset_named(preset: VideoPreset) -> "VideoRealism":
        """The settings of a :class:`VideoPreset`."""
        return VideoRealism() if VideoPreset(preset) is VideoPreset.GOPRO else VideoRealism.off()

    def with_(self, **changes) -> "VideoRealism":
        """A copy with some fields changed (e.g. ``codec=VideoCodec.MP4V``)."""
        return replace(self, **changes)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """sRGB transfer curve, encoded [0, 1] -> linear [0, 1] (IEC 61966-2-1)."""
    x = np.asarray(encoded, float)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Inverse of :func:`srgb_decode`, linear [0, 1] -> encoded [0, 1]."""
    x = np.clip(np.asarray(linear, float), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


_DECODE = (srgb_decode(np.arange(256) / 255.0) * (_LINEAR_LEVELS - 1)).astype(np.float32)
_ENCODE = np.clip(np.rint(255.0 * srgb_encode(np.arange(_LINEAR_LEVELS) / (_LINEAR_LEVELS - 1))), 0, 255).astype(np.uint8)


def sensor_sigma(encoded: np.ndarray, realism: VideoRealism) -> np.ndarray:
    """Standard deviation (encoded DN) of the sensor noise at encoded grey level ``encoded``: the
    linear-light sigma sqrt(e + r^2) / full_well carried through the slope of the sRGB curve (the
    first-order value of what :func:`apply_sensor` draws; for documentation and tests)."""
    linear = srgb_decode(np.asarray(encoded, float) / 255.0)
    electrons = linear * realism.full_well
    sigma_linear = np.sqrt(electrons + realism.read_noise**2) / realism.full_well
    step = 1e-6
    slope = (srgb_encode(linear + step) - srgb_encode(np.maximum(linear - step, 0.0))) / (linear + step - np.maximum(linear - step, 0.0))
    return 255.0 * slope * sigma_linear


def apply_sensor(image: np.ndarray, realism: VideoRealism, normal: np.ndarray) -> np.ndarray:
    """The frame as the sensor and the camera's gamma curve deliver it: ``image`` (uint8, encoded)
    decoded to linear light, photon + read noise added with the standard normals ``normal``
    (float32, the image's shape), encoded again (uint8)."""
    linear = _DECODE[image]  # 0 .. LEVELS-1
    scale = (_LINEAR_LEVELS - 1) / realism.full_well  # linear levels per electron
    # sigma in levels: sqrt(electrons + read^2) * scale, electrons = linear / scale
    sigma = np.sqrt(linear * scale + (realism.read_noise * scale) ** 2)
    noisy = linear + sigma * normal
    levels = np.clip(np.rint(noisy), 0, _LINEAR_LEVELS - 1).astype(np.intp)
    return _ENCODE[levels]


def sensor_table(realism: VideoRealism, bank_sigma: float) -> np.ndarray:
    """:func:`apply_sensor` as a (256, 256) uint8 table over (encoded grey, noise-bank value): the
    output depends only on those two bytes (the normal is ``(bank - 128) / bank_sigma``), so one
    gather per pixel gives the same image bit for bit, without the frame-sized float arithmetic
    (which was most of the renderer's CPU)."""
    grey, bank = np.meshgrid(np.arange(256, dtype=np.uint8), np.arange(256, dtype=np.uint8), indexing="ij")
    normal = bank.astype(np.float32)
    normal -= 128.0
    normal *= 1.0 / bank_sigma
    return apply_sensor(grey, realism, normal)


def apply_sensor_table(image: np.ndarray, bank: np.ndarray, table: np.ndarray) -> np.ndarray:
    """The sensor's frame from the encoded ``image`` and the noise-bank window ``bank`` (both
    uint8, same shape) through a :func:`sensor_table`."""
    index = image.astype(np.uint16)
    index <<= 8
    index |= bank
    return table.reshape(-1)[index]


def defocus_kernel(sigma: float) -> np.ndarray:
    """1-D kernel of the lens blur (applied along rows and columns): Lindeberg's discrete Gaussian
    exp(-t) I_n(t) with t = sigma^2, whose variance is exactly sigma^2 px^2 at any sigma. A Gaussian
    sampled at pixel centres loses most of its spread below ~0.5 px (0.3 px sampled is 0.09 px)."""
    t = sigma * sigma
    radius = int(math.ceil(4.0 * sigma)) + 1
    kernel = _ive(np.arange(-radius, radius + 1), t)
    return kernel / kernel.sum()


def apply_defocus(image: np.ndarray, sigma: float) -> np.ndarray:
    """The lens's point spread over the frame: :func:`defocus_kernel` along rows and columns."""
    if sigma <= 0.0:
        return image
    kernel = defocus_kernel(sigma).astype(np.float32)
    return cv2.sepFilter2D(image, -1, kernel, kernel, borderType=cv2.BORDER_REPLICATE)


class H264Writer:
    """video.mp4 in H.264 (yuv420p, limited range, as cameras record) through PyAV: frame k gets
    presentation time k / fps exactly (time base 1 / fps)."""

    def __init__(self, path: Path, width: int, height: int, fps: float, realism: VideoRealism):
        import av

        self._av = av
        try:
            self._container = av.open(str(path), "w")
            rate = fractions.Fraction(fps).limit_denominator(1001)
            self._stream = self._container.add_stream("libx264", rate=rate)
            self._stream.width, self._stream.height = width, height
            self._stream.pix_fmt = "yuv420p"
            self._stream.bit_rate = int(realism.bitrate)
            self._stream.time_base = 1 / rate
            self._stream.options = {"preset": realism.preset, "g": str(int(realism.gop))}
        except (av.error.FFmpegError, ValueError) as error:
            raise SimulationError(f"cannot write H.264 to {path} with PyAV ({error})") from error
        self._count = 0
        self._path = path

    def write(self, image: np.ndarray) -> None:
        form = "gray" if image.ndim == 2 else "bgr24"
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format=form)
        frame.pts = self._count
        self._count += 1
        try:
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
        except self._av.error.FFmpegError as error:
            raise SimulationError(f"H.264 encoding of frame {self._count - 1} into {self._path} failed ({error})") from error

    def release(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()

