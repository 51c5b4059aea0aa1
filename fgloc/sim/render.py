"""Rendered camera frames of a simulated flight, with the truth conic of every visible ring.

A frame is composed in this order (all in the true camera geometry of the :class:`World`):

1. ground: a procedural, tileable grass/soil texture (mip level chosen by ground resolution) warped
   by the ground-plane homography into an undistorted canvas (at ``Scene.ground_scale`` of the image
   resolution), darkened by drifting cloud shadows and by the shadows of the bird, rope and UAV,
   motion-blurred, then remapped to raw (distorted) pixels through precomputed tables; the ground is
   warped in 12 row bands, each with the camera pose at its rows' exposure time (rolling shutter);
2. bird: body (a capsule along the markers' axis), white marker plates, black annuli between the
   outer and inner ring circles; every outline vertex is projected with lens distortion at the
   exposure time of the row it lands on (exact rolling shutter), and drawn with supersampling (4x
   body, 8x plates and rings), so ring edges sit where the geometry says to ~0.01 px;
3. rope: the straight segment from the UAV attach point to the bird's top surface (on the line
   through the bird origin, where the dynamics' rope ends), drawn anti-aliased with its perspective
   width; it is in front of the bird and occludes markers when it crosses them;
4. motion blur of the bird region (a centred line kernel from the bird's image motion during the
   exposure), illumination gain (slow variation + auto-exposure flicker), sensor noise; vignetting
   is applied to the ground canvas and to the bird's colours.

Public API: :class:`Scene` (appearance, deterministic by seed; :meth:`Scene.from_seed`),
:func:`render_frame` -> :class:`RenderedFrame` (image + :class:`RingTruth` per visible ring),
:func:`render_flight` (video.mp4 or images/, truth_conics.csv, frames.csv),
:func:`render_marker_patch` -> :class:`MarkerPatch`. See docs/rendering.md.

Truth conics (:class:`RingTruth`) are in UNDISTORTED pixel coordinates (docs/design.md), of the ring's 3D
circle at the exposure time of the row of the marker's centre, computed with
:func:`fgloc.sim.world.circles_in_camera` like the conic simulator.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pandas as pd

from fgloc.base.atomic import atomic_write_csv
from fgloc.base.errors import SimulationError
from fgloc.base.flight import CONIC_COLUMNS, FRAMES_CSV, TRUTH_CONICS_CSV, Flight, FrameIndex, Ring
from fgloc.base.geometry.conics import circle_to_pixel_conic, matrix_to_coefficients
from fgloc.sim.render_assets import (
    NOISE_BANK_MARGIN,
    NOISE_BANK_SIGMA,
    CameraMaps,
    GroundStyle,
    make_camera_maps,
    make_cloud_field,
    make_ground_texture,
    make_noise_bank,
    make_pyramid,
)
from fgloc.sim.render_camera import H264Writer, VideoCodec, VideoRealism, apply_defocus, apply_sensor_table, sensor_table
from fgloc.sim.render_geometry import (
    SHIFT,
    FramePoses,
    blur_kernel,
    capsule_outline,
    circle_outline,
    distortion_limit,
    draw_supersampled,
    fixed_point,
    frame_poses,
    project_rolling,
    true_attach_point,
)
from fgloc.sim.world import World, circles_in_camera, interpolate_poses

VIDEO_FILE = "video.mp4"
IMAGES_DIR = "images"
TRUTH_SOURCE = "render-truth"
# The fourcc that this OpenCV wheel's FFmpeg writes into .mp4 and reads back (checked: 'avc1'/'H264'
# are not available in opencv-python-headless; 'mp4v' is MPEG-4 part 2).
VIDEO_FOURCC = "mp4v"

Color = tuple[float, float, float]


class ColorMode(str, Enum):
    """Rendered image format: single-channel grayscale or 3-channel BGR (both uint8)."""

    GRAY = "gray"
    BGR = "bgr"


def _gray(color: Color) -> float:
    b, g, r = color
    return 0.114 * b + 0.587 * g + 0.299 * r


@dataclass(frozen=True)
class Scene:
    """Appearance of the rendered world, deterministic given ``seed``.

    Ground: ``ground_up`` (m, the up coordinate of the flat ground; None = the origin's height, or
    20 m below the bird's lowest point when the bird flies lower than 2 m above it), texture of
    ``texture_size`` texels of ``texel`` m in ``ground_style``, rendered at ``ground_scale`` of the
    image resolution. Illumination: overall ``brightness`` varying by ``brightness_variation`` over
    ``brightness_period`` s plus auto-exposure ``flicker`` (period ``flicker_period`` s), cloud shadows
    of depth ``cloud_shadow`` over a ``cloud_scale`` m tile drifting with ``wind`` (m/s E, N), sun at
    ``sun_azimuth`` (rad from North toward East) and ``sun_elevation`` (rad), cast shadows of depth
    ``shadow_strength``. Bird: capsule ``body_length`` x ``body_width`` (m) of ``body_color`` with a
    lighter ``stripe_color`` stripe, top surface at ``body_top`` (m in L; None = highest marker),
    white plates ``plate_margin`` m wider than the outer ring, ring and plate colours. Rope:
    ``rope_diameter`` (m), ``rope_color``, not drawn closer than ``rope_near`` m to the camera (out of
    focus). Camera: ``exposure`` (s, for motion blur), ``noise_sigma`` (DN, signal-independent read
    noise), ``shot_noise`` (DN at full scale: photon noise of sigma ``shot_noise * sqrt(I / 255)``,
    0 = off, costs ~5 ms per frame), ``vignetting`` (gain loss at the corners), ``supersample``
    factor, output ``color`` mode. ``realism``: what the camera does to the light before the file
    (defocus, sensor noise in linear light under the gamma curve, H.264; :class:`VideoRealism`);
    off by default here, so that a Scene gives the exact frames the vision's own accuracy is
    measured on; ``fgloc simulate --render`` turns the GoPro settings on."""

    seed: int = 0
    color: ColorMode = ColorMode.GRAY
    ground_up: float | None = None
    texture_size: int = 2048
    texel: float = 0.04
    ground_style: GroundStyle = GroundStyle()
    ground_scale: float = 0.5
    brightness: float = 1.0
    brightness_variation: float = 0.1
    brightness_period: float = 45.0
    flicker: float = 0.02
    flicker_period: float = 6.0
    phase: float = 0.0
    cloud_shadow: float = 0.35
    cloud_scale: float = 400.0
    wind: tuple[float, float] = (4.0, 1.5)
    sun_azimuth: float = 2.4
    sun_elevation: float = 0.9
    shadow_strength: float = 0.45
    body_length: float = 1.2
    body_width: float = 0.25
    body_color: Color = (30.0, 120.0, 230.0)
    stripe_color: Color = (90.0, 170.0, 250.0)
    body_top: float | None = None
    plate_margin: float = 0.025
    plate_color: Color = (235.0, 235.0, 235.0)
    ring_color: Color = (22.0, 22.0, 22.0)
    rope_diameter: float = 0.006
    rope_color: Color = (40.0, 200.0, 220.0)
    rope_near: float = 0.05
    exposure: float = 0.002
    noise_sigma: float = 2.0
    shot_noise: float = 0.0
    vignetting: float = 0.15
    supersample: int = 8
    realism: VideoRealism = VideoRealism.off()
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @staticmethod
    def from_seed(seed: int, color: ColorMode = ColorMode.GRAY, **overrides) -> "Scene":
        """A scene whose appearance (ground colours and mix, illumination, sun, clouds, bird and rope
        colours, exposure and noise levels) is drawn from realistic ranges by ``seed``; keyword
        ``overrides`` replace any drawn field."""
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5CE9E]))
        def jitter(color: Color, amount: float) -> Color:
            # One brightness factor for all channels (keeps greys grey) and a slight per-channel tint.
            gain = rng.uniform(1 - amount, 1 + amount)
            return tuple(float(np.clip(c * gain * rng.uniform(0.97, 1.03), 0, 255)) for c in color)

        style = GroundStyle(
            grass=jitter(GroundStyle.grass, 0.25),
            dry_grass=jitter(GroundStyle.dry_grass, 0.2),
            soil=jitter(GroundStyle.soil, 0.25),
            soil_fraction=float(rng.uniform(0.05, 0.6)),
            blade_contrast=float(rng.uniform(0.12, 0.3)),
            patch_contrast=float(rng.uniform(0.08, 0.25)),
        )
        bodies = [(30.0, 120.0, 230.0), (40.0, 40.0, 200.0), (200.0, 200.0, 200.0), (60.0, 60.0, 60.0), (30.0, 200.0, 230.0)]
        body = jitter(bodies[int(rng.integers(len(bodies)))], 0.1)
        values = dict(
            seed=seed,
            color=color,
            ground_style=style,
            brightness=float(rng.uniform(0.8, 1.15)),
            brightness_variation=float(rng.uniform(0.03, 0.15)),
            brightness_period=float(rng.uniform(25.0, 90.0)),
            flicker=float(rng.uniform(0.0, 0.04)),
            flicker_period=float(rng.uniform(3.0, 10.0)),
            phase=float(rng.uniform(0, 2 * np.pi)),
            cloud_shadow=float(rng.uniform(0.0, 0.5)),
            wind=(float(rng.normal(0, 4)), float(rng.normal(0, 4))),
            sun_azimuth=float(rng.uniform(0, 2 * np.pi)),
            sun_elevation=float(rng.uniform(np.radians(25), np.radians(70))),
            shadow_strength=float(rng.uniform(0.3, 0.6)),
            body_color=body,
            stripe_color=tuple(min(255.0, 1.35 * c + 20) for c in body),
            plate_color=jitter((235.0, 235.0, 235.0), 0.05),
            ring_color=jitter((22.0, 22.0, 22.0), 0.3),
            rope_color=jitter([(40.0, 200.0, 220.0), (220.0, 220.0, 220.0), (40.0, 40.0, 40.0)][int(rng.integers(3))], 0.1),
            exposure=float(rng.uniform(0.0005, 0.004)),
            noise_sigma=float(rng.uniform(1.0, 4.0)),
            shot_noise=float(rng.uniform(0.0, 3.0)),
            vignetting=float(rng.uniform(0.05, 0.25)),
        )
        values.update(overrides)
        return Scene(**values)

    @property
    def channels(self) -> int:
        """1 for grayscale images, 3 for BGR."""
        return 1 if self.color is ColorMode.GRAY else 3

    def paint(self, color: Color, gain: float = 1.0) -> tuple:
        """A colour in this scene's image format for cv2 drawing, scaled by ``gain``."""
        if self.color is ColorMode.GRAY:
            return (float(np.clip(_gray(color) * gain, 0, 255)),)
        return tuple(float(np.clip(c * gain, 0, 255)) for c in color)

    # -- cached assets ---------------------------------------------------------------------------

    def pyramid(self) -> list[np.ndarray]:
        """Ground texture mip levels, each as a 2x2 mosaic of the tile (computed once per scene)."""
        if "pyramid" not in self._cache:
            texture = make_ground_texture(self.seed, self.texture_size, self.texel, self.ground_style)
            if self.color is ColorMode.GRAY:
                texture = cv2.cvtColor(texture, cv2.COLOR_BGR2GRAY)
            self._cache["pyramid"] = [np.tile(level, (2, 2) + (1,) * (level.ndim - 2)) for level in make_pyramid(texture)]
        return self._cache["pyramid"]

    def clouds(self) -> np.ndarray:
        """Cloud-shadow field, uint8 (255 = sunlit), in the image's channel count."""
        if "clouds" not in self._cache:
            field = make_cloud_field(self.seed)
            light = np.clip(np.rint(255.0 * (1.0 - self.cloud_shadow * (1.0 - field))), 0, 255).astype(np.uint8)
            self._cache["clouds"] = light
        return self._cache["clouds"]

    def sensor_lookup(self) -> np.ndarray:
        """The realism's sensor as a lookup over (grey, noise-bank byte) (computed once per scene)."""
        if "sensor" not in self._cache:
            self._cache["sensor"] = sensor_table(self.realism, NOISE_BANK_SIGMA)
        return self._cache["sensor"]

    def camera_assets(self, world: World) -> "_CameraAssets":
        """Remap tables, vignetting and noise bank for the world's camera (computed once per camera)."""
        model = world.config.camera.model
        key = (model.width, model.height, tuple(np.ravel(model.K)), tuple(np.ravel(model.distortion)))
        if self._cache.get("camera_key") != key:
            maps = make_camera_maps(model, self.ground_scale, self.vignetting)
            noisy = self.noise_sigma > 0 or self.shot_noise > 0 or self.realism.gamma_sensor
            noise = make_noise_bank(self.seed, model.width, model.height, self.channels) if noisy else None
            self._cache["camera"] = _CameraAssets(maps, noise, distortion_limit(model))
            self._cache["camera_key"] = key
        return self._cache["camera"]


@dataclass(frozen=True)
class _CameraAssets:
    maps: CameraMaps
    noise: np.ndarray | None
    limit: float


@dataclass(frozen=True)
class RingTruth:
    """Truth of one visible ring in a rendered frame: the conic (3x3, UNDISTORTED pixels, normalized),
    the true exposure ``time`` it is taken at (row of the marker centre), the marker centre in raw
    pixels, the ring's raw-pixel bounding box ``(u0, v0, u1, v1)`` and ``score``, the fraction of
    the ring's outline not covered by the rope (1 = unoccluded)."""

    marker: int
    ring: Ring
    conic: np.ndarray
    time: float
    center_raw: np.ndarray
    box: tuple[float, float, float, float]
    score: float


@dataclass(frozen=True)
class RenderedFrame:
    """A rendered raw (distorted) image, uint8 (H, W) or (H, W, 3), its frame stamp ``t`` and the
    truth of every ring entirely inside the image (``rings``). ``bird_box`` is the raw-pixel box
    ``(x0, y0, x1, y1)`` drawn for the bird (None when out of view); ``rope`` the rope's raw-pixel
    centreline (N, 2) and widths (N,) (empty when not in view)."""

    image: np.ndarray
    t: float
    rings: list[RingTruth]
    bird_box: tuple[int, int, int, int] | None
    rope: tuple[np.ndarray, np.ndarray]

    def ring(self, marker: int, ring: Ring | str) -> RingTruth | None:
        """The truth of one ring, or None when it is not (entirely) visible."""
        for truth in self.rings:
            if truth.marker == marker and truth.ring is Ring(ring):
                return truth
        return None


# ------------------------------------------------------------------------------------------------
# Frame composition


def _ground_up(world: World, scene: Scene) -> float:
    if scene.ground_up is not None:
        return float(scene.ground_up)
    lowest = float(np.min(world.bird.position[:, 2]))
    return 0.0 if lowest > 2.0 else lowest - 20.0


def _sun_direction(scene: Scene) -> np.ndarray:
    """Unit vector from the ground toward the sun (ENU)."""
    ce = math.cos(scene.sun_elevation)
    return np.array([ce * math.sin(scene.sun_azimuth), ce * math.cos(scene.sun_azimuth), math.sin(scene.sun_elevation)])


def _on_ground(points_G: np.ndarray, ground_up: float, sun: np.ndarray) -> np.ndarray:
    """Shadows of G points on the ground plane (along the sun's rays)."""
    depth = (points_G[:, 2] - ground_up) / sun[2]
    return points_G - depth[:, None] * sun


class _Canvas:
    """The undistorted ground canvas of one frame: canvas pixel ``c = scale * (undistorted - origin)``."""

    def __init__(self, assets: _CameraAssets, K: np.ndarray, R_CG: np.ndarray, p_C: np.ndarray):
        maps = assets.maps
        s, (ox, oy) = maps.scale, maps.origin
        self.SK = np.array([[s, 0.0, -s * ox], [0.0, s, -s * oy], [0.0, 0.0, 1.0]]) @ K
        self.R_CG, self.p_C, self.size = R_CG, p_C, maps.size

    def project(self, points_G: np.ndarray) -> np.ndarray:
        X = (points_G - self.p_C) @ self.R_CG.T
        h = X @ self.SK.T
        return h[:, :2] / h[:, 2:3]

    def plane_homography(self, origin_G: np.ndarray, unit: float) -> np.ndarray:
        """Homography from texel coordinates of a ground tile (``unit`` m per texel, texel (0, 0) at
        ``origin_G``) to the canvas."""
        M = np.column_stack([unit * self.R_CG[:, 0], unit * self.R_CG[:, 1], self.R_CG @ (origin_G - self.p_C)])
        return self.SK @ M


def _tile_origin(p_C: np.ndarray, tile: float, ground_up: float, drift: np.ndarray = np.zeros(2)) -> np.ndarray:
    """A tile corner near the camera's nadir, so that homography translations stay small (the tile
    repeats, so any corner gives the same picture)."""
    east, north = np.floor((p_C[:2] - drift) / tile) * tile + drift
    return np.array([east, north, ground_up])


def _render_ground(world: World, scene: Scene, poses: FramePoses, assets: _CameraAssets, bird_shadow: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """The raw-pixel ground image and the cloud light factor at the bird (1 = sunlit)."""
    K = poses.camera.K
    t_center = float(world.exposure_time(poses.t_frame))
    R_GC, p_C = world.camera_pose(t_center)
    canvas_view = _Canvas(assets, K, R_GC.T, p_C)
    ground_up = _ground_up(world, scene)
    height_above = p_C[2] - ground_up
    axis_up = -R_GC[2, 2]  # cosine between the optical axis and the downward vertical
    distance = height_above / max(axis_up, 0.2)
    canvas = _warp_ground(world, scene, poses, assets, canvas_view, ground_up)
    width, height = canvas_view.size

    # Cloud shadows: a coarse warp of the drifting cloud field, upsampled.
    clouds = scene.clouds()
    drift = np.asarray(scene.wind, float) * t_center
    cloud_unit = scene.cloud_scale / clouds.shape[0]
    coarse = 8
    H_cloud = np.diag([1.0 / coarse, 1.0 / coarse, 1.0]) @ canvas_view.plane_homography(
        _tile_origin(p_C, scene.cloud_scale, ground_up, drift), cloud_unit
    )
    small = cv2.warpPerspective(clouds, H_cloud, (width // coarse + 2, height // coarse + 2), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    light = cv2.resize(small, None, fx=coarse, fy=coarse, interpolation=cv2.INTER_LINEAR)[:height, :width]
    if assets.maps.canvas_vignetting is not None:
        light = cv2.multiply(light, assets.maps.canvas_vignetting, scale=1.0 / 255.0)
    if scene.channels == 3:
        light = cv2.cvtColor(light, cv2.COLOR_GRAY2BGR)
    canvas = cv2.multiply(canvas, light, scale=1.0 / 255.0)

    # Cast shadows of the bird, rope and UAV.
    sun = _sun_direction(scene)
    metres_per_px = distance / (K[0, 0] * assets.maps.scale)
    for polygon_G in bird_shadow:
        # Penumbra: the sun's angular radius (4.65 mrad) times the caster's height above ground.
        penumbra = 0.00465 * max(float(np.mean(polygon_G[:, 2])) - ground_up, 0.0) / sun[2] / metres_per_px
        _darken(canvas, canvas_view.project(_on_ground(polygon_G, ground_up, sun)), scene.shadow_strength, penumbra)

    _fill_sky(canvas, canvas_view, scene)  # after the ground's shading, which does not apply to it

    # Motion blur of the ground, from the image motion of the ground point on the optical axis.
    nadir = p_C + R_GC[:, 2] * (height_above / max(axis_up, 0.2))
    def canvas_at(t: float) -> np.ndarray:
        R, p = world.camera_pose(t)
        return _Canvas(assets, K, R.T, p).project(nadir[None, :])[0]

    half = 0.5 * scene.exposure
    kernel = blur_kernel(canvas_at(t_center + half) - canvas_at(t_center - half))
    if kernel is not None:
        canvas = cv2.filter2D(canvas, -1, kernel, borderType=cv2.BORDER_REPLICATE)
    maps = assets.maps
    image = cv2.remap(canvas, maps.map_x, maps.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    # The cloud light on the bird: the cloud field where the sun ray through the bird meets the ground.
    _, p_L = world.bird_pose(t_center)
    shade_point = _on_ground(p_L[None, :], ground_up, sun)[0, :2] - drift
    index = (shade_point / cloud_unit) % clouds.shape[0]
    bird_light = float(cv2.getRectSubPix(clouds.astype(np.float32), (1, 1), (float(index[0]), float(index[1])))[0, 0]) / 255.0
    return image, bird_light


GROUND_BANDS = 12


def _warp_ground(world: World, scene: Scene, poses: FramePoses, assets: _CameraAssets, view: _Canvas, ground_up: float) -> np.ndarray:
    """Warp the ground texture into the canvas, in horizontal bands each at its rows' exposure time
    (rolling shutter; bands are ~60 canvas rows, so the residual step between bands is 1/12 of
    the ground's motion during the readout, well below a pixel at survey speeds).

    The mip level matches the ground resolution at the optical axis; texels are read from a 2x2
    mosaic of the tile, placed so that the whole footprint falls inside it when it is smaller than
    a tile (the fast path of warpPerspective)."""
    K = poses.camera.K
    height_above = view.p_C[2] - ground_up
    if height_above <= 0.5:
        raise SimulationError(f"camera is {height_above:.2f} m above the ground plane at t={poses.t_frame:.3f} s")
    distance = height_above / max(-view.R_CG[2, 2], 0.2)
    footprint = distance / (K[0, 0] * assets.maps.scale)
    pyramid = scene.pyramid()
    level = int(np.clip(np.floor(np.log2(max(footprint / scene.texel, 1.0))), 0, len(pyramid) - 1))
    width, height = view.size
    corners = np.array([[0.0, 0.0, 1.0], [width, 0.0, 1.0], [width, height, 1.0], [0.0, height, 1.0]])
    # Ground points of the canvas corners (None beyond the horizon).
    rays = corners @ np.linalg.inv(view.SK).T @ view.R_CG  # rows: ray directions in G
    hits = rays[:, 2] < -1e-3
    mosaic = pyramid[level]
    unit = scene.texel * (1 << level)
    tile = unit * (mosaic.shape[0] // 2)  # the same ground size at every level
    origin = _tile_origin(view.p_C, tile, ground_up)
    if hits.all():
        ground = view.p_C[:2] + rays[:, :2] * ((ground_up - view.p_C[2]) / rays[:, 2])[:, None]
        low, high = ground.min(axis=0) - 1.0, ground.max(axis=0) + 1.0
        if np.max(high - low) < tile:
            origin = np.array([*(np.floor(low / tile) * tile), ground_up])
    # Otherwise (horizon in view, or a footprint larger than a tile) texel coordinates leave the
    # mosaic and wrap: slower, still correct since the mosaic is periodic.
    canvas = np.empty((height, width) + ((scene.channels,) if scene.channels > 1 else ()), np.uint8)
    bands = GROUND_BANDS if world.config.camera.readout > 0 else 1
    edges = np.linspace(0, height, bands + 1).round().astype(int)
    s, oy = assets.maps.scale, assets.maps.origin[1]
    # Each band's exposure time from its middle row (undistorted rows ~ raw rows here).
    rows = np.clip(0.5 * (edges[:-1] + edges[1:]) / s + oy, 0.0, poses.camera.height - 1.0)
    R_GC_bands, p_C_bands = world.camera_poses(np.atleast_1d(world.exposure_time(poses.t_frame, rows)))
    for y0, y1, R_GC, p_C in zip(edges[:-1], edges[1:], R_GC_bands, p_C_bands):
        band_view = _Canvas(assets, K, R_GC.T, p_C)
        H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -float(y0)], [0.0, 0.0, 1.0]]) @ band_view.plane_homography(origin, unit)
        canvas[y0:y1] = cv2.warpPerspective(mosaic, H, (width, y1 - y0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return canvas


def _fill_sky(canvas: np.ndarray, view: _Canvas, scene: Scene) -> None:
    """Paint canvas pixels whose rays do not hit the ground (at or above the horizon) with sky."""
    # Up component of the viewing ray of canvas pixel x: l . x with l = (SK)^-T R_CG e_up.
    line = np.linalg.inv(view.SK).T @ view.R_CG[:, 2]
    width, height = view.size
    corners = np.array([[0, 0, 1], [width - 1, 0, 1], [width - 1, height - 1, 1], [0, height - 1, 1]], float)
    margin = 0.02 * np.linalg.norm(line[:2]) * max(width, height)  # a little below the horizon
    values = corners @ line + margin
    if np.all(values < 0.0):
        return
    polygon = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        va, vb = values[k], values[(k + 1) % 4]
        if va >= 0.0:
            polygon.append(a[:2])
        if (va >= 0.0) != (vb >= 0.0):
            polygon.append((a + (b - a) * va / (va - vb))[:2])
    if len(polygon) >= 3:
        cv2.fillPoly(canvas, [fixed_point(np.array(polygon))], scene.paint((235.0, 215.0, 200.0)), cv2.LINE_AA, SHIFT)


def _darken(canvas: np.ndarray, polygon: np.ndarray, strength: float, penumbra: float) -> None:
    """Multiply the canvas by ``1 - strength`` inside a polygon (canvas px), with a soft edge of
    about ``penumbra`` px."""
    if not np.all(np.isfinite(polygon)):
        return
    width, height = canvas.shape[1], canvas.shape[0]
    sigma = max(0.7, 0.5 * penumbra)
    pad = int(np.ceil(3 * sigma)) + 2
    x0, y0 = np.floor(polygon.min(axis=0)).astype(int) - pad
    x1, y1 = np.ceil(polygon.max(axis=0)).astype(int) + pad + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
    if x1 - x0 < 2 or y1 - y0 < 2 or (x1 - x0) * (y1 - y0) > 4e6:
        return
    mask = np.zeros((y1 - y0, x1 - x0), np.float32)
    cv2.fillPoly(mask, [fixed_point(polygon - [x0, y0])], 1.0, cv2.LINE_AA, SHIFT)
    mask = cv2.GaussianBlur(mask, (0, 0), sigma)
    factor = 1.0 - strength * mask
    patch = canvas[y0:y1, x0:x1].astype(np.float32)
    patch *= factor[..., None] if patch.ndim == 3 else factor
    canvas[y0:y1, x0:x1] = np.clip(patch + 0.5, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class _BirdShape:
    outline_L: np.ndarray  # (N, 3) in L
    color: Color
    marker: int | None = None
    ring: Ring | None = None


def _bird_layout(world: World, scene: Scene, depth: float, focal: float) -> tuple[list[_BirdShape], np.ndarray]:
    """Outlines in L (painter's order) for a bird ``depth`` m from a camera of ``focal`` px, and the
    rope's end on the bird (L): where it enters the top surface, on the z axis (the rope's line)."""
    markers = world.config.markers
    centers = np.array([world.t_LF[m.id] for m in markers])
    top = float(np.max(centers[:, 2])) if scene.body_top is None else float(scene.body_top)
    if len(centers) >= 2:
        spread = centers[:, :2] - centers[:, :2].mean(axis=0)
        axis = np.linalg.svd(spread)[2][0]
    else:
        axis = np.array([0.0, 1.0])
    span = float(np.max(np.abs(centers[:, :2] @ axis))) if len(centers) else 0.0
    outer = max(m.radius(Ring.OUTER) for m in markers)
    length = max(scene.body_length, 2.0 * (span + outer + scene.plate_margin) + 0.1)
    body_center = np.array([0.0, 0.0, top])
    shapes = [
        _BirdShape(capsule_outline(body_center, axis, length, scene.body_width, 160), scene.body_color),
        _BirdShape(capsule_outline(body_center, axis, 0.92 * length, 0.3 * scene.body_width, 120), scene.stripe_color),
    ]
    for marker in markers:
        c = world.t_LF[marker.id]
        for radius, color, ring in (
            (marker.radius(Ring.OUTER) + scene.plate_margin, scene.plate_color, None),
            (marker.radius(Ring.OUTER), scene.ring_color, Ring.OUTER),
            (marker.radius(Ring.INNER), scene.plate_color, Ring.INNER),
        ):
            outline = circle_outline(c, radius, _outline_count(radius, depth, focal))
            shapes.append(_BirdShape(outline, color, marker.id if ring else None, ring))
    return shapes, np.array([0.0, 0.0, world.bird_top_height])


# Chord length (px) of the polygons that draw rings and plates. With 0.75 px chords the rasterized
# rings measured 0.030 (outer) and 0.031 px (inner) smaller than their truth conics under the
# vision's gradient-maximum edges, with 0.1 px chords 0.018 and 0.017 px (flight2 frames without
# blur or noise, benchmarks/ring_edge_bias.py); the rest is estimated by the fixes as an edge offset.
_CHORD_PX = 0.1


def _outline_count(radius: float, depth: float, focal: float) -> int:
    """Vertices for a circle so that chords are <= :data:`_CHORD_PX`."""
    return int(np.clip(np.ceil(2.0 * np.pi * focal * radius / max(depth, 0.1) / _CHORD_PX), 48, 8192))


def _point_segment_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of (N, 2) points to a polyline (M, 2)."""
    if len(line) < 2:
        return np.full(len(points), np.inf)
    a, b = line[:-1], line[1:]
    ab = b - a
    ap = points[:, None, :] - a[None, :, :]
    t = np.clip(np.sum(ap * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - closest, axis=2), axis=1)


def _rope_geometry(poses: FramePoses, scene: Scene, top_L: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Raw-pixel centreline (N, 2) and widths (N,) of the visible rope (rolling shutter per point)."""
    camera = poses.camera
    t_center = poses.row_times(np.array([0.5 * (camera.height - 1)]))
    end = poses.bird_points(top_L[None, :], t_center)[0]
    z_start, z_end = poses.A_C[2], end[2]
    if z_end <= scene.rope_near:
        return np.zeros((0, 2)), np.zeros(0)
    z_first = max(z_start, scene.rope_near)
    # Uniform in inverse depth: roughly uniform spacing in the image.
    inverse = np.linspace(1.0 / z_first, 1.0 / z_end, 160)
    fraction = np.clip((1.0 / inverse - z_start) / (z_end - z_start), 0.0, 1.0) if z_end != z_start else np.linspace(0, 1, 160)
    projection = project_rolling(poses, lambda times: poses.rope_points(fraction, top_L, times), len(fraction), limit)
    keep = projection.valid
    widths = camera.K[0, 0] * scene.rope_diameter / np.maximum(projection.X[:, 2], 1e-3)
    return projection.uv[keep], widths[keep]


def _draw_rope(image: np.ndarray, line: np.ndarray, widths: np.ndarray, color: tuple) -> None:
    """Fill the rope strip anti-aliased. cv2's LINE_AA fill spreads edges by about 0.5 px on each
    side; the half-width is reduced by that much so the rope's ink matches its width."""
    if len(line) < 2:
        return
    tangent = np.gradient(line, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    half = np.maximum(0.5 * widths - 0.5, 0.3)[:, None]
    polygon = np.vstack([line + half * normal, (line - half * normal)[::-1]])
    cv2.fillPoly(image, [fixed_point(polygon)], color, cv2.LINE_AA, SHIFT)


_UAV_CROSS = np.array(
    [[0.55, 0.06], [0.06, 0.06], [0.06, 0.55], [-0.06, 0.55], [-0.06, 0.06], [-0.55, 0.06],
     [-0.55, -0.06], [-0.06, -0.06], [-0.06, -0.55], [0.06, -0.55], [0.06, -0.06], [0.55, -0.06]]
)  # the UAV's outline in B (m) for its cast shadow: four arms


def _shadow_casters(world: World, scene: Scene, body_L: np.ndarray, top_L: np.ndarray, t: float) -> list[np.ndarray]:
    """Polygons in G (at true time ``t``) whose shadows fall on the ground: bird body, rope, UAV."""
    R_GL, p_L = world.bird_pose(t)
    R_GB, p_B = (a[0] for a in interpolate_poses(world.uav, t))
    attach = p_B + R_GB @ true_attach_point(world)
    top = p_L + R_GL @ top_L
    side = np.cross(top - attach, [0.0, 0.0, 1.0])
    side = side / max(float(np.linalg.norm(side)), 1e-9) * 0.5 * scene.rope_diameter
    uav = np.column_stack([_UAV_CROSS, np.zeros(len(_UAV_CROSS))]) @ R_GB.T + p_B
    return [body_L @ R_GL.T + p_L, np.array([attach + side, top + side, top - side, attach - side]), uav]


def _box(points: np.ndarray, pad: int, width: int, height: int) -> tuple[int, int, int, int] | None:
    """Integer pixel box around points grown by ``pad``, clipped to the image (None if empty)."""
    x0, y0 = np.floor(points.min(axis=0)).astype(int) - pad
    x1, y1 = np.ceil(points.max(axis=0)).astype(int) + pad + 1
    x0, y0, x1, y1 = max(int(x0), 0), max(int(y0), 0), min(int(x1), width), min(int(y1), height)
    return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None


def _supersampling(box: tuple[int, int, int, int], wanted: int) -> int:
    """The supersampling factor, reduced for huge boxes (bird very close) to bound memory."""
    area = (box[2] - box[0]) * (box[3] - box[1])
    return int(max(1, min(wanted, math.floor(math.sqrt(16e6 / area)))))


def render_frame(world: World, scene: Scene, t_frame: float) -> RenderedFrame:
    """Render the raw (distorted) camera image of the frame stamped ``t_frame`` (frames.csv time;
    the true exposure is ``World.exposure_time``) and the truth conic of every ring entirely inside
    it. Deterministic: the same world, scene and stamp give the same image."""
    camera = world.config.camera.model
    width, height = camera.width, camera.height
    assets = scene.camera_assets(world)
    poses = frame_poses(world, t_frame, scene.exposure)
    limit = assets.limit
    t_center = float(poses.row_times(np.array([0.5 * (height - 1)]))[0])

    # Circle vertex counts follow the bird's projected size.
    depth = float(poses.bird_points(np.zeros((1, 3)), np.array([t_center]))[0, 2])
    shapes, top_L = _bird_layout(world, scene, depth, float(camera.K[0, 0]))
    image, bird_light = _render_ground(world, scene, poses, assets, _shadow_casters(world, scene, shapes[0].outline_L, top_L, t_center))

    # -- bird: every outline vertex and marker centre projected at once, with the rolling shutter
    markers = world.config.markers
    centers_L = np.array([world.t_LF[m.id] for m in markers])
    points_L = np.vstack([shape.outline_L for shape in shapes] + [centers_L])
    projection = project_rolling(poses, lambda times: poses.bird_points(points_L, times), len(points_L), limit)
    splits = np.cumsum([len(shape.outline_L) for shape in shapes])
    uvs, valids = np.split(projection.uv, splits), np.split(projection.valid, splits)
    centers = {m.id: (projection.uv[splits[-1] + k], bool(projection.valid[splits[-1] + k]), float(projection.time[splits[-1] + k])) for k, m in enumerate(markers)}
    # The bird is small: one vignetting gain (at its centre) and one cloud light for all of it.
    light = bird_light
    if assets.maps.vignetting is not None and centers:
        u, v = np.clip(np.rint(np.mean([c[0] for c in centers.values()], axis=0)).astype(int), 0, [width - 1, height - 1])
        light *= float(assets.maps.vignetting[v, u]) / 255.0
    body, plates = [], {}
    ring_outlines: dict[tuple[int, Ring], tuple[np.ndarray, bool]] = {}
    for shape, uv, valid in zip(shapes, uvs, valids):
        if shape.ring is not None:
            ring_outlines[(shape.marker, shape.ring)] = (uv, bool(valid.all()))
        if not valid.all():
            continue
        polygon = (uv, scene.paint(shape.color, light))
        if shape.marker is None:
            body.append(polygon)
        else:
            plates.setdefault(shape.marker, []).append(polygon)
    drawn = [p for p, _ in body] + [p for group in plates.values() for p, _ in group]
    bird_box = _box(np.vstack(drawn), 2, width, height) if drawn else None
    if bird_box is not None:
        # Body at 4x supersampling, each marker plate at the full factor in its own box (painting
        # over the already anti-aliased body composites the plate's partial pixels correctly).
        if body:
            draw_supersampled(image, bird_box, body, _supersampling(bird_box, min(4, scene.supersample)))
        for group in plates.values():
            box = _box(np.vstack([p for p, _ in group]), 2, width, height)
            if box is not None:
                draw_supersampled(image, box, group, _supersampling(box, scene.supersample))

    # -- rope, in front of the bird
    if scene.rope_diameter > 0:
        rope_line, rope_widths = _rope_geometry(poses, scene, top_L, limit)
    else:
        rope_line, rope_widths = np.zeros((0, 2)), np.zeros(0)
    _draw_rope(image, rope_line, rope_widths, scene.paint(scene.rope_color, light))

    # -- truth conics of rings entirely inside the image
    rings = _ring_truths(world, camera, centers, ring_outlines, rope_line, rope_widths)

    # -- motion blur of the bird region, from the bird's image motion during the exposure
    if bird_box is not None:
        half = 0.5 * scene.exposure
        moved = camera.project(poses.bird_points(np.repeat(top_L[None, :], 2, 0), np.array([t_center - half, t_center + half])))
        kernel = blur_kernel(moved[1] - moved[0])
        if kernel is not None:
            _blur_region(image, bird_box, kernel)

    image = apply_defocus(image, scene.realism.defocus_sigma)
    image = _finish(image, scene, assets, t_frame, t_center)
    return RenderedFrame(image, float(t_frame), rings, bird_box, (rope_line, rope_widths))


def _blur_region(image: np.ndarray, box: tuple[int, int, int, int], kernel: np.ndarray) -> None:
    """Filter ``image`` in place within ``box`` grown by the kernel radius (read with a margin, so
    the written part sees real neighbours, not a replicated border)."""
    height, width = image.shape[:2]
    r = kernel.shape[0] // 2 + 1
    x0, y0, x1, y1 = box
    px0, py0, px1, py1 = max(x0 - 2 * r, 0), max(y0 - 2 * r, 0), min(x1 + 2 * r, width), min(y1 + 2 * r, height)
    blurred = cv2.filter2D(image[py0:py1, px0:px1], -1, kernel, borderType=cv2.BORDER_REPLICATE)
    ix0, iy0, ix1, iy1 = max(x0 - r, 0), max(y0 - r, 0), min(x1 + r, width), min(y1 + r, height)
    image[iy0:iy1, ix0:ix1] = blurred[iy0 - py0 : iy1 - py0, ix0 - px0 : ix1 - px0]


def _ring_truths(world: World, camera, centers: dict, outlines: dict, rope_line: np.ndarray, rope_widths: np.ndarray) -> list[RingTruth]:
    """Truth of every ring whose drawn outline is entirely inside the image and faces the camera,
    at the exposure time of its marker centre's row (as the conic simulator does)."""
    width, height = camera.width, camera.height
    truths = []
    for marker in world.config.markers:
        center_raw, valid, t_exposure = centers[marker.id]
        if not valid:
            continue
        for circle in circles_in_camera(world, t_exposure):
            if circle.marker != marker.id:
                continue
            uv, drawn = outlines.get((marker.id, circle.ring), (None, False))
            if uv is None or not drawn:
                continue
            inside = (uv[:, 0] >= 0) & (uv[:, 0] <= width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= height - 1)
            if not (np.all(inside) and float(circle.normal @ circle.center) < 0.0):
                continue
            score = 1.0
            reach = 0.5 * float(np.max(rope_widths)) + 1.0 if len(rope_widths) else 0.0
            if len(rope_line) >= 2 and _boxes_overlap(uv, rope_line, reach):
                # Only the rope segments near the ring matter.
                low, high = uv.min(axis=0) - reach, uv.max(axis=0) + reach
                a, b = rope_line[:-1], rope_line[1:]
                near = np.all(np.minimum(a, b) <= high, axis=1) & np.all(np.maximum(a, b) >= low, axis=1)
                keep = np.flatnonzero(near)
                if len(keep):
                    index = np.unique(np.concatenate([keep, keep + 1]))
                    line, widths = rope_line[index], rope_widths[index]
                    covered = _point_segment_distance(uv, line) < 0.5 * _nearest_width(uv, line, widths) + 0.75
                    score = 1.0 - float(np.mean(covered))
            conic = circle_to_pixel_conic(circle.center, circle.normal, circle.radius, camera.K)
            box = (float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max()))
            truths.append(RingTruth(marker.id, circle.ring, conic, t_exposure, np.array(center_raw, float), box, score))
    return truths


def _boxes_overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Whether the bounding boxes of two point sets, grown by ``margin``, overlap."""
    return bool(
        a[:, 0].min() <= b[:, 0].max() + margin
        and b[:, 0].min() <= a[:, 0].max() + margin
        and a[:, 1].min() <= b[:, 1].max() + margin
        and b[:, 1].min() <= a[:, 1].max() + margin
    )


def _nearest_width(points: np.ndarray, line: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Rope width at the centreline vertex nearest to each point."""
    distances = np.linalg.norm(points[:, None, :] - line[None, :, :], axis=2)
    return widths[np.argmin(distances, axis=1)]


def _illumination(scene: Scene, t: float) -> float:
    """Overall gain at true time ``t``: slow drift plus auto-exposure flicker."""
    slow = scene.brightness_variation * math.sin(2 * math.pi * t / scene.brightness_period + scene.phase)
    fast = scene.flicker * math.sin(2 * math.pi * t / scene.flicker_period + 1.7 * scene.phase)
    return scene.brightness * (1.0 + slow + fast)


_SQRT_LUT = np.clip(np.rint(255.0 * np.sqrt(np.arange(256) / 255.0)), 0, 255).astype(np.uint8)


def _finish(image: np.ndarray, scene: Scene, assets: _CameraAssets, t_frame: float, t_true: float) -> np.ndarray:
    """Illumination gain and sensor noise (a window of the noise bank at a per-frame offset drawn
    from the scene seed and the frame stamp)."""
    gain = _illumination(scene, t_true)
    if assets.noise is None:
        return cv2.convertScaleAbs(image, alpha=gain)
    stamp = int(round(t_frame * 1e6)) % (1 << 62)
    rng = np.random.default_rng(np.random.SeedSequence([scene.seed, stamp, 0xF4A3E]))
    dy, dx, sy, sx = rng.integers(0, NOISE_BANK_MARGIN, 4)
    height, width = image.shape[:2]
    window = assets.noise[dy : dy + height, dx : dx + width]
    if scene.realism.gamma_sensor:
        # The sensor's own noise in linear light replaces the encoded-domain noise below.
        return apply_sensor_table(cv2.convertScaleAbs(image, alpha=gain), window, scene.sensor_lookup())
    scale = scene.noise_sigma / NOISE_BANK_SIGMA
    image = cv2.addWeighted(image, gain, window, scale, -128.0 * scale)
    if scene.shot_noise > 0.0:
        # Photon noise: sigma = shot_noise * sqrt(I / 255) = shot_noise * S / 255 with S from a
        # lookup table; (N - 128) S / 255 is formed as N S / 255 - 128 S / 255 (N: another window
        # of the bank, sigma NOISE_BANK_SIGMA).
        root = cv2.LUT(image, _SQRT_LUT)
        product = cv2.multiply(root, assets.noise[sy : sy + height, sx : sx + width], scale=1.0 / 255.0)
        a = scene.shot_noise / NOISE_BANK_SIGMA
        shot = cv2.addWeighted(product, a, root, -a * 128.0 / 255.0, 0.0, dtype=cv2.CV_16S)
        image = cv2.add(image, shot, dtype=cv2.CV_8U)
    return image


# ------------------------------------------------------------------------------------------------
# Marker patches for the vision stage


@dataclass(frozen=True)
class MarkerPatch:
    """A crop around one marker: ``image`` (uint8), the image pixel ``offset`` (dx, dy) of patch
    pixel (0, 0), and the truth ``conics`` of its visible rings in patch coordinates. With
    ``undistorted`` the patch is resampled on the undistorted pixel grid, so the conics describe
    the patch pixels directly; otherwise it is a raw crop and the conics are undistorted image
    conics shifted by the offset (``translate_conic(C_patch, dx, dy)`` gives the image conic)."""

    marker: int
    image: np.ndarray
    offset: tuple[int, int]
    conics: dict[Ring, np.ndarray]
    undistorted: bool


def render_marker_patch(frame: RenderedFrame, camera, marker: int, margin: float = 0.6, undistorted: bool = True) -> MarkerPatch | None:
    """Crop the region of one marker from a rendered frame (``camera``: the world's true
    :class:`~fgloc.base.geometry.camera.Camera`): the outer ring's box grown by ``margin`` times
    its size on every side. None when the marker's outer ring is not visible in the frame."""
    outer = frame.ring(marker, Ring.OUTER)
    if outer is None:
        return None
    u0, v0, u1, v1 = outer.box
    grow = margin * max(u1 - u0, v1 - v0)
    if undistorted:
        corners = camera.undistort_pixels(np.array([[u0, v0], [u1, v0], [u0, v1], [u1, v1]], float))
        u0, v0 = corners.min(axis=0)
        u1, v1 = corners.max(axis=0)
    dx, dy = int(math.floor(u0 - grow)), int(math.floor(v0 - grow))
    width, height = int(math.ceil(u1 + grow)) - dx + 1, int(math.ceil(v1 + grow)) - dy + 1
    if undistorted:
        xs, ys = np.meshgrid(np.arange(width, dtype=float) + dx, np.arange(height, dtype=float) + dy)
        raw = camera.distort_pixels(np.column_stack([xs.ravel(), ys.ravel()]))
        map_x = raw[:, 0].reshape(height, width).astype(np.float32)
        map_y = raw[:, 1].reshape(height, width).astype(np.float32)
        image = cv2.remap(frame.image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    else:
        image = cv2.copyMakeBorder(
            frame.image[max(dy, 0) : dy + height, max(dx, 0) : dx + width],
            max(-dy, 0), max(dy + height - frame.image.shape[0], 0), max(-dx, 0), max(dx + width - frame.image.shape[1], 0),
            cv2.BORDER_REPLICATE,
        )
    # C_patch = T^-T C_img T^-1 with T the patch -> image shift of translate_conic.
    T_inv = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])
    conics = {}
    for ring in Ring:
        truth = frame.ring(marker, ring)
        if truth is not None:
            conics[ring] = T_inv.T @ truth.conic @ T_inv
    return MarkerPatch(marker, image, (dx, dy), conics, undistorted)


# ------------------------------------------------------------------------------------------------
# Whole flights


@dataclass(frozen=True)
class RenderSummary:
    """What :func:`render_flight` wrote: the video (or the image folder), the truth conics file,
    the number of frames and the wall-clock time (s)."""

    directory: Path
    video: Path | None
    images: Path | None
    truth_conics: Path
    frames: int
    seconds: float


def truth_rows(frame_number: int, frame: RenderedFrame) -> list[dict]:
    """truth_conics.csv rows of one rendered frame (t is the frame stamp)."""
    rows = []
    for truth in frame.rings:
        coefficients = matrix_to_coefficients(truth.conic)
        row = {"t": frame.t, "frame": int(frame_number), "marker": int(truth.marker), "ring": truth.ring.value}
        row.update(dict(zip(CONIC_COLUMNS, coefficients)))
        row.update({"score": truth.score, "source": TRUTH_SOURCE})
        rows.append(row)
    return rows


def video_supported(width: int, height: int, color: bool, directory: Path | str | None = None) -> bool:
    """Whether this OpenCV build writes an .mp4 (fourcc :data:`VIDEO_FOURCC`) of this size and reads
    it back: a one-frame probe."""
    with tempfile.TemporaryDirectory(dir=directory) as folder:
        path = os.path.join(folder, "probe.mp4")
        writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*VIDEO_FOURCC), 30.0, (width, height), color)
        if not writer.isOpened():
            return False
        writer.write(np.zeros((height, width, 3) if color else (height, width), np.uint8))
        writer.release()
        capture = cv2.VideoCapture(path)
        ok, image = capture.read()
        capture.release()
        return bool(ok) and image is not None and image.shape[:2] == (height, width)


def render_flight(
    world: World,
    flight: Flight,
    directory: Path | str,
    progress: Callable[[float], None] | None = None,
    scene: Scene | None = None,
    video: bool = True,
    truth_file: str = TRUTH_CONICS_CSV,
) -> RenderSummary:
    """Render every frame of ``flight.frames`` into ``directory/video.mp4`` (H.264 through PyAV or
    fourcc 'mp4v' through OpenCV, by ``scene.realism.codec``; frame k of the video is row k of
    frames.csv, at presentation time k / fps), or, when ``video`` is False or this OpenCV cannot write
    and read back mp4v, into ``directory/images/NNNNNN.png`` with a ``file`` column in frames.csv.
    Writes ``directory/<truth_file>`` (t = frame stamp, one row per visible ring, source
    ``render-truth``) and frames.csv. ``scene`` defaults to ``Scene.from_seed`` of the flight's
    seed. ``progress(fraction)`` is called as frames complete. Every file is written atomically."""
    if flight.frames is None or len(flight.frames) == 0:
        raise SimulationError("the flight has no frames to render (frames.csv is empty or missing)")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    scene = scene or Scene.from_seed(int(flight.config.metadata.get("seed", 0)))
    camera = world.config.camera
    width, height = camera.model.width, camera.model.height
    color = scene.color is ColorMode.BGR
    report = progress or (lambda fraction: None)
    h264 = scene.realism.codec is VideoCodec.H264
    use_video = video and (h264 or video_supported(width, height, color, directory))
    start = time.perf_counter()
    frames: FrameIndex = flight.frames
    rows: list[dict] = []
    files: list[str] | None = None
    temporary = Path(tempfile.mkdtemp(prefix=".render.", dir=directory))
    try:
        writer = None
        if use_video:
            video_tmp = temporary / VIDEO_FILE
            if h264:
                writer = H264Writer(video_tmp, width, height, float(camera.fps), scene.realism)
            else:
                writer = cv2.VideoWriter(str(video_tmp), cv2.VideoWriter_fourcc(*VIDEO_FOURCC), float(camera.fps), (width, height), color)
            if not h264 and not writer.isOpened():
                raise SimulationError(f"cv2.VideoWriter could not open {video_tmp} although the probe succeeded")
        else:
            files = []
            (temporary / IMAGES_DIR).mkdir()
        for k, (number, stamp) in enumerate(zip(frames.frame, frames.t)):
            rendered = render_frame(world, scene, float(stamp))
            rows.extend(truth_rows(int(number), rendered))
            if writer is not None:
                writer.write(rendered.image)
            else:
                name = f"{int(number):06d}.png"
                if not cv2.imwrite(str(temporary / IMAGES_DIR / name), rendered.image):
                    raise SimulationError(f"could not write image {temporary / IMAGES_DIR / name}")
                files.append(name)
            report((k + 1) / len(frames))
        if writer is not None:
            writer.release()
            capture = cv2.VideoCapture(str(temporary / VIDEO_FILE))
            count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
            capture.release()
            if count != len(frames):
                raise SimulationError(f"video.mp4 has {count} frames after writing, expected {len(frames)}")
        columns = ["t", "frame", "marker", "ring", *CONIC_COLUMNS, "score", "source"]
        table = pd.DataFrame(rows, columns=columns)
        atomic_write_csv(directory / truth_file, table)
        frame_table = {"frame": np.asarray(frames.frame), "t": np.asarray(frames.t)}
        if files is not None:
            frame_table["file"] = files
        atomic_write_csv(directory / FRAMES_CSV, pd.DataFrame(frame_table))
        if writer is not None:
            os.replace(temporary / VIDEO_FILE, directory / VIDEO_FILE)
            if (directory / IMAGES_DIR).is_dir():  # a stale image folder would contradict frames.csv
                shutil.rmtree(directory / IMAGES_DIR)
        else:
            (directory / VIDEO_FILE).unlink(missing_ok=True)
            target = directory / IMAGES_DIR
            if target.exists():
                retired = Path(tempfile.mkdtemp(prefix=".images.old.", dir=directory))
                os.replace(target, retired / IMAGES_DIR)
                os.replace(temporary / IMAGES_DIR, target)
                shutil.rmtree(retired, ignore_errors=True)
            else:
                os.replace(temporary / IMAGES_DIR, target)
    finally:
        shutil.rmtree(temporary, ignore_errors=True)
    return RenderSummary(
        directory,
        directory / VIDEO_FILE if use_video else None,
        None if use_video else directory / IMAGES_DIR,
        directory / truth_file,
        len(frames),
        time.perf_counter() - start,
    )
