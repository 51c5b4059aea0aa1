"""Conic-level camera measurements: what an ellipse detector would report, without images.

For every frame and marker: the true exposure time at the marker's image row (rolling shutter), the
exact image conics of both ring circles (undistorted pixels), visibility (in front, inside the image,
not too oblique, not hidden by the rope), then a detector-like perturbation: edge points sampled on
the true ring, distorted to raw pixels, noised (plus motion blur, occasional partial arcs, points
hidden by the rope removed), undistorted with the camera model and refitted with
:func:`fgloc.base.geometry.conics.fit_ellipse`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from fgloc.base.errors import GeometryError
from fgloc.base.flight import ConicSeries, FrameIndex, Ring
from fgloc.base.geometry.camera import Camera
from fgloc.base.geometry.conics import fit_ellipse, is_ellipse, sampson_distances
from fgloc.sim.world import World

_RINGS = (Ring.OUTER, Ring.INNER)
FRAMES_PER_BLOCK = 500  # candidate frames whose edge points exist at once (~9 MB per array at 720 points)


class _Draw:
    """One random draw of the whole flight (``size = (n,) + tail``), handed out in consecutive
    blocks of rows: a generator's values do not depend on how a draw is split, so the blocks
    concatenate to exactly the single draw."""

    def __init__(self, generator: np.random.Generator, method: str, tail: tuple[int, ...], keywords: dict):
        self._generator, self._method, self._tail, self._keywords = generator, method, tail, keywords

    def next(self, rows: int) -> np.ndarray:
        return getattr(self._generator, self._method)(size=(rows,) + self._tail, **self._keywords)


class _DeferredDraws:
    """Replays a generator's draws in their whole-flight order while the work runs in frame blocks:
    :meth:`reserve` forks the generator at the draw's start and moves the original past it (in
    blocks, so no draw is ever whole in memory); each fork then serves its draw block by block."""

    def __init__(self, rng: np.random.Generator):
        self._rng = rng

    def reserve(self, method: str, n: int, tail: tuple[int, ...] = (), **keywords) -> _Draw:
        bit_generator = type(self._rng.bit_generator)()
        bit_generator.state = self._rng.bit_generator.state
        for first in range(0, n, FRAMES_PER_BLOCK):
            getattr(self._rng, method)(size=(min(FRAMES_PER_BLOCK, n - first),) + tail, **keywords)
        return _Draw(np.random.Generator(bit_generator), method, tail, keywords)


@dataclass(frozen=True)
class ConicNoiseSpec:
    """Detector-like conic perturbation.

    ``pixel_sigma``: edge-point noise (px, raw image); ``blur_factor``: extra noise per px of motion
    blur; ``edge_bias_sigma``: per ring and frame, a radial shift of all its edge points (px), the
    systematic edge-localization error of a real detector (threshold, blur, print quality), which
    mostly shows up as a depth error; ``partial_arc_probability`` and ``partial_arc_span_deg``:
    chance of seeing only an arc and the span kept; ``miss_probability``: random detector misses
    per marker and frame; ``max_blur_px``: markers blurred more than this are not detected;
    ``max_view_angle_deg``: widest angle between ring normal and line of sight still detected;
    ``max_occluded_fraction``: share of a ring's edge the rope may hide before the ring is dropped;
    ``rope_diameter`` (m) and ``rope_margin_px`` (dark halo, px); ``image_margin_px``: the outer
    ring must lie this far inside the raw image; ``points_per_pixel``: edge points per px of
    circumference at the nominal rope length."""

    pixel_sigma: float = 0.2
    blur_factor: float = 0.05
    edge_bias_sigma: float = 0.08
    partial_arc_probability: float = 0.05
    partial_arc_span_deg: tuple[float, float] = (150.0, 300.0)
    miss_probability: float = 0.01
    max_blur_px: float = 12.0
    max_view_angle_deg: float = 65.0
    max_occluded_fraction: float = 0.5
    rope_diameter: float = 0.006
    rope_margin_px: float = 1.5
    image_margin_px: float = 4.0
    points_per_pixel: float = 1.0


@dataclass
class ConicSimResult:
    """Measured conics (what the detector reports), the exact conic of every geometrically visible
    ring (a superset: includes rings the detector missed), and per-frame visibility of each marker
    (both rings measured)."""

    conics: ConicSeries
    truth: ConicSeries
    visible: dict[int, np.ndarray]  # marker id -> (n_frames,) bool, both rings measured


def circles_to_pixel_conics(center: np.ndarray, normal: np.ndarray, radius: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Vectorized :func:`fgloc.base.geometry.conics.circle_to_pixel_conic`: (N, 3, 3) normalized conics
    of N circles (camera frame) in undistorted pixels."""
    c = np.asarray(center, float)
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    d = np.sum(n * c, axis=1)[:, None, None]
    outer_cn = c[:, :, None] * n[:, None, :]
    Q = (
        d * d * np.eye(3)
        - d * (outer_cn + np.swapaxes(outer_cn, 1, 2))
        + (np.sum(c * c, axis=1) - np.asarray(radius) ** 2)[:, None, None] * (n[:, :, None] * n[:, None, :])
    )
    K_inv = np.linalg.inv(K)
    C = K_inv.T @ Q @ K_inv
    return _symmetric_unit_conics(C)


def _symmetric_unit_conics(C: np.ndarray) -> np.ndarray:
    """(N, 3, 3) conics made symmetric, scaled to unit Frobenius norm with ``a + c >= 0``."""
    C = 0.5 * (C + np.swapaxes(C, 1, 2))
    norm = np.linalg.norm(C.reshape(len(C), -1), axis=1)
    sign = np.where(C[:, 0, 0] + C[:, 1, 1] >= 0.0, 1.0, -1.0)
    return C * (sign / norm)[:, None, None]


def _to_pixels(K: np.ndarray, normalized: np.ndarray) -> np.ndarray:
    """``K`` applied elementwise to (..., 2) normalized coordinates. Same as
    :meth:`Camera.normalized_to_pixels`, without the (N, 3) @ (3, 3) product that a
    multi-threaded BLAS makes slow on a busy machine."""
    x, y = normalized[..., 0], normalized[..., 1]
    return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)


def _distort_pixels(camera: Camera, pixels: np.ndarray) -> np.ndarray:
    """(N, 2) undistorted pixels to raw (distorted) pixels with the camera's distortion model."""
    return _to_pixels(camera.K, camera.distort(camera.pixels_to_normalized(pixels)))


def _undistort_pixels(camera: Camera, pixels: np.ndarray) -> np.ndarray:
    """(N, 2) raw pixels to undistorted pixels with the camera's (Newton-refined) inverse model."""
    return _to_pixels(camera.K, camera.undistort_normalized(camera.pixels_to_normalized(pixels)))


def _project(camera: Camera, points: np.ndarray, distorted: bool) -> np.ndarray:
    """:meth:`Camera.project` without the BLAS product (see :func:`_to_pixels`)."""
    normalized = points[:, :2] / points[:, 2:3]
    return _to_pixels(camera.K, camera.distort(normalized) if distorted else normalized)


def _coefficients(C: np.ndarray) -> np.ndarray:
    return np.column_stack([C[:, 0, 0], C[:, 0, 1], C[:, 1, 1], C[:, 0, 2], C[:, 1, 2], C[:, 2, 2]])


def _circle_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane perpendicular to each (N, 3) normal."""
    helper = np.where(np.abs(normal[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(normal, e1)
    return e1, e2


def simulate_conics(
    world: World,
    frames: FrameIndex,
    settings: ConicNoiseSpec,
    rng: np.random.Generator,
    exposure: float = 0.002,
    perfect: bool = False,
    progress: Callable[[float], None] | None = None,
) -> ConicSimResult:
    """Simulate conics.csv rows (and their exact counterparts) for every frame (module docstring).

    ``exposure`` (s) sets motion blur; ``perfect`` keeps the visibility rules but reports the exact
    conics (no noise, no partial arcs, no random misses)."""
    config = world.config
    camera = config.camera.model
    K = camera.K
    focal = 0.5 * (K[0, 0] + K[1, 1])
    stamps = np.asarray(frames.t, float)
    n_frames = len(stamps)
    markers = config.markers

    # Exposure time per (frame, marker): iterate once on the marker centre's raw image row.
    t_centre = world.exposure_time(stamps)
    rows = {}
    exposure_times = {}
    for marker in markers:
        t_e = t_centre
        for _ in range(2):
            R_GC, p_C = world.camera_poses(t_e)
            R_GL, p_L = world.bird_poses(t_e)
            centre_C = np.einsum("nji,nj->ni", R_GC, p_L + R_GL @ world.t_LF[marker.id] - p_C)
            depth_ok = centre_C[:, 2] > 0.1
            safe = np.where(depth_ok[:, None], centre_C, np.array([0.0, 0.0, 1.0]))
            row = _project(camera, safe, True)[:, 1]
            row = np.clip(row, 0.0, camera.height - 1.0)
            t_e = world.exposure_time(stamps, row)
        rows[marker.id] = row
        exposure_times[marker.id] = t_e

    sigma0 = 0.0 if perfect else settings.pixel_sigma
    visible = {m.id: np.zeros(n_frames, bool) for m in markers}
    # rows: (t, frame, marker, ring, a..f, score) measured and exact
    out_rows: list[np.ndarray] = []  # one (n, 11) array per block: t, frame, marker, ring code, a..f, score
    truth_rows: list[np.ndarray] = []
    nominal_depth = max(float(world.rope_length or config.rope.length), 0.5)
    draws = _DeferredDraws(rng)

    for m_index, marker in enumerate(markers):
        t_e = exposure_times[marker.id]
        R_GC, p_C = world.camera_poses(t_e)
        R_GL, p_L = world.bird_poses(t_e)
        R_CG = np.swapaxes(R_GC, 1, 2)
        centre = np.einsum("nij,nj->ni", R_CG, p_L + R_GL @ world.t_LF[marker.id] - p_C)
        normal = np.einsum("nij,nj->ni", R_CG, R_GL[:, :, 2])
        # Image velocity of the centre for motion blur: finite difference over 1 ms.
        R_GC2, p_C2 = world.camera_poses(t_e + 1e-3)
        R_GL2, p_L2 = world.bird_poses(t_e + 1e-3)
        centre2 = np.einsum("nji,nj->ni", R_GC2, p_L2 + R_GL2 @ world.t_LF[marker.id] - p_C2)
        # Rope ends in C; the rope is straight in undistorted pixels. Clip it where it passes next
        # to the camera (depth below 5 cm), so the projection stays finite.
        p_A, p_top = world.rope_segments(t_e)
        rope_a = np.einsum("nij,nj->ni", R_CG, p_A - p_C)
        rope_b = np.einsum("nij,nj->ni", R_CG, p_top - p_C)
        near = 0.05
        rope_ok = rope_b[:, 2] > near
        clip = rope_a[:, 2] < near
        s_clip = np.where(clip & rope_ok, (near - rope_b[:, 2]) / np.where(clip, rope_a[:, 2] - rope_b[:, 2], 1.0), 1.0)
        rope_a = rope_b + s_clip[:, None] * (rope_a - rope_b)
        safe_b = np.where(rope_ok[:, None], rope_b, np.array([0.0, 0.0, 1.0]))
        safe_a = np.where(rope_ok[:, None], rope_a, np.array([0.0, 0.0, 1.0]))
        rope_a2 = _project(camera, safe_a, False)
        rope_b2 = _project(camera, safe_b, False)
        rope_half_width = 0.5 * settings.rope_diameter * focal / safe_b[:, 2] + settings.rope_margin_px

        distance = np.linalg.norm(centre, axis=1)
        facing = -np.sum(normal * centre, axis=1) / np.maximum(distance, 1e-9)
        candidate = (centre[:, 2] > 0.3) & (facing > np.cos(np.radians(settings.max_view_angle_deg)))
        index = np.flatnonzero(candidate)
        if len(index) == 0:
            continue
        c_all, nrm_all = centre[index], normal[index]
        speed = np.linalg.norm(
            _project(camera, centre2[index], False) - _project(camera, c_all, False), axis=1
        ) / 1e-3
        blur_all = speed * exposure
        sigma_all = sigma0 + (0.0 if perfect else settings.blur_factor) * blur_all
        n_outer = int(np.clip(np.ceil(settings.points_per_pixel * 2 * np.pi * marker.radius(Ring.OUTER) * focal / nominal_depth), 24, 720))
        # The random draws in the order of the whole-flight computation, replayed block by block.
        n_cand = len(index)
        detected_draw = None if perfect else draws.reserve("random", n_cand)
        ring_draws = []
        for k, ring in enumerate(_RINGS):
            radius = marker.radius(ring)
            n_pts = n_outer if k == 0 else int(np.clip(np.ceil(n_outer * radius / marker.radius(Ring.OUTER)), 16, 720))
            plan = {"phase": draws.reserve("uniform", n_cand, (1,), low=0.0, high=2 * np.pi)}
            if not perfect:
                plan["partial"] = draws.reserve("random", n_cand)
                low, high = settings.partial_arc_span_deg
                plan["span"] = draws.reserve("uniform", n_cand, low=low, high=high)
                plan["start"] = draws.reserve("uniform", n_cand, low=0.0, high=2 * np.pi)
                plan["bias"] = draws.reserve("standard_normal", n_cand, (1, 1))
                plan["noise"] = draws.reserve("standard_normal", n_cand, (n_pts, 2))
            ring_draws.append((ring, radius, n_pts, plan))
        for first in range(0, n_cand, FRAMES_PER_BLOCK):
            block = slice(first, min(first + FRAMES_PER_BLOCK, n_cand))
            _conics_of_block(
                camera, settings, perfect, marker, frames, stamps, index[block], c_all[block], nrm_all[block], blur_all[block],
                sigma_all[block], None if detected_draw is None else detected_draw, ring_draws, rope_a2, rope_b2, rope_ok,
                rope_half_width, visible, out_rows, truth_rows,
            )
            if progress is not None:
                progress((m_index + block.stop / n_cand) / len(markers))

    return ConicSimResult(_series(out_rows), _series(truth_rows), visible)


def _conics_of_block(
    camera: Camera,
    settings: ConicNoiseSpec,
    perfect: bool,
    marker,
    frames: FrameIndex,
    stamps: np.ndarray,
    index: np.ndarray,
    c: np.ndarray,
    nrm: np.ndarray,
    blur: np.ndarray,
    sigma: np.ndarray,
    detected_draw: "_Draw | None",
    ring_draws: list,
    rope_a2: np.ndarray,
    rope_b2: np.ndarray,
    rope_ok: np.ndarray,
    rope_half_width: np.ndarray,
    visible: dict[int, np.ndarray],
    out_rows: list[np.ndarray],
    truth_rows: list[np.ndarray],
) -> None:
    """Edge points, noise and refitted conics of one marker on a block of candidate frames
    (``index``: frame rows; the other arrays are per candidate); appends the block's rows to
    ``out_rows`` and ``truth_rows`` as one array each (a Python tuple per row costs ~4x as much on a
    30-minute flight). The per-point arrays (frames x points x 3) are what must stay block-sized."""
    measured_rows: list[tuple] = []
    exact_rows: list[tuple] = []
    K = camera.K
    near = 0.05
    e1, e2 = _circle_basis(nrm)
    detected = np.ones(len(index), bool)
    if not perfect:
        detected = (blur <= settings.max_blur_px) & (detected_draw.next(len(index)) >= settings.miss_probability)
    in_view = np.ones(len(index), bool)
    ring_data = []
    for k, (ring, radius, n_pts, plan) in enumerate(ring_draws):
        phi = np.linspace(0.0, 2 * np.pi, n_pts, endpoint=False)[None, :] + plan["phase"].next(len(index))
        points = c[:, None, :] + radius * (np.cos(phi)[:, :, None] * e1[:, None, :] + np.sin(phi)[:, :, None] * e2[:, None, :])
        front = np.all(points[:, :, 2] > near, axis=1)
        z = np.where(points[:, :, 2:3] > near, points[:, :, 2:3], 1.0)
        undistorted = _to_pixels(K, points[:, :, :2] / z)
        raw = _distort_pixels(camera, undistorted.reshape(-1, 2)).reshape(len(index), n_pts, 2)
        inside = camera.contains(raw.reshape(-1, 2), settings.image_margin_px).reshape(len(index), n_pts).all(axis=1)
        if k == 0:
            in_view &= front & inside  # the whole outer ring must be in the raw image
        ab = rope_b2[index] - rope_a2[index]
        length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
        rel = undistorted - rope_a2[index][:, None, :]
        s = np.clip(np.einsum("fpk,fk->fp", rel, ab) / length2[:, None], 0.0, 1.0)
        gap = np.linalg.norm(rel - s[:, :, None] * ab[:, None, :], axis=2)
        hidden = (gap < rope_half_width[index][:, None]) & rope_ok[index][:, None]
        keep = ~hidden
        ring_ok = hidden.mean(axis=1) <= settings.max_occluded_fraction
        if not perfect:
            partial = plan["partial"].next(len(index)) < settings.partial_arc_probability
            span = np.radians(plan["span"].next(len(index)))
            start = plan["start"].next(len(index))
            arc = ((phi - start[:, None]) % (2 * np.pi)) < span[:, None]
            keep &= np.where(partial[:, None], arc, True)
            # Radial edge bias: shift the ring's points away from (or toward) their centre.
            centre_raw = raw.mean(axis=1, keepdims=True)
            outward = raw - centre_raw
            outward /= np.maximum(np.linalg.norm(outward, axis=2, keepdims=True), 1e-9)
            bias = plan["bias"].next(len(index)) * settings.edge_bias_sigma
            noisy = raw + bias * outward + plan["noise"].next(len(index)) * sigma[:, None, None]
            measured = _undistort_pixels(camera, noisy.reshape(-1, 2)).reshape(raw.shape)
        else:
            measured = undistorted
        ring_data.append((ring, radius, keep, ring_ok, measured))

    true_conics = {
        ring: circles_to_pixel_conics(c, nrm, np.full(len(index), radius), K) for ring, radius, *_ in ring_data
    }
    for f_local, i in enumerate(index):
        if not in_view[f_local]:
            continue
        seen = 0
        for ring, radius, keep, ring_ok, measured in ring_data:
            if not ring_ok[f_local]:
                continue
            # Geometrically visible: the exact conic goes to truth_conics.csv whether or not
            # the (simulated) detector reports it.
            exact = _coefficients(true_conics[ring][f_local : f_local + 1])[0]
            exact_rows.append((stamps[i], int(frames.frame[i]), marker.id, _RINGS.index(ring), *exact, 1.0))
            mask = keep[f_local]
            if perfect:
                coefficients, score = exact, float(mask.mean())
            else:
                if not detected[f_local] or mask.sum() < 12:
                    continue
                points = measured[f_local][mask]
                try:
                    C = fit_ellipse(points)
                except GeometryError:
                    continue
                if not is_ellipse(C):
                    continue
                rms = float(np.sqrt(np.mean(sampson_distances(C, points) ** 2)))
                coefficients = _coefficients(C[None])[0]
                score = float(np.clip(mask.mean() * np.exp(-rms), 0.0, 1.0))
            measured_rows.append((stamps[i], int(frames.frame[i]), marker.id, _RINGS.index(ring), *coefficients, score))
            seen += 1
        visible[marker.id][i] = seen == 2
    out_rows.append(np.array(measured_rows, dtype=float).reshape(-1, 11))
    truth_rows.append(np.array(exact_rows, dtype=float).reshape(-1, 11))


def _series(chunks: list[np.ndarray]) -> ConicSeries:
    """Rows (t, frame, marker, ring code, a..f, score) sorted by time, frame, marker, ring (outer first)."""
    rows = np.concatenate([c for c in chunks if len(c)]) if any(len(c) for c in chunks) else np.zeros((0, 11))
    if not len(rows):
        empty = np.zeros(0)
        return ConicSeries(empty, empty.astype(np.int64), empty.astype(np.int64), empty.astype(str), np.zeros((0, 6)), empty, np.array([], dtype=object))
    rows = rows[np.lexsort((rows[:, 3], rows[:, 2], rows[:, 1], rows[:, 0]))]
    names = np.array([ring.value for ring in _RINGS])
    return ConicSeries(
        t=rows[:, 0].copy(),
        frame=rows[:, 1].astype(np.int64),
        marker=rows[:, 2].astype(np.int64),
        ring=names[rows[:, 3].astype(np.int64)],
        coefficients=rows[:, 4:10].copy(),
        score=rows[:, 10].copy(),
        source=np.array(["sim"] * len(rows), dtype=object),
    )
