"""Small synthetic flights for unit tests that must not depend on the simulator.

A configuration like the paper's (2704x1520 camera, HFOV 90 deg, two ring markers) and helpers to
project ring circles to (optionally noisy, edge-point fitted) pixel conics.
"""

from __future__ import annotations

import numpy as np

from fgloc.base.flight import (
    AttitudeNoise,
    AttitudeSeries,
    CameraConfig,
    ConicSeries,
    Extrinsics,
    Flight,
    FlightConfig,
    GnssNoise,
    ImuNoise,
    ImuSeries,
    Marker,
    PoseSeries,
    Ring,
    Rope,
)
from fgloc.base.geometry.camera import Camera, intrinsics_from_fov
from fgloc.base.geometry.conics import circle_to_pixel_conic, fit_ellipse, matrix_to_coefficients
from fgloc.base.geometry.frames import GeodeticOrigin

R_BC_DOWN = np.diag([1.0, -1.0, -1.0])  # camera looking down: z_C = -z_B, x_C = x_B


def make_config(readout: float = 0.02) -> FlightConfig:
    K = intrinsics_from_fov(2704, 1520, np.radians(90.0))
    return FlightConfig(
        origin=GeodeticOrigin(45.0, -75.0, 100.0),
        camera=CameraConfig(Camera(K, np.zeros(5), 2704, 1520), fps=30.0, readout=readout),
        extrinsics=Extrinsics(R_BC_DOWN.copy(), np.array([0.0, 0.05, -0.1])),
        markers=(
            Marker(1, 0.2684, 0.11, np.array([-0.35, 0.0, 0.05])),
            Marker(2, 0.2684, 0.11, np.array([0.35, 0.0, 0.05])),
        ),
        rope=Rope(7.0, np.array([0.0, 0.0, -0.2])),
        imu=ImuNoise(8.7e-5, 1e-6, 4.8e-4, 1e-5, 200.0),
        ahrs=AttitudeNoise(np.radians(0.2), np.radians(1.0), 50.0),
        gnss=GnssNoise(0.015, np.radians(0.015), np.radians(0.05), 100.0),
    )


def ring_points(center: np.ndarray, normal: np.ndarray, radius: float, K: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """Undistorted pixel points on the image of a 3D circle (camera frame), about ``spacing`` px apart."""
    normal = normal / np.linalg.norm(normal)
    a = np.cross(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(normal, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    dense = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    X = center + radius * (np.cos(dense)[:, None] * a + np.sin(dense)[:, None] * b)
    uv = (X @ K.T)[:, :2] / X[:, 2:3]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(uv, axis=0), axis=1))]
    count = max(int(arc[-1] / spacing), 8)
    wanted = np.linspace(0.0, arc[-1], count, endpoint=False)
    return np.column_stack([np.interp(wanted, arc, uv[:, 0]), np.interp(wanted, arc, uv[:, 1])])


def ring_conic(center, normal, radius, K, noise_px: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """Pixel conic of a circle: exact, or fitted to noisy edge points (``noise_px`` one sigma)."""
    if noise_px <= 0.0:
        return circle_to_pixel_conic(center, normal, radius, K)
    points = ring_points(center, normal, radius, K)
    points = points + (rng or np.random.default_rng()).normal(0.0, noise_px, points.shape)
    return fit_ellipse(points)


def conic_series(rows: list[tuple[float, int, int, Ring, np.ndarray]]) -> ConicSeries:
    """ConicSeries from (t, frame, marker, ring, 3x3 conic) rows."""
    return ConicSeries(
        t=np.array([r[0] for r in rows], float),
        frame=np.array([r[1] for r in rows], np.int64),
        marker=np.array([r[2] for r in rows], np.int64),
        ring=np.array([Ring(r[3]).value for r in rows]),
        coefficients=np.array([matrix_to_coefficients(r[4]) for r in rows]),
        score=np.ones(len(rows)),
    )


def minimal_flight(config: FlightConfig, conics: ConicSeries, duration: float = 1.0) -> Flight:
    """A Flight around the given conics with a hovering UAV and a static bird (for measurement tests)."""
    t = np.arange(0.0, duration + 1e-9, 0.01)
    unit_q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    return Flight(
        config=config,
        master=PoseSeries(t, np.tile([0.0, 0.0, 30.0], (len(t), 1)), unit_q),
        imu=ImuSeries(t, np.zeros((len(t), 3)), np.tile([0.0, 0.0, 9.80665], (len(t), 1))),
        ahrs=AttitudeSeries(t, unit_q),
        conics=conics,
    )


def marker_circles(config: FlightConfig, R_CL: np.ndarray, p_CL: np.ndarray):
    """(marker, ring, centre_C, normal_C, radius) of every ring for a bird pose in the camera frame."""
    out = []
    for marker in config.markers:
        center = p_CL + R_CL @ marker.t_LF
        normal = R_CL[:, 2]
        for ring in Ring:
            out.append((marker.id, ring, center, normal, marker.radius(ring)))
    return out
