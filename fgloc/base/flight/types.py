"""The flight format's records: file and column names, the flight.yaml configuration and the
time series of the CSV files (docs/flight-format.md), as dataclasses without I/O."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline, Slerp

from fgloc.base.gauss_markov import correlated_sample_factor
from fgloc.base.geometry.camera import Camera
from fgloc.base.geometry.frames import GeodeticOrigin
from fgloc.base.geometry.interpolation import hermite_positions, hermite_rotations
from fgloc.base.geometry.so3 import wxyz_to_xyzw, xyzw_to_wxyz

SCHEMA_VERSION = 1

FLIGHT_YAML = "flight.yaml"
MASTER_CSV = "master.csv"
IMU_CSV = "imu.csv"
AHRS_CSV = "ahrs.csv"
FRAMES_CSV = "frames.csv"
CONICS_CSV = "conics.csv"
TRUTH_CONICS_CSV = "truth_conics.csv"  # noise-free conics of a simulated flight, same format as conics.csv
TRUTH_CSV = "truth.csv"
ESTIMATE_CSV = "estimate.csv"

QUATERNION_COLUMNS = ["qw", "qx", "qy", "qz"]
POSITION_COLUMNS = ["east", "north", "up"]
VELOCITY_COLUMNS = ["ve", "vn", "vu"]
CONIC_COLUMNS = ["a", "b", "c", "d", "e", "f"]
# Optional conics.csv columns: the conic's own covariance, the upper triangle of the 5x5 covariance
# of theta = (c_u, c_v, A11, A12, A22) (the ellipse (x - c)^T A (x - c) = 1 in undistorted px;
# fgloc.base.geometry.conics.conic_to_theta), row by row. Empty cells: no estimate for that row.
THETA_NAMES = ["cu", "cv", "a11", "a12", "a22"]
CONIC_COVARIANCE_COLUMNS = [f"cov_{THETA_NAMES[i]}_{THETA_NAMES[j]}" for i in range(5) for j in range(i, 5)]


class Ring(str, Enum):
    """Which edge of a ring marker a conic belongs to."""

    OUTER = "outer"
    INNER = "inner"


# --------------------------------------------------------------------------------------------
# Configuration records (flight.yaml)


@dataclass(frozen=True)
class Marker:
    """A ring fiducial: a black annulus between two circles in the bird's xy-plane.

    ``outer_diameter``/``inner_diameter`` in metres; ``t_LF`` the centre in the bird frame L (m).
    """

    id: int
    outer_diameter: float
    inner_diameter: float
    t_LF: np.ndarray

    def radius(self, ring: Ring | str) -> float:
        """Radius (m) of the given ring's circle."""
        return 0.5 * (self.outer_diameter if Ring(ring) is Ring.OUTER else self.inner_diameter)


@dataclass(frozen=True)
class CameraConfig:
    """The UAV camera: intrinsics and lens model with its distortion, frame rate (Hz), rolling-shutter readout time
    (s, first to last row) and the calibrated time offset (s) already applied to frame times
    (``t_common = t_camera + time_offset``)."""

    model: Camera
    fps: float = 30.0
    readout: float = 0.0
    time_offset: float = 0.0


@dataclass(frozen=True)
class Extrinsics:
    """Camera mounting on the UAV: ``R_BC`` (C to B) and the camera centre ``p_BC`` in B (m)."""

    R_BC: np.ndarray
    p_BC: np.ndarray


@dataclass(frozen=True)
class Rope:
    """Nominal rope length (m) from the attach point ``p_BA`` (in B, m) to the bird's origin, and
    ``stretch_sigma`` (m): one sigma of how far that distance departs from its constant in-flight
    value (the rope's stretch under the changing tension, sag, the entry point moving with the
    bird's tilt); 0 for an inextensible straight rope ending at the origin, None when the file does
    not state it (the estimators then assume a generous value, see
    :func:`fgloc.estimation.measurements.rope.rope_constraint_sigma`)."""

    length: float
    p_BA: np.ndarray
    stretch_sigma: float | None = None


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise densities: gyro (rad/s/sqrt(Hz)), gyro bias random walk
    (rad/s^2/sqrt(Hz)), accel (m/s^2/sqrt(Hz)), accel bias random walk (m/s^3/sqrt(Hz)); rate (Hz)."""

    gyro_noise_density: float
    gyro_bias_random_walk: float
    accel_noise_density: float
    accel_bias_random_walk: float
    rate: float = 200.0


@dataclass(frozen=True)
class AttitudeNoise:
    """One-sigma attitude errors (rad) about the horizontal axes and heading; rate (Hz);
    ``tilt_correlation_time`` / ``heading_correlation_time`` (s): how long the roll/pitch and heading
    errors stay correlated (first-order Gauss-Markov; optional in flight.yaml, 5 s and 60 s when
    absent: the AHRS-class slow tilt error and heading drift; 0 = white)."""

    roll_pitch_sigma: float
    heading_sigma: float
    rate: float
    tilt_correlation_time: float = 5.0
    heading_correlation_time: float = 60.0

    def fused_sigmas(
        self, interval: float, tilt_correlation: float | None = None, heading_correlation: float | None = None
    ) -> tuple[float, float]:
        """Roll/pitch and heading sigmas (rad) for samples ``interval`` s apart fused as if white:
        each variance times :func:`correlated_sample_factor` of its correlation time (the given
        one, or this record's when None)."""
        tilt = self.tilt_correlation_time if tilt_correlation is None else tilt_correlation
        heading = self.heading_correlation_time if heading_correlation is None else heading_correlation
        return (
            self.roll_pitch_sigma * math.sqrt(correlated_sample_factor(interval, tilt)),
            self.heading_sigma * math.sqrt(correlated_sample_factor(interval, heading)),
        )


@dataclass(frozen=True)
class GnssNoise:
    """UAV GNSS/INS one-sigma errors: position (m), roll/pitch and heading (rad); rate (Hz);
    ``position_correlation_time`` (s): how long the position error stays correlated (optional in
    flight.yaml; 20 s when absent, since post-processed RTK errors wander over tens of seconds)."""

    position_sigma: float
    roll_pitch_sigma: float
    heading_sigma: float
    rate: float = 100.0
    position_correlation_time: float = 20.0


@dataclass(frozen=True)
class Priors:
    """The user's one-sigma uncertainty of the nominal geometry in flight.yaml, which every estimator
    takes as its prior: rope length (m), camera lever arm p_BC (m, per axis), marker centres t_LF
    (m, per axis). Optional in flight.yaml (``priors:``); a file without it gets these generous
    defaults (a tape measure gives a 7 m rope to 1-2 cm)."""

    rope_length: float = 0.1
    lever_arm: float = 0.05
    marker_position: float = 0.03


@dataclass(frozen=True)
class FlightConfig:
    """Everything in flight.yaml. ``metadata`` holds free-form provenance (scenario, seed, version)."""

    origin: GeodeticOrigin
    camera: CameraConfig
    extrinsics: Extrinsics
    markers: tuple[Marker, ...]
    rope: Rope
    imu: ImuNoise
    ahrs: AttitudeNoise
    gnss: GnssNoise
    metadata: dict[str, Any] = field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION
    priors: Priors = field(default_factory=Priors)

    def marker(self, marker_id: int) -> Marker:
        """The marker with this id (KeyError if unknown)."""
        for marker in self.markers:
            if marker.id == marker_id:
                return marker
        raise KeyError(marker_id)

    @property
    def marker_ids(self) -> tuple[int, ...]:
        return tuple(marker.id for marker in self.markers)


# --------------------------------------------------------------------------------------------
# Time series records (CSV files)


SPLINE_BELOW_RATE = 20.0  # Hz: pose series sampled more sparsely are interpolated by splines


@dataclass
class PoseSeries:
    """A pose over time, ``R_GX`` as quaternions (N, 4) and ``p_X`` (N, 3) in G; optional one-sigma
    columns by name (e.g. ``std_east``)."""

    t: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    std: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    def rotations(self) -> np.ndarray:
        """(N, 3, 3) rotation matrices ``R_GX``."""
        return Rotation.from_quat(wxyz_to_xyzw(self.quaternion)).as_matrix()

    def interpolate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Pose at times ``t``: rotations (M, 3, 3) and positions (M, 3). Times outside the series
        are clamped to its ends.

        At GNSS/INS rates (>= :data:`SPLINE_BELOW_RATE`) slerp and linear interpolation are exact to
        well under a millimetre; a sparser series (a 1-10 Hz log) follows the UAV's motion by cubic
        splines of position and rotation, since linear chords would cut its turns by decimetres."""
        times = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), self.t[0], self.t[-1])
        if self._splines is not None:
            rotation, position = self._splines
            return rotation(times).as_matrix(), position(times)
        position = np.column_stack([np.interp(times, self.t, self.position[:, k]) for k in range(3)])
        return self._slerp(times).as_matrix(), position

    @cached_property
    def _slerp(self) -> Slerp:
        # Made once per series: its set-up (the relative rotation of every pair of neighbouring
        # samples) costs as much as an interpolation, and estimators interpolate a series often.
        return Slerp(self.t, Rotation.from_quat(wxyz_to_xyzw(self.quaternion)))

    @cached_property
    def _splines(self) -> tuple[RotationSpline, CubicSpline] | None:
        if len(self.t) < 4 or float(np.median(np.diff(self.t))) * SPLINE_BELOW_RATE <= 1.0:
            return None
        return RotationSpline(self.t, Rotation.from_quat(wxyz_to_xyzw(self.quaternion))), CubicSpline(self.t, self.position, axis=0)


@dataclass
class ImuSeries:
    """Bird IMU samples: angular rate (rad/s) and specific force (m/s^2) in L."""

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def gaps(self, max_gap: float) -> np.ndarray:
        """(G, 2) start and end times (s) of the intervals between samples longer than ``max_gap`` s."""
        long = np.flatnonzero(np.diff(self.t) > max_gap)
        return np.column_stack([self.t[long], self.t[long + 1]]) if len(long) else np.zeros((0, 2))


@dataclass
class AttitudeSeries:
    """Bird attitude reference (AHRS) ``R_GL`` as quaternions (N, 4)."""

    t: np.ndarray
    quaternion: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def rotations(self) -> np.ndarray:
        return Rotation.from_quat(wxyz_to_xyzw(self.quaternion)).as_matrix()


@dataclass
class FrameIndex:
    """Camera frames: index, time of the image's centre row (s) and, for image folders, file name."""

    frame: np.ndarray
    t: np.ndarray
    file: list[str] | None = None

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class ConicSeries:
    """Ring conics in undistorted pixel coordinates, one row per (frame, marker, ring)."""

    t: np.ndarray
    frame: np.ndarray
    marker: np.ndarray
    ring: np.ndarray  # of Ring values as strings
    coefficients: np.ndarray  # (N, 6): a, b, c, d, e, f
    score: np.ndarray
    source: np.ndarray | None = None  # e.g. "sim", "track", "detect"
    # (N, 5, 5) covariance of each conic's theta (px, 1/px^2; CONIC_COVARIANCE_COLUMNS); NaN rows
    # have no estimate of their own; None: the file has none (the fixes use their edge model).
    covariance: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t)

    def matrices(self) -> np.ndarray:
        """(N, 3, 3) conic matrices."""
        a, b, c, d, e, f = self.coefficients.T
        return np.stack([np.stack([a, b, d], -1), np.stack([b, c, e], -1), np.stack([d, e, f], -1)], -2)

    def select(self, mask: np.ndarray) -> "ConicSeries":
        """The rows where ``mask`` is true."""
        return ConicSeries(
            self.t[mask],
            self.frame[mask],
            self.marker[mask],
            self.ring[mask],
            self.coefficients[mask],
            self.score[mask],
            None if self.source is None else self.source[mask],
            None if self.covariance is None else self.covariance[mask],
        )


class Interpolation(str, Enum):
    """How :meth:`Trajectory.at` fills the time between samples: ``LINEAR`` (positions, columns and
    sigmas linear, slerp; what the metrics compare a dense truth with) or ``MOTION`` (positions on
    the cubic of the samples and their velocities, rotations on the cubic of the angular rates,
    variances linear: the estimate between an estimator's samples, e.g. at a magnetometer's)."""

    LINEAR = "linear"
    MOTION = "motion"


@dataclass
class Trajectory:
    """The shared currency of estimates and truth: the bird's pose over time plus named scalar
    columns (``rope_length``, ``dt_x``, ``tf1_x``, bias columns, ...) and one-sigma columns
    (``std_<column>``). Same column names in truth.csv and estimate.csv."""

    t: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    velocity: np.ndarray | None = None
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    std: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    def at(self, t: np.ndarray, interpolation: Interpolation = Interpolation.LINEAR) -> "Trajectory":
        """The trajectory resampled at times ``t`` (s; clamped to its span): linear in position,
        velocity, columns and std, slerp in rotation; with :attr:`Interpolation.MOTION` cubic in
        position and rotation and linear in variance (never below the smaller neighbour's sigma)."""
        t = np.clip(np.asarray(t, dtype=float), self.t[0], self.t[-1])
        lin = lambda values: np.interp(t, self.t, values)  # noqa: E731
        velocity = None if self.velocity is None else np.column_stack([lin(self.velocity[:, k]) for k in range(3)])
        columns = {name: lin(values) for name, values in self.columns.items()}
        if Interpolation(interpolation) is Interpolation.MOTION:
            return Trajectory(
                t=t, position=hermite_positions(self.t, self.position, self.velocity, t),
                quaternion=hermite_rotations(self.t, self.quaternion, t), velocity=velocity, columns=columns,
                std={name: np.sqrt(lin(values * values)) for name, values in self.std.items()},
            )
        slerp = Slerp(self.t, Rotation.from_quat(wxyz_to_xyzw(self.quaternion)))
        return Trajectory(
            t=t,
            position=np.column_stack([lin(self.position[:, k]) for k in range(3)]),
            quaternion=xyzw_to_wxyz(slerp(t).as_quat()),
            velocity=velocity,
            columns=columns,
            std={name: lin(values) for name, values in self.std.items()},
        )

    def rotations(self) -> np.ndarray:
        return Rotation.from_quat(wxyz_to_xyzw(self.quaternion)).as_matrix()

    def select(self, rows: np.ndarray) -> "Trajectory":
        """The samples at ``rows`` (a boolean mask or indices)."""
        return Trajectory(
            self.t[rows], self.position[rows], self.quaternion[rows], None if self.velocity is None else self.velocity[rows],
            {k: v[rows] for k, v in self.columns.items()}, {k: v[rows] for k, v in self.std.items()},
        )

    @staticmethod
    def concatenate(parts: list["Trajectory"]) -> "Trajectory":
        """Trajectories with the same columns, one after the other."""
        first = parts[0]
        return Trajectory(
            np.concatenate([p.t for p in parts]), np.concatenate([p.position for p in parts]),
            np.concatenate([p.quaternion for p in parts]),
            None if first.velocity is None else np.concatenate([p.velocity for p in parts]),
            {k: np.concatenate([p.columns[k] for p in parts]) for k in first.columns},
            {k: np.concatenate([p.std[k] for p in parts]) for k in first.std},
        )

    def to_frame(self, rows: slice = slice(None)) -> pd.DataFrame:
        """A DataFrame with the file's column names (of the samples ``rows``)."""
        data: dict[str, np.ndarray] = {"t": self.t[rows]}
        data.update(dict(zip(POSITION_COLUMNS, self.position[rows].T)))
        data.update(dict(zip(QUATERNION_COLUMNS, self.quaternion[rows].T)))
        if self.velocity is not None:
            data.update(dict(zip(VELOCITY_COLUMNS, self.velocity[rows].T)))
        data.update({name: values[rows] for name, values in self.columns.items()})
        data.update({f"std_{name}": values[rows] for name, values in self.std.items()})
        return pd.DataFrame(data)

    @staticmethod
    def from_frame(frame: pd.DataFrame) -> "Trajectory":
        """Inverse of :meth:`to_frame` (no validation; use :func:`read_trajectory` for files)."""
        known = {"t", *POSITION_COLUMNS, *QUATERNION_COLUMNS, *VELOCITY_COLUMNS}
        has_velocity = all(c in frame.columns for c in VELOCITY_COLUMNS)
        return Trajectory(
            t=frame["t"].to_numpy(float),
            position=frame[POSITION_COLUMNS].to_numpy(float),
            quaternion=frame[QUATERNION_COLUMNS].to_numpy(float),
            velocity=frame[VELOCITY_COLUMNS].to_numpy(float) if has_velocity else None,
            columns={
                c: frame[c].to_numpy(float) for c in frame.columns if c not in known and not c.startswith("std_")
            },
            std={c[4:]: frame[c].to_numpy(float) for c in frame.columns if c.startswith("std_")},
        )


@dataclass
class Flight:
    """A whole flight directory in memory. Optional parts are None when the files are absent."""

    config: FlightConfig
    master: PoseSeries
    imu: ImuSeries
    ahrs: AttitudeSeries
    frames: FrameIndex | None = None
    conics: ConicSeries | None = None
    truth: Trajectory | None = None
    directory: Path | None = None
    conic_rejects: dict[str, int] = field(default_factory=dict)  # conic rows dropped on reading, per reason

    @property
    def start(self) -> float:
        return float(self.imu.t[0])

    @property
    def end(self) -> float:
        return float(self.imu.t[-1])

    def between(self, t0: float, t1: float, margin: float = 1.0) -> "Flight":
        """The part of the flight from ``t0`` to ``t1`` (s): IMU, frames, conics and truth inside it,
        the UAV's GNSS/INS and the AHRS ``margin`` s beyond both ends (they are interpolated at the
        camera's and IMU's times). The arrays are copies, so the part can outlive the flight."""

        def inside(t: np.ndarray, pad: float = 0.0) -> np.ndarray:
            return (t >= t0 - pad) & (t <= t1 + pad)

        m, a, i = inside(self.master.t, margin), inside(self.ahrs.t, margin), inside(self.imu.t)
        frames = None
        if self.frames is not None:
            f = inside(self.frames.t)
            files = None if self.frames.file is None else [name for name, keep in zip(self.frames.file, f) if keep]
            frames = FrameIndex(self.frames.frame[f], self.frames.t[f], files)
        truth = None if self.truth is None else self.truth.select(inside(self.truth.t))
        return replace(
            self,
            master=PoseSeries(self.master.t[m], self.master.position[m], self.master.quaternion[m], {k: v[m] for k, v in self.master.std.items()}),
            imu=ImuSeries(self.imu.t[i], self.imu.gyro[i], self.imu.accel[i]),
            ahrs=AttitudeSeries(self.ahrs.t[a], self.ahrs.quaternion[a]),
            frames=frames,
            conics=None if self.conics is None else self.conics.select(inside(self.conics.t)),
            truth=truth,
        )
