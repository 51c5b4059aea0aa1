"""Conic-level camera measurements: what an ellipse detector would report, without images.

For every frame and marker: the true exposure time at the marker's image row (rolling shutter), the
exact image conics of both ring circles (undistorted pixels), visibility (in front, inside the image,
not too oblique, not hidden by the rope), then a detector-like perturbation: edge points sampled on
the true ring, distorted to raw pixels, noised (plus motion blur, occasional partial arcs, points
hidden by the rope removed), undistorted with the camera model and refitted with
:func:`fgloc.geometry.conics.fit_ellipse`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgloc.errors import GeometryError
from fgloc.flight import ConicSeries, FrameIndex, Ring
from fgloc.geometry.conics import fit_ellipse, is_ellipse, sampson_distances
from fgloc.sim.world import World

_RINGS = (Ring.OUTER, Ring.INNER)


@dataclass(frozen=True)
class ConicSimSettings:
    """Detector-like perturbation settings (see :class:`fgloc.sim.scenarios.ConicNoiseSpec`)."""

    pixel_sigma: float = 0.2
    blur_factor: float = 0.05
    partial_arc_probability: float = 0.08
    partial_arc_span_deg: tuple[float, float] = (150.0, 300.0)
    max_view_angle_deg: float = 65.0
    max_occluded_fraction: float = 0.5
    rope_diameter: float = 0.006
    rope_margin_px: float = 1.5
    image_margin_px: float = 4.0
    points_per_pixel: float = 1.0
    exposure: float = 0.002
    perfect: bool = False


@dataclass
class ConicSimResult:
    """Measured and exact conics, plus per-frame visibility of each marker (both rings kept)."""

    conics: ConicSeries
    truth: ConicSeries
    visible: dict[int, np.ndarray]  # marker id -> (n_frames,) bool, both rings measured


def circles_to_pixel_conics(center: np.ndarray, normal: np.ndarray, radius: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Vectorized :func:`fgloc.geometry.conics.circle_to_pixel_conic`: (N, 3, 3) normalized conics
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
    return _normalize(C)


def _normalize(C: np.ndarray) -> np.ndarray:
    C = 0.5 * (C + np.swapaxes(C, 1, 2))
    norm = np.linalg.norm(C.reshape(len(C), -1), axis=1)
    sign = np.where(C[:, 0, 0] + C[:, 1, 1] >= 0.0, 1.0, -1.0)
    return C * (sign / norm)[:, None, None]


def _coefficients(C: np.ndarray) -> np.ndarray:
    return np.column_stack([C[:, 0, 0], C[:, 0, 1], C[:, 1, 1], C[:, 0, 2], C[:, 1, 2], C[:, 2, 2]])


def _circle_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane perpendicular to each (N, 3) normal."""
    helper = np.where(np.abs(normal[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(normal, e1)
    return e1, e2


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of (N, 2) points to the segment a-b (2-vectors)."""
    ab = b - a
    length2 = float(ab @ ab)
    if length2 < 1e-12:
        return np.linalg.norm(points - a, axis=1)
    s = np.clip(((points - a) @ ab) / length2, 0.0, 1.0)
    return np.linalg.norm(points - (a + s[:, None] * ab), axis=1)


def simulate_conics(world: World, frames: FrameIndex, settings: ConicSimSettings, rng: np.random.Generator, progress=None) -> ConicSimResult:
    """Simulate conics.csv rows (and their exact counterparts) for every frame (module docstring)."""
    config = world.config
    camera = config.camera.model
    K = camera.K
    focal = 0.5 * (K[0, 0] + K[1, 1])
    stamps = np.asarray(frames.t, float)
    n_frames = len(stamps)
    markers = config.markers
    R_CB = world.R_BC.T

    # Exposure time per (frame, marker): iterate once on the marker centre's raw image row.
    t_centre = world.exposure_time(stamps)
    rows = {}
    exposure = {}
    for marker in markers:
        t_e = t_centre
        for _ in range(2):
            R_GC, p_C = world.camera_poses(t_e)
            R_GL, p_L = world.bird_poses(t_e)
            centre_C = np.einsum("nji,nj->ni", R_GC, p_L + R_GL @ world.t_LF[marker.id] - p_C)
            depth_ok = centre_C[:, 2] > 0.1
            safe = np.where(depth_ok[:, None], centre_C, np.array([0.0, 0.0, 1.0]))
            row = camera.project(safe, distorted=True)[:, 1]
            row = np.clip(row, 0.0, camera.height - 1.0)
            t_e = world.exposure_time(stamps, row)
        rows[marker.id] = row
        exposure[marker.id] = t_e

    settings_sigma = 0.0 if settings.perfect else settings.pixel_sigma
    out_rows: list[tuple] = []
    truth_rows: list[tuple] = []
    visible = {m.id: np.zeros(n_frames, bool) for m in markers}
    report_every = max(n_frames // 40, 1)
    half_rope_px_extra = settings.rope_margin_px

    for marker in markers:
        t_e = exposure[marker.id]
        R_GC, p_C = world.camera_poses(t_e)
        R_GL, p_L = world.bird_poses(t_e)
        R_CG = np.swapaxes(R_GC, 1, 2)
        centre = np.einsum("nij,nj->ni", R_CG, p_L + R_GL @ world.t_LF[marker.id] - p_C)
        normal = np.einsum("nij,nj->ni", R_CG, R_GL[:, :, 2])
        # Velocity of the centre in the image for motion blur: finite difference over 1 ms.
        R_GC2, p_C2 = world.camera_poses(t_e + 1e-3)
        R_GL2, p_L2 = world.bird_poses(t_e + 1e-3)
        centre2 = np.einsum("nji,nj->ni", R_GC2, p_L2 + R_GL2 @ world.t_LF[marker.id] - p_C2)
        # Rope ends in C.
        p_A, p_top = world.rope_segments(t_e)
        rope_a = np.einsum("nij,nj->ni", R_CG, p_A - p_C)
        rope_b = np.einsum("nij,nj->ni", R_CG, p_top - p_C)

        distance = np.linalg.norm(centre, axis=1)
        facing = -np.sum(normal * centre, axis=1) / np.maximum(distance, 1e-9)
        view_ok = (centre[:, 2] > 0.3) & (facing > np.cos(np.radians(settings.max_view_angle_deg)))
        radii = np.array([marker.radius(r) for r in _RINGS])
        true_C = {
            ring: circles_to_pixel_conics(centre, normal, np.full(n_frames, radii[k]), K) for k, ring in enumerate(_RINGS)
        }
        e1, e2 = _circle_basis(normal)

        for i in np.flatnonzero(view_ok):
            # Outer ring fully inside the raw image (with margin), else the marker is not detected.
            n_outer = int(np.clip(np.ceil(settings.points_per_pixel * 2 * np.pi * radii[0] * focal / centre[i, 2]), 24, 720))
            kept_any = False
            ring_rows = []
            for k, ring in enumerate(_RINGS):
                r = radii[k]
                n_pts = n_outer if k == 0 else int(np.clip(np.ceil(n_outer * radii[1] / radii[0]), 16, 720))
                phi = np.linspace(0.0, 2 * np.pi, n_pts, endpoint=False) + rng.uniform(0.0, 2 * np.pi)
                points_C = centre[i] + r * (np.cos(phi)[:, None] * e1[i] + np.sin(phi)[:, None] * e2[i])
                if np.any(points_C[:, 2] <= 0.05):
                    break
                undistorted = camera.project(points_C, distorted=False)
                raw = camera.distort_pixels(undistorted)
                if k == 0 and not np.all(camera.contains(raw, settings.image_margin_px)):
                    break
                keep = np.ones(n_pts, bool)
                # Rope: a straight line in undistorted pixels; points within its half width are hidden.
                a3, b3 = rope_a[i], rope_b[i]
                if b3[2] > 0.05:
                    if a3[2] < 0.05:  # clip the rope where it passes behind/next to the camera
                        s = (0.05 - b3[2]) / (a3[2] - b3[2])
                        a3 = b3 + s * (a3 - b3)
                    a2 = camera.project(a3, distorted=False)[0]
                    b2 = camera.project(b3, distorted=False)[0]
                    half_width = 0.5 * settings.rope_diameter * focal / b3[2] + half_rope_px_extra
                    hidden = _segment_distance(undistorted, a2, b2) < half_width
                    if hidden.mean() > settings.max_occluded_fraction:
                        continue
                    keep &= ~hidden
                coefficients_true = tuple(_coefficients(true_C[ring][i : i + 1])[0])
                if settings.perfect:
                    ring_rows.append((ring, coefficients_true, float(keep.mean()), coefficients_true))
                    kept_any = True
                    continue
                if rng.random() < settings.partial_arc_probability:
                    span = np.radians(rng.uniform(*settings.partial_arc_span_deg))
                    start = rng.uniform(0.0, 2 * np.pi)
                    keep &= ((phi - start) % (2 * np.pi)) < span
                if keep.sum() < 12:
                    continue
                image_speed = np.linalg.norm(
                    camera.project(centre2[i], distorted=False)[0] - camera.project(centre[i], distorted=False)[0]
                ) / 1e-3
                blur_px = image_speed * settings.exposure
                sigma = settings_sigma + settings.blur_factor * blur_px
                noisy_raw = raw[keep] + rng.standard_normal((int(keep.sum()), 2)) * sigma
                measured = camera.undistort_pixels(noisy_raw)
                try:
                    C = fit_ellipse(measured)
                except GeometryError:
                    continue
                if not is_ellipse(C):
                    continue
                rms = float(np.sqrt(np.mean(sampson_distances(C, measured) ** 2)))
                score = float(np.clip(keep.mean() * np.exp(-rms / 1.0), 0.0, 1.0))
                ring_rows.append((ring, tuple(_coefficients(C[None])[0]), score, coefficients_true))
                kept_any = True
            if not kept_any:
                continue
            rings_seen = set()
            for ring, coefficients, score, coefficients_true in ring_rows:
                out_rows.append((stamps[i], int(frames.frame[i]), marker.id, ring.value, *coefficients, score))
                truth_rows.append((stamps[i], int(frames.frame[i]), marker.id, ring.value, *coefficients_true, 1.0))
                rings_seen.add(ring)
            visible[marker.id][i] = len(rings_seen) == 2
            if progress is not None and i % report_every == 0:
                progress((list(m.id for m in markers).index(marker.id) + i / n_frames) / len(markers))

    return ConicSimResult(_series(out_rows), _series(truth_rows), visible)


def _series(rows: list[tuple]) -> ConicSeries:
    """Rows (t, frame, marker, ring, a..f, score) sorted by time, frame, marker, ring."""
    rows = sorted(rows, key=lambda r: (r[0], r[1], r[2], r[3] != Ring.OUTER.value))
    if not rows:
        empty = np.zeros(0)
        return ConicSeries(empty, empty.astype(np.int64), empty.astype(np.int64), empty.astype(str), np.zeros((0, 6)), empty, np.array([], dtype=object))
    t = np.array([r[0] for r in rows], float)
    return ConicSeries(
        t=t,
        frame=np.array([r[1] for r in rows], np.int64),
        marker=np.array([r[2] for r in rows], np.int64),
        ring=np.array([r[3] for r in rows], dtype=str),
        coefficients=np.array([r[4:10] for r in rows], float),
        score=np.array([r[10] for r in rows], float),
        source=np.array(["sim"] * len(rows), dtype=object),
    )
