"""Keyframes of a flight: camera times with everything the graph needs at each, as plain data.

A keyframe is a camera frame time ``t`` (s). At each: the UAV's attach point ``p_A`` (G), the AHRS
reference ``R_GL``, the gyro rate (for carrying the bird to a rolling-shutter exposure time) and the
vision measurements of that frame, each with its own exposure ``delay`` and camera pose
``(R_CG, p_C)`` at the exposure time (interpolated from the UAV's GNSS/INS solution).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from factors.conic import RingObservation, sample_measured_ellipse
from factors.exposure import Exposure
from fgloc.base.errors import EstimationError, GeometryError
from fgloc.base.flight import Flight, Ring
from fgloc.base.geometry import so3
from fgloc.base.geometry.conics import conic_to_ellipse
from fgloc.estimation.measurements import (
    DEFAULT_EDGE_NOISE_PX,
    ConicObservations,
    FiducialFix,
    attach_point,
    calibrate_edge_noise,
    fiducial_fixes,
)
from fgloc.estimation.measurements.fixes import edge_noise_scale
from fgloc.estimation.measurements.floor import vision_noise_floor
from fgloc.estimation.smoothing.options import SmootherOptions, VisionFactor


@dataclass
class PositionObservation:
    """A marker-centre fix: camera-frame position (m) and covariance (m^2), and its exposure
    (camera pose at the exposure's stamp, its rate, delay after the keyframe)."""

    marker: int
    exposure: Exposure
    position_C: np.ndarray
    covariance_C: np.ndarray


@dataclass
class ConicObservation:
    """The rings of one marker in one frame, as points sampled on the measured ellipses."""

    marker: int
    exposure: Exposure
    rings: list[RingObservation]
    view: tuple[np.ndarray, np.ndarray] | None = None  # the frame's fix (centre, normal) in C, if any
    noise_scale: float = 1.0  # the lens's stretch of edge noise at the rings (measurements.fixes.edge_noise_scale)


@dataclass
class Keyframe:
    """Everything the graph needs at one camera time."""

    index: int
    t: float
    p_A: np.ndarray
    R_ahrs: np.ndarray
    gyro: np.ndarray
    positions: list[PositionObservation] = field(default_factory=list)
    conics: list[ConicObservation] = field(default_factory=list)

    @property
    def has_vision(self) -> bool:
        return bool(self.positions or self.conics)


@dataclass
class KeyframeSet:
    """The keyframes of a flight, the fixes used for initialization, the edge noise (px) and the
    vision noise floor (one-sigma per camera axis, m, see fgloc.estimation.measurements.floor)."""

    keyframes: list[Keyframe]
    fixes: list[FiducialFix]
    edge_noise_px: float
    vision_floor: np.ndarray


def camera_poses(flight: Flight, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R_CG`` (N, 3, 3) and the camera centre ``p_C`` (N, 3) in G at times ``t`` from the UAV's
    GNSS/INS solution and the nominal extrinsics."""
    R_GB, p_B = flight.master.interpolate(np.atleast_1d(t))
    extrinsics = flight.config.extrinsics
    R_CG = np.einsum("ji,njk->nik", extrinsics.R_BC, np.swapaxes(R_GB, 1, 2))
    p_C = p_B + np.einsum("nij,j->ni", R_GB, extrinsics.p_BC)
    return R_CG, p_C


# Half-width (s) of the central difference giving the camera's motion at an exposure. The UAV's
# solution (100 Hz) carries white position noise (simulated: 2 mm per sample); over +-10 ms it put
# ~14 cm/s of noise into the camera velocity, comparable to the bird's relative velocity that makes
# the time offset observable, and the time offset came out at 30-50 % of the truth (regression
# dilution). Over +-50 ms the noise is ~3 cm/s and the UAV's motion is still locally quadratic.
_RATE_STEP = 0.05


def exposures(flight: Flight, t: np.ndarray, keyframes: list[Keyframe], owner: np.ndarray) -> list[Exposure | None]:
    """Exposure geometry of measurements stamped ``t`` (s, rolling-shutter corrected) that belong to
    the keyframes ``owner`` (-1: none): the camera pose at ``t``, its time derivative and the
    bird's carry from the keyframe (delay, gyro rotation, and the gyro rate that turns the bird
    over the time offset)."""
    R_CG, p_C = camera_poses(flight, t)
    R_plus, p_plus = camera_poses(flight, t + _RATE_STEP)
    R_minus, p_minus = camera_poses(flight, t - _RATE_STEP)
    R_rate = (R_plus - R_minus) / (2.0 * _RATE_STEP)
    p_rate = (p_plus - p_minus) / (2.0 * _RATE_STEP)
    # The bird's turn over each delay from its keyframe's gyro, in one call (bias neglected: at
    # 10 ms a 10 deg/h bias turns it by 3e-8 rad).
    seen = np.flatnonzero(owner >= 0)
    delays = np.array([float(t[i] - keyframes[owner[i]].t) for i in seen])
    turns = so3.exp(np.array([keyframes[owner[i]].gyro for i in seen]).reshape(-1, 3) * delays[:, None]) if len(seen) else None
    out: list[Exposure | None] = [None] * len(t)
    for n, i in enumerate(seen):
        kf = keyframes[owner[i]]
        out[i] = Exposure(R_CG[i], p_C[i], float(delays[n]), turns[n], R_rate[i], p_rate[i], kf.gyro)
    return out


def ahrs_rotations(flight: Flight, t: np.ndarray) -> np.ndarray:
    """AHRS ``R_GL`` (N, 3, 3) at times ``t`` by slerp (clamped to the series' ends)."""
    ahrs = flight.ahrs
    times = np.clip(np.atleast_1d(t), ahrs.t[0], ahrs.t[-1])
    return Slerp(ahrs.t, Rotation.from_quat(so3.wxyz_to_xyzw(ahrs.quaternion)))(times).as_matrix()


def keyframe_times(flight: Flight, stride: int = 1) -> np.ndarray:
    """Camera frame times inside the IMU's span (frames.csv, else the conics' frame times)."""
    if flight.frames is not None and len(flight.frames):
        t = np.asarray(flight.frames.t, dtype=float)
    elif flight.conics is not None and len(flight.conics):
        t = np.unique(flight.conics.t)
    else:
        raise EstimationError("the flight has neither frames.csv nor conics.csv: no camera times for keyframes")
    t = t[(t >= flight.imu.t[0]) & (t <= flight.imu.t[-1])]
    t = t[:: max(int(stride), 1)]
    if len(t) < 2:
        raise EstimationError("fewer than two camera frames fall inside the IMU's time span")
    return t


def build_keyframes(flight: Flight, options: SmootherOptions, observations: ConicObservations | None = None,
                    fixes: list[FiducialFix] | None = None) -> KeyframeSet:
    """Keyframes with their measurements of the chosen kind (see the module docstring);
    ``observations``: the flight's conic geometry when already computed; ``fixes``: the flight's
    fixes (``fiducial_fixes(flight, options.measurements, ...)``) when already made."""
    t = keyframe_times(flight, options.keyframe_stride)
    config = flight.config
    R_GB, p_B = flight.master.interpolate(t)
    p_A = attach_point(config, R_GB, p_B)
    R_ahrs = ahrs_rotations(flight, t)
    gyro = np.column_stack([np.interp(t, flight.imu.t, flight.imu.gyro[:, k]) for k in range(3)])
    keyframes = [Keyframe(i, float(t[i]), p_A[i], R_ahrs[i], gyro[i]) for i in range(len(t))]
    period = float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / config.camera.fps

    def nearest(times: np.ndarray) -> np.ndarray:
        index = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
        index = np.where(np.abs(times - t[index - 1]) <= np.abs(times - t[index]), index - 1, index)
        return np.where(np.abs(times - t[index]) <= 0.5 * period, index, -1)

    if fixes is None:
        fixes = fiducial_fixes(flight, options.measurements, observations) if flight.conics is not None else []
    edge_noise = options.edge_noise_px
    if edge_noise is None:
        edge_noise = (fixes[0].edge_noise_px if fixes else None) or calibrate_edge_noise(flight) or DEFAULT_EDGE_NOISE_PX
    floor = np.zeros(3) if options.vision_floor is None else np.asarray(options.vision_floor, dtype=float)
    if fixes:
        owner = nearest(np.array([f.t_frame for f in fixes]))
        if options.vision_floor is None:  # the camera poses at the fixes' exposures (no Exposure records needed)
            R_CG, p_C = camera_poses(flight, np.array([f.t for f in fixes]))
            floor = vision_noise_floor(flight, fixes, np.ascontiguousarray(R_CG), p_C)
        if options.measurement is VisionFactor.POSITION:
            for i, exposure in enumerate(exposures(flight, np.array([f.t for f in fixes]), keyframes, owner)):
                if exposure is not None:
                    fix = fixes[i]
                    keyframes[owner[i]].positions.append(PositionObservation(fix.marker, exposure, fix.position_C, fix.covariance_C))
    if options.measurement is VisionFactor.CONIC and flight.conics is not None and len(flight.conics):
        _attach_conics(flight, keyframes, nearest, options, {(f.frame, f.marker): f for f in fixes})
    return KeyframeSet(keyframes, fixes, float(edge_noise), floor)


def _attach_conics(flight: Flight, keyframes: list[Keyframe], nearest, options: SmootherOptions, fixes_by_view: dict) -> None:
    conics = flight.conics
    config = flight.config
    height = config.camera.model.height
    readout = config.camera.readout
    groups: dict[tuple[int, int], list[int]] = {}
    for i in range(len(conics)):
        groups.setdefault((int(conics.frame[i]), int(conics.marker[i])), []).append(i)
    matrices = conics.matrices()
    entries = []
    for (frame, marker), rows in groups.items():
        rings, rows_used = [], []
        for i in rows:
            try:
                points = sample_measured_ellipse(matrices[i], options.conic_points)
                # Rolling shutter runs over raw image rows: the centre distorted back into the image.
                center = conic_to_ellipse(matrices[i]).center
            except GeometryError:
                continue  # not an ellipse: nothing to compare with
            center_row = float(config.camera.model.distort_pixels(center)[0, 1])
            rings.append((RingObservation(config.marker(marker).radius(Ring(conics.ring[i])), points), center_row, center))
            rows_used.append(i)
        if rings:
            # The outer ring (larger) sets the exposure row when present.
            outer = [r for r, i in zip(rings, rows_used) if conics.ring[i] == Ring.OUTER.value]
            row, center = (outer or rings)[0][1:]
            t_frame = float(conics.t[rows_used[0]])
            fix = fixes_by_view.get((frame, marker))
            view = None if fix is None else (fix.position_C, fix.normal_C)
            scale = float(edge_noise_scale(config.camera.model, np.asarray(center)[None])[0])
            entries.append((t_frame, t_frame + readout * (row / (height - 1) - 0.5), marker, [r[0] for r in rings], view, scale))
    if not entries:
        return
    owner = nearest(np.array([e[0] for e in entries]))
    for i, exposure in enumerate(exposures(flight, np.array([e[1] for e in entries]), keyframes, owner)):
        if exposure is not None:
            keyframes[owner[i]].conics.append(ConicObservation(entries[i][2], exposure, entries[i][3], entries[i][4], entries[i][5]))
