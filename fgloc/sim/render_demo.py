"""A small hand-built :class:`~fgloc.sim.world.World` for renderer tests, benchmarks and vision work.

A hovering UAV (slow drift, small attitude wobble) with the paper's camera looking down and a bird on
a taut rope swinging as a small-amplitude spherical pendulum with a slowly oscillating heading. It is
kinematic, not the simulator's dynamics (``fgloc.sim.dynamics``): the rope constraint
``|p_L - p_A| = l`` and the bird's attitude convention (``z_L = -u``, the rope direction) hold exactly,
which is all the renderer needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.base.flight import (
    AttitudeNoise,
    CameraConfig,
    Extrinsics,
    FlightConfig,
    FrameIndex,
    GnssNoise,
    ImuNoise,
    Marker,
    PoseSeries,
    Rope,
)
from fgloc.base.geometry.camera import Camera, intrinsics_from_fov
from fgloc.base.geometry.frames import GeodeticOrigin
from fgloc.base.geometry.so3 import xyzw_to_wxyz
from fgloc.sim.world import World

# Camera looking down: z_C = -z_B (optical axis), x_C = x_B (columns), y_C = -y_B (rows).
R_BC_DOWN = np.diag([1.0, -1.0, -1.0])
GRAVITY = 9.80665


@dataclass(frozen=True)
class DemoMotion:
    """Swing and drift of the demo world: pendulum amplitudes (rad) about East and North and their
    phase (rad), bird heading (rad, forward axis from East toward North) with an oscillation amplitude
    (rad) and period (s), UAV drift velocity (m/s, ENU) and attitude wobble amplitude (rad)."""

    swing_east: float = 0.06
    swing_north: float = 0.04
    swing_phase: float = 1.1
    heading: float = np.pi / 2.0
    heading_amplitude: float = 0.3
    heading_period: float = 9.0
    drift: tuple[float, float, float] = (0.3, 0.1, 0.0)
    wobble: float = 0.02


def demo_config(
    readout: float = 0.015,
    distortion: tuple[float, float, float, float, float] = (-0.045, 0.012, 0.0002, -0.0001, 0.0),
    outer_diameter: float = 0.2684,
    inner_diameter: float = 0.11,
) -> FlightConfig:
    """The paper-like configuration: 2704x1520 camera, HFOV 90 deg, mild barrel distortion, rolling
    shutter ``readout`` (s), two ring markers 0.56 m apart across the bird's top, 7 m rope (the
    simulator's flight2 layout, docs/scenarios.md)."""
    K = intrinsics_from_fov(2704, 1520, np.radians(90.0))
    return FlightConfig(
        origin=GeodeticOrigin(46.5, 6.6, 400.0),
        camera=CameraConfig(Camera(K, np.array(distortion, float), 2704, 1520), fps=30.0, readout=readout),
        extrinsics=Extrinsics(R_BC_DOWN.copy(), np.array([0.0, 0.12, -0.15])),
        markers=(
            Marker(1, outer_diameter, inner_diameter, np.array([-0.28, 0.02, 0.07])),
            Marker(2, outer_diameter, inner_diameter, np.array([0.28, 0.02, 0.07])),
        ),
        rope=Rope(7.0, np.array([0.0, 0.0, -0.25])),
        imu=ImuNoise(8.7e-5, 1e-6, 4.8e-4, 1e-5, 200.0),
        ahrs=AttitudeNoise(np.radians(0.2), np.radians(1.0), 50.0),
        gnss=GnssNoise(0.015, np.radians(0.015), np.radians(0.05), 100.0),
        metadata={"scenario": "render-demo"},
    )


def _bird_rotation(u: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """``R_GL`` with ``z_L = -u`` and the forward axis ``y_L`` in the vertical plane of ``heading``."""
    z = -u
    h = np.column_stack([np.cos(heading), np.sin(heading), np.zeros_like(heading)])
    x = np.cross(h, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def demo_world(
    duration: float = 4.0,
    motion: DemoMotion = DemoMotion(),
    config: FlightConfig | None = None,
    altitude: float = 30.0,
    time_offset: float = 0.004,
    rate: float = 200.0,
) -> World:
    """A hovering-UAV world of ``duration`` s sampled at ``rate`` Hz, the UAV at ``altitude`` m above
    the origin, the bird on the configured rope below it, swinging as described by ``motion``."""
    config = config or demo_config()
    t = np.arange(0.0, duration + 0.5 / rate, 1.0 / rate)
    drift = np.asarray(motion.drift, float)
    p_B = np.array([0.0, 0.0, altitude]) + t[:, None] * drift
    wobble = motion.wobble * np.column_stack(
        [np.sin(2 * np.pi * t / 3.1), np.sin(2 * np.pi * t / 4.3 + 0.5), 0.5 * np.sin(2 * np.pi * t / 7.7)]
    )
    R_GB = Rotation.from_rotvec(wobble).as_matrix()
    length = config.rope.length
    omega = np.sqrt(GRAVITY / length)
    a_e = motion.swing_east * np.sin(omega * t)
    a_n = motion.swing_north * np.sin(omega * t + motion.swing_phase)
    u = np.column_stack([np.sin(a_e), np.sin(a_n), -np.ones_like(t)])
    u[:, 2] = -np.sqrt(np.clip(1.0 - u[:, 0] ** 2 - u[:, 1] ** 2, 0.0, 1.0))
    p_A = p_B + np.einsum("nij,j->ni", R_GB, config.rope.p_BA)
    p_L = p_A + length * u
    heading = motion.heading + motion.heading_amplitude * np.sin(2 * np.pi * t / motion.heading_period)
    R_GL = _bird_rotation(u, heading)
    to_q = lambda R: xyzw_to_wxyz(Rotation.from_matrix(R).as_quat())  # noqa: E731 - sign as scipy gives it
    return World(
        config=config,
        uav=PoseSeries(t, p_B, to_q(R_GB)),
        bird=PoseSeries(t, p_L, to_q(R_GL)),
        R_BC=config.extrinsics.R_BC @ Rotation.from_rotvec([0.004, -0.003, 0.002]).as_matrix(),
        p_BC=config.extrinsics.p_BC + np.array([0.003, -0.002, 0.001]),
        time_offset=time_offset,
        t_LF={m.id: np.asarray(m.t_LF, float) + np.array([0.002, -0.001, 0.0]) for m in config.markers},
        rope_length=length,
        p_BA=np.asarray(config.rope.p_BA, float).copy(),
        bird_top_height=0.07,
    )


def demo_frames(world: World, start: float = 0.1, count: int | None = None) -> FrameIndex:
    """Frame stamps at the camera rate from ``start`` (s) to the end of the world (or ``count``)."""
    fps = world.config.camera.fps
    end = world.uav.t[-1] - 0.1
    t = np.arange(start, end, 1.0 / fps)
    if count is not None:
        t = t[:count]
    return FrameIndex(np.arange(len(t), dtype=np.int64), t)
