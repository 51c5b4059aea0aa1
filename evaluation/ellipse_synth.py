"""Synthetic ring-marker images with exact truth conics, for the ellipse detector's tests and benchmark.

A ring marker (black annulus between an inner and an outer circle, on a white plate) is placed in 3D
in front of a pinhole camera with a random tilt, projected exactly (the truth conics are the images
of the two circles, :func:`fgloc.base.geometry.conics.circle_to_pixel_conic`), and rendered anti-aliased
over a textured background, optionally crossed by a rope, then blurred (optics and motion), shaded,
corrupted by noise and JPEG-compressed like a video frame. Rendering is by supersampling with a
sub-sample-level smooth edge, so the 50 % level of each edge lies on the truth conic to well below
0.01 px.

Coordinates are OpenCV's: pixel ``(row i, column j)`` has its centre at ``(u, v) = (j, i)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from fgloc.base.geometry.conics import circle_to_pixel_conic, conic_to_ellipse, fit_ellipse, sample_ellipse

SUPERSAMPLE = 4


@dataclass(frozen=True)
class TruthEllipse:
    """One truth ring edge: its conic (image pixels), which ring, the marker index and the fraction of
    its perimeter that is visible (inside the image and not under the rope)."""

    conic: np.ndarray
    ring: str  # "outer" or "inner"
    marker: int
    visible: float


@dataclass
class SyntheticImage:
    """A rendered image (uint8, grayscale) with its truth ellipses and the rendering settings."""

    image: np.ndarray
    truth: list[TruthEllipse]
    settings: dict = field(default_factory=dict)


@dataclass(frozen=True)
class PatchSettings:
    """Ranges the random patch generator draws from (uniform unless stated)."""

    size: tuple[int, int] = (200, 200)  # (height, width)
    outer_radius_px: tuple[float, float] = (14.0, 75.0)
    inner_ratio: tuple[float, float] = (0.35, 0.5)
    tilt_deg: tuple[float, float] = (0.0, 60.0)
    offset_fraction: float = 0.12  # marker centre offset from the patch centre, fraction of the size
    rope_probability: float = 0.6
    rope_width_px: tuple[float, float] = (2.0, 14.0)
    blur_sigma: tuple[float, float] = (0.4, 1.6)
    motion_blur_px: tuple[float, float] = (0.0, 4.0)
    noise_sigma: tuple[float, float] = (1.0, 7.0)
    jpeg_probability: float = 0.5
    marker: bool = True


def _smooth_texture(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A ground-like texture in [0, 1]: multi-octave smoothed noise, optionally anisotropic (crops,
    grass) and with a few straight structures (field borders, tracks, roofs)."""
    h, w = shape
    texture = np.zeros(shape, np.float32)
    amplitude = 1.0
    for octave in range(5):
        sigma = float(rng.uniform(0.6, 1.2)) * 2.0**octave
        noise = rng.standard_normal(shape).astype(np.float32)
        if rng.random() < 0.3:
            # anisotropic octave: streaks at a random angle
            kernel = np.zeros((int(6 * sigma) | 1, int(6 * sigma) | 1), np.float32)
            c = kernel.shape[0] // 2
            angle = rng.uniform(0, np.pi)
            cv2.line(kernel, (int(c - c * np.cos(angle)), int(c - c * np.sin(angle))),
                     (int(c + c * np.cos(angle)), int(c + c * np.sin(angle))), 1.0, 1)
            noise = cv2.filter2D(noise, -1, kernel / max(kernel.sum(), 1.0))
        noise = cv2.GaussianBlur(noise, (0, 0), sigma)
        noise /= max(float(noise.std()), 1e-6)
        texture += amplitude * noise
        amplitude *= float(rng.uniform(0.6, 1.1))
    texture = (texture - texture.min()) / max(float(np.ptp(texture)), 1e-6)
    for _ in range(int(rng.integers(0, 4))):
        p0 = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
        p1 = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
        thickness = int(rng.integers(1, 6))
        value = float(rng.uniform(0, 1))
        cv2.line(texture, (int(p0[0]), int(p0[1])), (int(p1[0]), int(p1[1])), value, thickness, cv2.LINE_AA)
    return texture


def _subsample_grid(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    h, w = shape
    s = SUPERSAMPLE
    u = (np.arange(w * s) + 0.5) / s - 0.5
    v = (np.arange(h * s) + 0.5) / s - 0.5
    return np.meshgrid(u, v)


def _conic_coverage(C: np.ndarray, uu: np.ndarray, vv: np.ndarray) -> np.ndarray:
    """Sub-sample coverage of the inside of conic ``C`` with a one-sub-sample smooth edge (signed
    Sampson distance), so that area averaging gives an exact anti-aliased edge."""
    a, b, c, d, e, f = C[0, 0], C[0, 1], C[1, 1], C[0, 2], C[1, 2], C[2, 2]
    value = a * uu * uu + 2 * b * uu * vv + c * vv * vv + 2 * d * uu + 2 * e * vv + f
    gu = 2 * (a * uu + b * vv + d)
    gv = 2 * (b * uu + c * vv + e)
    sign = 1.0 if a + c > 0 else -1.0
    distance = sign * value / np.maximum(np.hypot(gu, gv), 1e-12)  # negative inside, px
    return np.clip(0.5 - distance * SUPERSAMPLE, 0.0, 1.0)


def _plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def _plate_coverage(rng: np.random.Generator, center: np.ndarray, normal: np.ndarray, radius: float, K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Sub-sample mask of the bird's white body around a marker: a capsule (rectangle with round
    ends, like the renderer's bird) in the marker's plane, the marker somewhere along its axis."""
    e1, e2 = _plane_basis(normal)
    angle = rng.uniform(0, 2 * np.pi)
    axis = np.cos(angle) * e1 + np.sin(angle) * e2
    across = np.cross(normal, axis)
    half_width = radius * rng.uniform(1.2, 1.7)
    half_length = half_width * rng.uniform(1.5, 4.0)
    shift = rng.uniform(-1, 1) * (half_length - half_width)
    outline = []
    for end, sign in ((half_length - half_width, 1.0), (-(half_length - half_width), -1.0)):
        for phi in np.linspace(-np.pi / 2, np.pi / 2, 48):
            outline.append(center + (end - shift + sign * half_width * np.cos(phi)) * axis + sign * half_width * np.sin(phi) * across)
    points = np.array(outline) @ K.T
    pixels = points[:, :2] / points[:, 2:3]
    sub = (pixels + 0.5) * SUPERSAMPLE - 0.5  # pixel coordinates -> sub-sample coordinates
    mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(mask, [np.round(sub * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(np.float32)


def _downsample(hi: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = shape
    s = SUPERSAMPLE
    return hi.reshape(h, s, w, s).mean(axis=(1, 3))


def _rope_distance(uu: np.ndarray, vv: np.ndarray, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    return np.abs((uu - point[0]) * direction[1] - (vv - point[1]) * direction[0])


def _random_tilted_normal(rng: np.random.Generator, tilt: float) -> np.ndarray:
    azimuth = rng.uniform(0, 2 * np.pi)
    # Normal toward the camera (-z) tilted by `tilt` about an axis in the image plane.
    return np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)])


@dataclass(frozen=True)
class MarkerPlacement:
    """A marker to render: centre pixel (u, v), outer radius (px, as if fronto-parallel), inner/outer
    radius ratio and plane normal in the camera frame."""

    center_px: tuple[float, float]
    outer_radius_px: float
    inner_ratio: float
    normal: np.ndarray


def render_markers(
    rng: np.random.Generator,
    shape: tuple[int, int],
    markers: list[MarkerPlacement],
    rope: tuple[np.ndarray, np.ndarray, float] | None,
    blur_sigma: float,
    motion_blur_px: float,
    noise_sigma: float,
    jpeg_quality: int | None,
    focal: float = 1400.0,
    depth: float = 7.0,
) -> SyntheticImage:
    """Render ring markers (exact projection under perspective) over a textured background.

    ``rope`` is ``(point, unit direction, width px)`` of a straight rope in the image. The camera has
    focal length ``focal`` px with the principal point at the image centre; a marker's centre is put
    on the ray through ``center_px`` at ``depth`` metres.
    """
    h, w = shape
    K = np.array([[focal, 0, (w - 1) / 2.0], [0, focal, (h - 1) / 2.0], [0, 0, 1.0]])
    uu, vv = _subsample_grid(shape)
    texture = _smooth_texture(rng, shape)
    lo, hi_level = sorted(rng.uniform(20, 200, size=2))
    if hi_level - lo < 40:
        hi_level = min(lo + 40, 235)
    background = lo + (hi_level - lo) * texture
    hi = cv2.resize(background.astype(np.float32), (w * SUPERSAMPLE, h * SUPERSAMPLE), interpolation=cv2.INTER_LINEAR)
    truth: list[TruthEllipse] = []
    white = float(rng.uniform(170, 250))
    black = float(rng.uniform(5, 70))
    for index, marker in enumerate(markers):
        ray = np.linalg.inv(K) @ np.array([marker.center_px[0], marker.center_px[1], 1.0])
        center = ray / ray[2] * depth
        radius_outer = marker.outer_radius_px * depth / focal
        normal = marker.normal / np.linalg.norm(marker.normal)
        C_out = circle_to_pixel_conic(center, normal, radius_outer, K)
        C_in = circle_to_pixel_conic(center, normal, radius_outer * marker.inner_ratio, K)
        plate = _plate_coverage(rng, center, normal, radius_outer, K, uu.shape)
        ring = _conic_coverage(C_out, uu, vv) - _conic_coverage(C_in, uu, vv)
        hi = hi * (1 - plate) + white * plate
        hi = hi * (1 - ring) + black * ring
        truth.append(TruthEllipse(C_out, "outer", index, 1.0))
        truth.append(TruthEllipse(C_in, "inner", index, 1.0))
    if rope is not None:
        point, direction, width = rope
        distance = _rope_distance(uu, vv, point, direction)
        cover = np.clip((0.5 * width - distance) * SUPERSAMPLE + 0.5, 0.0, 1.0)
        along = (uu - point[0]) * direction[0] + (vv - point[1]) * direction[1]
        rope_level = float(rng.uniform(30, 230))
        strands = rope_level + 25.0 * np.sin(along * 2.0 + distance * 1.5)  # twisted-rope look
        hi = hi * (1 - cover) + strands * cover
    image = _downsample(hi, shape)
    # Smooth illumination falloff (vignetting / shading), then optics.
    gy, gx = np.mgrid[0:h, 0:w].astype(np.float32)
    shade = 1.0 - float(rng.uniform(0, 0.25)) * ((gx / w - rng.uniform(0, 1)) ** 2 + (gy / h - rng.uniform(0, 1)) ** 2)
    image = image * shade
    if blur_sigma > 0:
        image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), blur_sigma)
    if motion_blur_px >= 1.0:
        length = int(np.ceil(motion_blur_px)) | 1
        kernel = np.zeros((length, length), np.float32)
        angle = rng.uniform(0, np.pi)
        c = length // 2
        for t in np.linspace(-motion_blur_px / 2, motion_blur_px / 2, 4 * length):
            kernel[int(round(c + t * np.sin(angle))), int(round(c + t * np.cos(angle)))] += 1.0
        image = cv2.filter2D(image.astype(np.float32), -1, kernel / kernel.sum())
    image = image + rng.standard_normal(image.shape) * noise_sigma
    image = np.clip(np.round(image), 0, 255).astype(np.uint8)
    if jpeg_quality is not None:
        ok, buffer = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        image = cv2.imdecode(buffer, cv2.IMREAD_GRAYSCALE)
    truth = [TruthEllipse(t.conic, t.ring, t.marker, _visible_fraction(t.conic, shape, rope)) for t in truth]
    settings = {
        "blur_sigma": blur_sigma,
        "motion_blur_px": motion_blur_px,
        "noise_sigma": noise_sigma,
        "jpeg_quality": jpeg_quality,
        "rope_width": None if rope is None else rope[2],
    }
    return SyntheticImage(image, truth, settings)


def _visible_fraction(C: np.ndarray, shape: tuple[int, int], rope) -> float:
    """Fraction of the ellipse's perimeter inside the image (1 px margin) and not under the rope."""
    ellipse = conic_to_ellipse(C)
    points = sample_ellipse(ellipse, np.linspace(0, 2 * np.pi, 720, endpoint=False))
    h, w = shape
    visible = (points[:, 0] >= 1) & (points[:, 0] <= w - 2) & (points[:, 1] >= 1) & (points[:, 1] <= h - 2)
    if rope is not None:
        point, direction, width = rope
        distance = np.abs((points[:, 0] - point[0]) * direction[1] - (points[:, 1] - point[1]) * direction[0])
        visible &= distance > 0.5 * width + 1.0
    return float(np.mean(visible))


def random_marker_patch(rng: np.random.Generator, settings: PatchSettings = PatchSettings()) -> SyntheticImage:
    """One random marker patch (or a marker-free one when ``settings.marker`` is False)."""
    h, w = settings.size
    markers = []
    outer = float(rng.uniform(*settings.outer_radius_px))
    outer = min(outer, 0.42 * min(h, w))
    center = (
        (w - 1) / 2 + rng.uniform(-1, 1) * settings.offset_fraction * w,
        (h - 1) / 2 + rng.uniform(-1, 1) * settings.offset_fraction * h,
    )
    tilt = np.deg2rad(rng.uniform(*settings.tilt_deg))
    if settings.marker:
        markers.append(MarkerPlacement(center, outer, float(rng.uniform(*settings.inner_ratio)), _random_tilted_normal(rng, tilt)))
    rope = None
    if rng.random() < settings.rope_probability:
        angle = rng.uniform(0, np.pi)
        direction = np.array([np.cos(angle), np.sin(angle)])
        offset = rng.uniform(-1, 1) * outer
        point = np.array(center) + offset * np.array([-direction[1], direction[0]])
        rope = (point, direction, float(rng.uniform(*settings.rope_width_px)))
    jpeg = int(rng.integers(70, 96)) if rng.random() < settings.jpeg_probability else None
    result = render_markers(
        rng, (h, w), markers, rope,
        float(rng.uniform(*settings.blur_sigma)), float(rng.uniform(*settings.motion_blur_px)),
        float(rng.uniform(*settings.noise_sigma)), jpeg,
    )
    result.settings.update({"tilt_deg": float(np.rad2deg(tilt)), "outer_radius_px": outer, "marker": settings.marker})
    return result


def random_full_image(rng: np.random.Generator, size: tuple[int, int] = (380, 676), n_markers: int = 2) -> SyntheticImage:
    """A full frame (default 676x380) with ``n_markers`` markers side by side on the bird, as seen from
    the UAV, with a rope toward the image centre."""
    h, w = size
    outer = float(rng.uniform(10.0, 32.0))
    tilt = np.deg2rad(rng.uniform(0, 50))
    normal = _random_tilted_normal(rng, tilt)
    base = np.array([rng.uniform(0.25 * w, 0.75 * w), rng.uniform(0.25 * h, 0.75 * h)])
    axis_angle = rng.uniform(0, np.pi)
    axis = np.array([np.cos(axis_angle), np.sin(axis_angle)])
    markers = []
    for k in range(n_markers):
        c = base + (k - (n_markers - 1) / 2) * 3.6 * outer * axis
        markers.append(MarkerPlacement((float(c[0]), float(c[1])), outer, float(rng.uniform(0.38, 0.45)), normal))
    rope_point = base + rng.uniform(-0.5, 0.5) * outer * axis
    to_centre = np.array([(w - 1) / 2, (h - 1) / 2]) - rope_point
    direction = to_centre / max(np.linalg.norm(to_centre), 1e-9) if np.linalg.norm(to_centre) > 1 else axis[::-1]
    rope = (rope_point, direction, float(rng.uniform(2.0, 8.0)))
    result = render_markers(
        rng, size, markers, rope, float(rng.uniform(0.4, 1.3)), float(rng.uniform(0, 3)),
        float(rng.uniform(1, 6)), int(rng.integers(75, 96)),
    )
    result.settings.update({"tilt_deg": float(np.rad2deg(tilt)), "outer_radius_px": outer})
    return result


def _distort(points: np.ndarray, centre: np.ndarray, scale: float, k: float) -> np.ndarray:
    """Distorted positions of undistorted ``points`` under ``x_u = c + (x_d - c)(1 + k |x_d - c|^2 /
    scale^2)`` (fixed-point inversion; converged far below 1e-6 px for |k| <= 0.2)."""
    d = points - centre
    x = d.copy()
    for _ in range(30):
        x = d / (1.0 + k * np.sum(x * x, axis=-1, keepdims=True) / scale**2)
    return centre + x


def render_calibration_pattern(
    rng: np.random.Generator, shape: tuple[int, int] = (480, 640), grid: tuple[int, int] = (5, 7), blur: float = 1.0,
    noise: float = 3.0, distortion: float = -0.12, light: float = 0.4, shear: float = 0.15,
) -> SyntheticImage:
    """A photograph of a printed calibration sheet: a ``grid`` (rows, columns) of black discs and
    black annuli (alternating) on white, seen obliquely (an affine ``shear`` and squash: every
    circle an ellipse), with radial lens distortion ``distortion`` (negative: barrel), uneven light
    (``light``: fraction of the white lost toward one corner), Gaussian blur and noise. Truth: the
    disc edges and both edges of each annulus (``ring`` "disc", "outer", "inner"; ``marker`` the
    shape's index), each the ellipse fitted to its distorted outline (residual far below 0.01 px
    for this distortion), in OpenCV pixel-centre coordinates."""
    h, w = shape
    s = SUPERSAMPLE
    rows, cols = grid
    cell = min(w / (cols + 1), h / (rows + 1))
    radius = 0.34 * cell
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    scale = float(np.hypot(w, h) / 2.0)
    A = np.array([[1.0, shear], [0.0, 1.0 - shear]])  # the oblique view of the sheet
    theta = np.linspace(0.0, 2 * np.pi, 512, endpoint=False)
    circle = np.column_stack([np.cos(theta), np.sin(theta)])
    sheet = np.zeros((h * s, w * s), np.uint8)  # undistorted, supersampled: 1 = black ink
    truth: list[TruthEllipse] = []
    index = 0
    jitter = rng.uniform(-0.3, 0.3, 2) * cell
    for r in range(rows):
        for c in range(cols):
            at = centre + jitter + A @ (np.array([(c - (cols - 1) / 2.0) * cell, (r - (rows - 1) / 2.0) * cell]))
            ring = (r + c) % 2 == 1
            edges = (("outer", radius), ("inner", 0.5 * radius)) if ring else (("disc", radius),)
            for name, rad in edges:
                outline = at + (rad * circle) @ A.T
                sub = np.round(((outline + 0.5) * s - 0.5) * 16).astype(np.int32)
                cv2.fillPoly(sheet, [sub], 0 if name == "inner" else 1, lineType=cv2.LINE_8, shift=4)
                raw = _distort(outline, centre, scale, distortion)
                inside = np.mean((raw[:, 0] >= 0) & (raw[:, 0] <= w - 1) & (raw[:, 1] >= 0) & (raw[:, 1] <= h - 1))
                truth.append(TruthEllipse(fit_ellipse(raw), name, index, float(inside)))
            index += 1
    # distorted supersampled image: each sub-sample looks up where it comes from on the sheet
    U, V = _subsample_grid(shape)
    d = np.stack([U, V], axis=-1) - centre
    source = centre + d * (1.0 + distortion * np.sum(d * d, axis=-1, keepdims=True) / scale**2)
    map_x = ((source[..., 0] + 0.5) * s - 0.5).astype(np.float32)
    map_y = ((source[..., 1] + 0.5) * s - 0.5).astype(np.float32)
    ink = cv2.remap(sheet.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    ink = _downsample(ink, shape)
    vv, uu = np.mgrid[0:h, 0:w]
    white = 215.0 * (1.0 - light * (uu / w + vv / h) / 2.0)
    image = white * (1.0 - ink) + 35.0 * ink
    if blur > 0:
        image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), blur)
    image = image + rng.normal(0.0, noise, image.shape)
    settings = {"grid": grid, "blur": blur, "noise": noise, "distortion": distortion, "light": light, "shear": shear}
    return SyntheticImage(np.clip(np.round(image), 0, 255).astype(np.uint8), truth, settings)
