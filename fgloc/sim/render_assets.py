"""Precomputed assets of the renderer: procedural ground texture and its pyramid, cloud-shadow field,
sensor-noise bank, and the per-camera raw-to-undistorted remap tables.

Everything here is computed once per :class:`~fgloc.sim.render.Scene` (texture, clouds) or once per
scene and camera (maps, noise, vignetting) and then reused for every frame, which is what makes the
renderer fast: a frame costs one small ``warpPerspective``, one full-size ``remap`` and a few cheap
passes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import fft as sfft
from scipy.interpolate import RectBivariateSpline

from fgloc.base.geometry.camera import Camera

# Standard deviation of the stored noise bank (DN around 128); frames scale it to the wanted sigma.
NOISE_BANK_SIGMA = 32.0
# Extra rows/columns of the noise bank: each frame takes a window at a random offset.
NOISE_BANK_MARGIN = 97


def _frequencies(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Frequency grids (cycles per texel) of an ``n`` x ``n`` real FFT: ``FX`` (n, n//2+1), ``FY``."""
    return np.meshgrid(np.fft.rfftfreq(n).astype(np.float32), np.fft.fftfreq(n).astype(np.float32))


def _spectral_field(rng: np.random.Generator, n: int, amplitude: np.ndarray) -> np.ndarray:
    """A periodic Gaussian random field (zero mean, unit std) with the given spectral amplitude on the
    real-FFT grid of :func:`_frequencies` (white noise shaped in the frequency domain)."""
    shape = amplitude.shape
    white = rng.standard_normal(shape, dtype=np.float32) + 1j * rng.standard_normal(shape, dtype=np.float32)
    field = sfft.irfft2(white * amplitude, s=(n, n), workers=1).astype(np.float32)
    field -= field.mean()
    return field / max(float(field.std()), 1e-12)


def _band(frequency: np.ndarray, low: float, high: float, slope: float) -> np.ndarray:
    """Power-law amplitude ``f^-slope`` between smooth cut-offs (cycles per texel)."""
    f = np.maximum(frequency, 1e-6)
    amplitude = f ** (-slope)
    amplitude *= 1.0 / (1.0 + (low / f) ** 4)  # high-pass at `low`
    amplitude *= np.exp(-((f / high) ** 2))  # low-pass at `high`
    return amplitude.astype(np.float32)


@dataclass(frozen=True)
class GroundStyle:
    """Colours (BGR, 0..255) and proportions of the procedural ground: grass, dry grass and soil
    colours, the fraction of soil, the strength of blade texture and of mid-scale brightness."""

    grass: tuple[float, float, float] = (55.0, 120.0, 75.0)
    dry_grass: tuple[float, float, float] = (80.0, 150.0, 160.0)
    soil: tuple[float, float, float] = (100.0, 130.0, 155.0)
    soil_fraction: float = 0.3
    blade_contrast: float = 0.15
    patch_contrast: float = 0.18


def make_ground_texture(seed: int, size: int, texel: float, style: GroundStyle) -> np.ndarray:
    """A periodic (tileable) BGR uint8 ground texture of ``size`` x ``size`` texels of ``texel`` m.

    Grass and soil areas come from a thresholded large-scale field; grass gets anisotropic blade
    noise at two orientations, soil speckle and pebbles; a mid-scale field varies brightness and
    dryness. All fields are periodic, so the texture tiles seamlessly (the warp uses BORDER_WRAP)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x6E0]))
    FX, FY = _frequencies(size)
    radius = np.hypot(FX, FY)
    metres = lambda m: texel / m  # noqa: E731 - spatial period (m) to cycles per texel
    angle_a, angle_b = rng.uniform(0, np.pi, 2)

    def blades(angle: float) -> np.ndarray:
        # Elongated in space along `angle` = narrow in frequency along it.
        along = FX * np.cos(angle) + FY * np.sin(angle)
        across = -FX * np.sin(angle) + FY * np.cos(angle)
        return (np.exp(-((along / 0.03) ** 2)) * np.exp(-((across / 0.25) ** 2))).astype(np.float32)

    filters = [
        _band(radius, metres(40.0), metres(4.0), 1.0),  # areas: grass vs soil
        _band(radius, metres(12.0), metres(0.4), 0.8),  # mid-scale brightness/dryness
        blades(angle_a),
        blades(angle_b),
        _band(radius, metres(0.5), 0.5, 0.3),  # speckle (soil)
        _band(radius, metres(2.0), metres(0.15), 1.2),  # clumps
    ]
    areas, mid, blade_a, blade_b, speckle, clumps = (_spectral_field(rng, size, f) for f in filters)
    threshold = np.quantile(areas, 1.0 - style.soil_fraction)
    soil = np.clip((areas - threshold) / 0.35 + 0.5, 0.0, 1.0)  # soft borders between areas
    soil = soil * soil * (3.0 - 2.0 * soil)
    dryness = np.clip(0.5 + 0.45 * mid, 0.0, 1.0)
    grass_color = (1.0 - dryness)[..., None] * np.array(style.grass, np.float32) + dryness[..., None] * np.array(
        style.dry_grass, np.float32
    ) * 0.8
    blade = 0.5 * (blade_a + blade_b)
    grass = grass_color * (1.0 + style.blade_contrast * blade + 0.12 * clumps)[..., None]
    pebbles = (speckle > 2.6).astype(np.float32) * 0.35
    ground_soil = np.array(style.soil, np.float32) * (1.0 + 0.12 * speckle + 0.1 * clumps + pebbles)[..., None]
    texture = (1.0 - soil)[..., None] * grass + soil[..., None] * ground_soil
    texture *= (1.0 + style.patch_contrast * mid)[..., None]
    return np.clip(texture, 0, 255).astype(np.uint8)


def make_pyramid(texture: np.ndarray, smallest: int = 32) -> list[np.ndarray]:
    """Halvings of a texture by exact 2x2 box averages (INTER_AREA), so every level still tiles."""
    levels = [texture]
    while levels[-1].shape[0] // 2 >= smallest:
        top = levels[-1]
        levels.append(cv2.resize(top, (top.shape[1] // 2, top.shape[0] // 2), interpolation=cv2.INTER_AREA))
    return levels


def make_cloud_field(seed: int, size: int = 256) -> np.ndarray:
    """A periodic float32 field in [0, 1]: 1 in sunlight, toward 0 under cloud shadows."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xC10D]))
    FX, FY = _frequencies(size)
    field = _spectral_field(rng, size, _band(np.hypot(FX, FY), 1.0 / size, 0.05, 1.3))
    cover = np.clip((field - 0.3) / 0.8, 0.0, 1.0)  # sparse clouds with soft edges
    return (1.0 - cover * cover * (3.0 - 2.0 * cover)).astype(np.float32)


def make_noise_bank(seed: int, width: int, height: int, channels: int) -> np.ndarray:
    """Gaussian noise around 128 with sigma :data:`NOISE_BANK_SIGMA` (uint8), larger than the image by
    :data:`NOISE_BANK_MARGIN` so that each frame reads a window at its own random offset."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x401E]))
    shape = (height + NOISE_BANK_MARGIN, width + NOISE_BANK_MARGIN) + ((channels,) if channels > 1 else ())
    noise = rng.standard_normal(shape, dtype=np.float32) * NOISE_BANK_SIGMA + 128.0
    return np.clip(np.rint(noise), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class CameraMaps:
    """For every raw (distorted) pixel: its undistorted pixel coordinate scaled into the ground canvas
    (``map_x``, ``map_y``, float32, for ``cv2.remap``), the canvas geometry (``origin`` = undistorted pixel at canvas pixel
    (0, 0), ``scale`` canvas px per px, ``size`` (w, h)) and the vignetting gain (uint8, 255 = 1)
    per raw pixel and per canvas pixel."""

    map_x: np.ndarray
    map_y: np.ndarray
    origin: tuple[float, float]
    scale: float
    size: tuple[int, int]
    vignetting: np.ndarray | None
    canvas_vignetting: np.ndarray | None


def undistorted_grid(camera: Camera, step: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted pixel coordinates of every raw pixel, computed exactly on a coarse grid (every
    ``step`` px) and interpolated by bicubic splines in between (the field is smooth; error well below
    1e-3 px for mild distortion). Returns float64 (H, W) arrays ``u``, ``v``."""
    width, height = camera.width, camera.height
    gx = np.arange(0, width + step, step, dtype=float)
    gy = np.arange(0, height + step, step, dtype=float)
    GX, GY = np.meshgrid(gx, gy)
    und = camera.undistort_pixels(np.column_stack([GX.ravel(), GY.ravel()]))
    xs = np.arange(width, dtype=float)
    ys = np.arange(height, dtype=float)
    u = RectBivariateSpline(gy, gx, und[:, 0].reshape(GX.shape), kx=3, ky=3)(ys, xs)
    v = RectBivariateSpline(gy, gx, und[:, 1].reshape(GX.shape), kx=3, ky=3)(ys, xs)
    return u, v


def make_camera_maps(camera: Camera, scale: float, vignetting: float) -> CameraMaps:
    """Remap tables from the ground canvas (undistorted space at ``scale``) to the raw image, and
    the vignetting gain ``1 - vignetting * (r / r_corner)^4`` (None when ``vignetting`` is 0)."""
    u, v = undistorted_grid(camera)
    margin = 2.0
    origin = (float(u.min()) - margin, float(v.min()) - margin)
    size = (int(np.ceil((u.max() - origin[0] + margin) * scale)) + 1, int(np.ceil((v.max() - origin[1] + margin) * scale)) + 1)
    map_x = ((u - origin[0]) * scale).astype(np.float32)
    map_y = ((v - origin[1]) * scale).astype(np.float32)
    gain = canvas_gain = None
    if vignetting > 0.0:
        cx, cy = camera.K[0, 2], camera.K[1, 2]

        def vignette(u: np.ndarray, v: np.ndarray) -> np.ndarray:
            r2 = ((u - cx) ** 2 + (v - cy) ** 2) / float(cx * cx + cy * cy)
            return np.clip(np.rint(255.0 * (1.0 - vignetting * r2 * r2)), 0, 255).astype(np.uint8)

        gain = vignette(np.arange(camera.width, dtype=float)[None, :], np.arange(camera.height, dtype=float)[:, None])
        # The same gain on the ground canvas: at the raw position of each canvas pixel.
        cu, cv = np.meshgrid(np.arange(size[0]) / scale + origin[0], np.arange(size[1]) / scale + origin[1])
        raw = camera.distort_pixels(np.column_stack([cu.ravel(), cv.ravel()]))
        canvas_gain = vignette(raw[:, 0], raw[:, 1]).reshape(size[1], size[0])
    return CameraMaps(map_x, map_y, origin, scale, size, gain, canvas_gain)
