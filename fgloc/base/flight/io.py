"""The flight directory (docs/flight-format.md): dataclasses, load, save and validation.

A flight directory is the one interface between stages::

    flight.yaml   configuration (origin, camera, extrinsics, markers, rope, noise specs, metadata)
    master.csv    UAV GNSS/INS solution (R_GB, p_B)           -> PoseSeries
    imu.csv       bird IMU                                      -> ImuSeries
    ahrs.csv      bird attitude reference (R_GL)                -> AttitudeSeries
    frames.csv    camera frames (+ video.mp4 or images/)        -> FrameIndex
    conics.csv    ring conics in undistorted pixels             -> ConicSeries
    truth.csv     simulated truth, same columns as estimate.csv -> Trajectory
    truth_conics.csv  noise-free conics (simulator), conics.csv format -> ConicSeries
    estimate.csv  output of ``fgloc filter`` / ``fgloc smooth``        -> Trajectory

docs/flight-format.md documents every field, unit, frame and check. Readers validate everything
they read and raise :class:`FlightFormatError` naming file, row and column. Writers are atomic: a
temporary file in the same folder, then ``os.replace``.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field, fields
from enum import Enum
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pandas as pd
import yaml
from scipy.spatial.transform import Rotation, Slerp

from fgloc.base.errors import FlightFormatError, OutputExistsError
from fgloc.base.geometry.camera import PinholeCamera
from fgloc.base.geometry.frames import GeodeticOrigin
from fgloc.base.geometry.so3 import wxyz_to_xyzw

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

# Tolerance on |q| - 1 before a quaternion counts as corrupt rather than rounded.
_QUATERNION_NORM_TOLERANCE = 1e-3
# Unit sanity of the bird IMU. 40 rad/s is above the range of common MEMS gyros (2000 deg/s), so a
# larger sample is almost certainly in deg/s. A hanging bird's accelerometer sees about g on average;
# a median magnitude outside these bounds means g or mg units, or a broken file.
_GYRO_LIMIT = 40.0
_ACCEL_LIMIT = 200.0
_ACCEL_MEDIAN_RANGE = (2.0, 50.0)
# Gyro-vs-AHRS unit check: windows (s) over which both rotations are compared, the least AHRS rotation
# (rad) for a window to count (below it the AHRS noise dominates), and the ratio of integrated gyro
# angle to AHRS angle above which the gyro is taken to be in deg/s (which gives 57.3).
_UNIT_WINDOW = 1.0
_UNIT_MIN_ROTATION = 0.05
_UNIT_MIN_WINDOWS = 3
_UNIT_RATIO_LIMIT = 8.0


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
    """The UAV camera: pinhole model with distortion, frame rate (Hz), rolling-shutter readout time
    (s, first to last row) and the calibrated time offset (s) already applied to frame times
    (``t_common = t_camera + time_offset``)."""

    model: PinholeCamera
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
    """Nominal rope length (m) from the attach point ``p_BA`` (in B, m) to the bird's origin."""

    length: float
    p_BA: np.ndarray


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


def correlated_sample_factor(interval: float, correlation_time: float) -> float:
    """Variance factor ``(1 + rho) / (1 - rho)``, ``rho = exp(-interval / correlation_time)``, for
    fusing samples of a first-order Gauss-Markov error as if they were white.

    The mean of ``N`` samples ``interval`` apart of a stationary Gauss-Markov error of variance
    ``s^2`` has variance ``s^2 (1 + rho) / (N (1 - rho))`` for large ``N``: samples fused as independent
    with their variance multiplied by this factor give an estimator the information the stream really
    carries over long spans (one sample still cannot be trusted beyond ``s``). 1 for white errors
    (``correlation_time`` <= 0) or samples far apart."""
    if correlation_time <= 0.0 or interval <= 0.0:
        return 1.0 if correlation_time <= 0.0 else float("inf")
    rho = math.exp(-interval / correlation_time)
    return (1.0 + rho) / (1.0 - rho)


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
        """Pose at times ``t``: rotations (M, 3, 3) by slerp, positions (M, 3) linearly. Times
        outside the series are clamped to its ends."""
        times = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), self.t[0], self.t[-1])
        slerp = Slerp(self.t, Rotation.from_quat(wxyz_to_xyzw(self.quaternion)))
        position = np.column_stack([np.interp(times, self.t, self.position[:, k]) for k in range(3)])
        return slerp(times).as_matrix(), position


@dataclass
class ImuSeries:
    """Bird IMU samples: angular rate (rad/s) and specific force (m/s^2) in L."""

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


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
        )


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

    def rotations(self) -> np.ndarray:
        return Rotation.from_quat(wxyz_to_xyzw(self.quaternion)).as_matrix()

    def to_frame(self) -> pd.DataFrame:
        """A DataFrame with the file's column names."""
        data: dict[str, np.ndarray] = {"t": self.t}
        data.update(dict(zip(POSITION_COLUMNS, self.position.T)))
        data.update(dict(zip(QUATERNION_COLUMNS, self.quaternion.T)))
        if self.velocity is not None:
            data.update(dict(zip(VELOCITY_COLUMNS, self.velocity.T)))
        data.update(self.columns)
        data.update({f"std_{name}": values for name, values in self.std.items()})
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

    @property
    def start(self) -> float:
        return float(self.imu.t[0])

    @property
    def end(self) -> float:
        return float(self.imu.t[-1])


# --------------------------------------------------------------------------------------------
# Atomic output


def _umask() -> int:
    """The process umask. Linux reports it in /proc; elsewhere reading it means setting it, which is
    restored at once (to a common default in between, in case another thread creates a file)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _publish_mode(path: Path | str, directory: bool = False) -> None:
    """Give a temporary file or folder the permissions a plain ``open``/``mkdir`` would have:
    mkstemp/mkdtemp create them private (0600/0700), which would make outputs unreadable to others."""
    os.chmod(path, (0o777 if directory else 0o666) & ~_umask())


def atomic_write_text(path: Path | str, text: str) -> None:
    """Write text to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "w", newline="") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())  # the rename must not outrun the data after a crash
        _publish_mode(temporary)
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Binary twin of :func:`atomic_write_text`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        _publish_mode(temporary)
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def atomic_write_csv(path: Path | str, frame: pd.DataFrame) -> None:
    """Write a DataFrame as CSV atomically, full float precision."""
    atomic_write_text(path, frame.to_csv(index=False, float_format="%.17g"))


@contextlib.contextmanager
def atomic_directory(path: Path | str, force: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling folder to fill; on success it replaces ``path`` whole.

    Refuses (:class:`OutputExistsError`) a non-empty ``path`` unless ``force``. On any error the
    temporary folder is removed and ``path`` is left exactly as it was.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"{path} exists and is not a folder")
    if path.exists() and any(path.iterdir()) and not force:
        raise OutputExistsError(f"{path} is not empty (use --force to overwrite)")
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        _publish_mode(temporary, directory=True)
        yield temporary
        if path.exists():
            retired = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
            os.replace(path, retired / "old")
            os.replace(temporary, path)
            shutil.rmtree(retired, ignore_errors=True)
        else:
            os.replace(temporary, path)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise


# --------------------------------------------------------------------------------------------
# Validated CSV reading


def _read_csv(path: Path, required: list[str], optional: list[str] = (), keep_all: bool = False) -> pd.DataFrame:
    if not path.is_file():
        raise FlightFormatError("file is missing", file=str(path))
    try:
        frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
        # pandas names the 1-based file line of a ragged row; the header is line 1 = row 0.
        line = re.search(r"line (\d+)", str(error))
        raise FlightFormatError(
            f"not a readable CSV file ({str(error).strip()})", file=str(path), row=int(line.group(1)) - 1 if line else None
        ) from error
    frame.columns = [c.strip() for c in frame.columns]
    for column in required:
        if column not in frame.columns:
            # Row 0 is the header, where the column should have been.
            raise FlightFormatError(
                f"required column is missing (header has {list(frame.columns)})", file=str(path), row=0, column=column
            )
    if len(frame) == 0:
        raise FlightFormatError("file has no data rows", file=str(path))
    if keep_all:
        return frame
    return frame[[c for c in frame.columns if c in required or c in optional or c.startswith("std_")]]


def _numeric(path: Path, frame: pd.DataFrame, column: str, integer: bool = False) -> np.ndarray:
    """A column as float (or int) array; the first non-numeric or non-finite cell is an error."""
    raw = frame[column].str.strip()
    values = pd.to_numeric(raw, errors="coerce").to_numpy(float)
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FlightFormatError(
            f"value {raw.iloc[row]!r} is not a finite number", file=str(path), row=row + 1, column=column
        )
    if integer:
        if np.any(values != np.round(values)):
            row = int(np.flatnonzero(values != np.round(values))[0])
            raise FlightFormatError(f"value {raw.iloc[row]!r} is not an integer", str(path), row + 1, column)
        return values.astype(np.int64)
    return values


def _check_time(path: Path, t: np.ndarray, strict: bool = True, column: str = "t") -> None:
    steps = np.diff(t)
    bad = steps <= 0.0 if strict else steps < 0.0
    if bad.any():
        row = int(np.flatnonzero(bad)[0]) + 2
        word = "increasing" if strict else "non-decreasing"
        what = "time" if column == "t" else f"{column!r}"
        raise FlightFormatError(
            f"{what} is not {word} ({float(t[row - 2])!r} in row {row - 1}, then {float(t[row - 1])!r})", str(path), row, column
        )


def _check_quaternions(path: Path, q: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(q, axis=1)
    bad = np.abs(norms - 1.0) > _QUATERNION_NORM_TOLERANCE
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FlightFormatError(
            f"quaternion (qw, qx, qy, qz) has norm {norms[row]:.6g}, far from 1", str(path), row + 1, "qw"
        )
    return q / norms[:, None]


def _check_range(path: Path, values: np.ndarray, column: str, limit: float, unit: str) -> None:
    bad = np.abs(values) > limit
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FlightFormatError(
            f"value {values[row]:.6g} exceeds the plausible {limit:g} {unit} (wrong units?)", str(path), row + 1, column
        )


def _columns(path: Path, frame: pd.DataFrame, names: list[str]) -> np.ndarray:
    return np.column_stack([_numeric(path, frame, name) for name in names])


def _std_columns(path: Path, frame: pd.DataFrame) -> dict[str, np.ndarray]:
    std = {}
    for column in frame.columns:
        if column.startswith("std_"):
            values = _numeric(path, frame, column)
            _check_nonnegative(path, values, column)
            std[column[4:]] = values
    return std


def _check_nonnegative(path: Path, values: np.ndarray, column: str) -> None:
    bad = values < 0.0
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FlightFormatError(f"a standard deviation cannot be negative ({values[row]:.6g})", str(path), row + 1, column)


def read_master(path: Path) -> PoseSeries:
    """master.csv: the UAV's GNSS/INS solution."""
    frame = _read_csv(path, ["t", *POSITION_COLUMNS, *QUATERNION_COLUMNS])
    t = _numeric(path, frame, "t")
    _check_time(path, t)
    position = _columns(path, frame, POSITION_COLUMNS)
    for k, name in enumerate(POSITION_COLUMNS):
        _check_range(path, position[:, k], name, 1e6, "m")
    quaternion = _check_quaternions(path, _columns(path, frame, QUATERNION_COLUMNS))
    return PoseSeries(t, position, quaternion, _std_columns(path, frame))


def read_imu(path: Path) -> ImuSeries:
    """imu.csv: bird IMU, rad/s and m/s^2."""
    gyro_names, accel_names = ["gx", "gy", "gz"], ["ax", "ay", "az"]
    frame = _read_csv(path, ["t", *gyro_names, *accel_names])
    t = _numeric(path, frame, "t")
    _check_time(path, t)
    gyro = _columns(path, frame, gyro_names)
    accel = _columns(path, frame, accel_names)
    for k in range(3):
        _check_range(path, gyro[:, k], gyro_names[k], _GYRO_LIMIT, "rad/s")
        _check_range(path, accel[:, k], accel_names[k], _ACCEL_LIMIT, "m/s^2")
    magnitude = np.linalg.norm(accel, axis=1)
    median = float(np.median(magnitude))
    low, high = _ACCEL_MEDIAN_RANGE
    if not low <= median <= high:
        # Name the row and axis a user can look at: the sample closest to the median magnitude.
        row = int(np.argmin(np.abs(magnitude - median)))
        axis = int(np.argmax(np.abs(accel[row])))
        raise FlightFormatError(
            f"median specific force {median:.4g} m/s^2 is far from g = 9.81 (expected m/s^2; given in g?)",
            str(path),
            row + 1,
            accel_names[axis],
        )
    return ImuSeries(t, gyro, accel)


def check_gyro_units(imu: ImuSeries, ahrs: AttitudeSeries, imu_path: Path | str = IMU_CSV) -> None:
    """Unit sanity of the gyro against the AHRS: over one-second windows in which the AHRS turns
    noticeably, the integrated gyro rate must turn by about as much. A gyro logged in deg/s turns
    57.3 times too far; :class:`FlightFormatError` then names imu.csv and its largest sample in the
    first offending window. Windows where the AHRS barely moves say nothing and are skipped, so a
    still bird (or a constant AHRS) passes."""
    start, end = max(imu.t[0], ahrs.t[0]), min(imu.t[-1], ahrs.t[-1])
    if len(imu) < 2 or len(ahrs) < 2 or end - start < _UNIT_MIN_WINDOWS * _UNIT_WINDOW:
        return
    edges = np.arange(start, end + 1e-9, _UNIT_WINDOW)
    attitude = Slerp(ahrs.t, Rotation.from_quat(wxyz_to_xyzw(ahrs.quaternion)))(edges)
    ahrs_angle = (attitude[:-1].inv() * attitude[1:]).magnitude()
    # Trapezoidal integral of the body rate; over a short window it is the rotation vector of R_L0L1.
    steps = np.diff(imu.t)[:, None] * 0.5 * (imu.gyro[1:] + imu.gyro[:-1])
    integral = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
    at_edges = np.column_stack([np.interp(edges, imu.t, integral[:, k]) for k in range(3)])
    gyro_angle = np.linalg.norm(np.diff(at_edges, axis=0), axis=1)
    moving = np.flatnonzero(ahrs_angle > _UNIT_MIN_ROTATION)
    if len(moving) < _UNIT_MIN_WINDOWS:
        return
    ratios = gyro_angle[moving] / ahrs_angle[moving]
    ratio = float(np.median(ratios))
    if ratio > _UNIT_RATIO_LIMIT:
        window = moving[int(np.flatnonzero(ratios > _UNIT_RATIO_LIMIT)[0])]
        inside = np.flatnonzero((imu.t >= edges[window]) & (imu.t <= edges[window + 1]))
        row, axis = np.unravel_index(int(np.argmax(np.abs(imu.gyro[inside]))), (len(inside), 3))
        raise FlightFormatError(
            f"the gyro turns {ratio:.3g} times as far as ahrs.csv (median over {len(moving)} "
            f"{_UNIT_WINDOW:g}-s windows; deg/s would give 57.3): expected rad/s, given in deg/s?",
            str(imu_path),
            int(inside[row]) + 1,
            ["gx", "gy", "gz"][int(axis)],
        )


def read_ahrs(path: Path) -> AttitudeSeries:
    """ahrs.csv: bird attitude reference."""
    frame = _read_csv(path, ["t", *QUATERNION_COLUMNS])
    t = _numeric(path, frame, "t")
    _check_time(path, t)
    return AttitudeSeries(t, _check_quaternions(path, _columns(path, frame, QUATERNION_COLUMNS)))


def read_frames(path: Path) -> FrameIndex:
    """frames.csv: frame index and time, optional image file names."""
    frame = _read_csv(path, ["frame", "t"], ["file"])
    t = _numeric(path, frame, "t")
    _check_time(path, t)
    index = _numeric(path, frame, "frame", integer=True)
    _check_time(path, index.astype(float), column="frame")
    files = frame["file"].str.strip().tolist() if "file" in frame.columns else None
    return FrameIndex(index, t, files)


def read_conics(
    path: Path, marker_ids: tuple[int, ...] | None = None, frame_ids: np.ndarray | None = None
) -> ConicSeries:
    """conics.csv (or truth_conics.csv): ring conics; marker ids are checked against flight.yaml and
    frame numbers against frames.csv when given."""
    frame = _read_csv(path, ["t", "frame", "marker", "ring", *CONIC_COLUMNS, "score"], ["source"])
    t = _numeric(path, frame, "t")
    _check_time(path, t, strict=False)
    frames = _numeric(path, frame, "frame", integer=True)
    if frame_ids is not None:
        unknown = ~np.isin(frames, frame_ids)
        if unknown.any():
            row = int(np.flatnonzero(unknown)[0])
            raise FlightFormatError(f"frame {frames[row]} is not in frames.csv", str(path), row + 1, "frame")
    marker = _numeric(path, frame, "marker", integer=True)
    if marker_ids is not None:
        unknown = ~np.isin(marker, marker_ids)
        if unknown.any():
            row = int(np.flatnonzero(unknown)[0])
            raise FlightFormatError(
                f"marker id {marker[row]} is not in flight.yaml (known: {list(marker_ids)})", str(path), row + 1, "marker"
            )
    ring = frame["ring"].str.strip().to_numpy(dtype=object)
    valid_rings = {r.value for r in Ring}
    bad = ~np.isin(ring, list(valid_rings))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FlightFormatError(f"ring {ring[row]!r} is not one of {sorted(valid_rings)}", str(path), row + 1, "ring")
    source = frame["source"].to_numpy(dtype=object) if "source" in frame.columns else None
    coefficients = _columns(path, frame, CONIC_COLUMNS)
    zero = ~np.any(coefficients != 0.0, axis=1)
    if zero.any():
        row = int(np.flatnonzero(zero)[0])
        raise FlightFormatError("conic coefficients are all zero (no conic)", str(path), row + 1, "a")
    return ConicSeries(
        t,
        frames,
        marker,
        ring.astype(str),
        coefficients,
        _numeric(path, frame, "score"),
        source,
    )


def read_trajectory(path: Path) -> Trajectory:
    """truth.csv or estimate.csv."""
    frame = _read_csv(path, ["t", *POSITION_COLUMNS, *QUATERNION_COLUMNS], keep_all=True)
    numeric = pd.DataFrame({c: _numeric(path, frame, c) for c in frame.columns})
    for column in numeric.columns:
        if column.startswith("std_"):
            _check_nonnegative(path, numeric[column].to_numpy(), column)
    _check_time(path, numeric["t"].to_numpy())
    trajectory = Trajectory.from_frame(numeric)
    trajectory.quaternion = _check_quaternions(path, trajectory.quaternion)
    return trajectory


def write_trajectory(path: Path | str, trajectory: Trajectory) -> None:
    """Write truth.csv / estimate.csv atomically."""
    atomic_write_csv(path, trajectory.to_frame())


def _pose_frame(series: PoseSeries) -> pd.DataFrame:
    data = {"t": series.t}
    data.update(dict(zip(POSITION_COLUMNS, series.position.T)))
    data.update(dict(zip(QUATERNION_COLUMNS, series.quaternion.T)))
    data.update({f"std_{k}": v for k, v in series.std.items()})
    return pd.DataFrame(data)


def conics_frame(conics: ConicSeries) -> pd.DataFrame:
    """The conics.csv table of a ConicSeries."""
    data: dict[str, Any] = {"t": conics.t, "frame": conics.frame, "marker": conics.marker, "ring": conics.ring}
    data.update(dict(zip(CONIC_COLUMNS, conics.coefficients.T)))
    data["score"] = conics.score
    if conics.source is not None:
        data["source"] = conics.source
    return pd.DataFrame(data)


# --------------------------------------------------------------------------------------------
# flight.yaml


def _vector(value: Any, size: int, where: str, file: str) -> np.ndarray:
    try:
        # Strings and booleans would convert silently ("1" -> 1.0); YAML lists of numbers only.
        if isinstance(value, (str, bytes, bool)) or value is None:
            raise TypeError
        array = np.asarray(value, dtype=float)
        if any(isinstance(v, (str, bool)) for v in np.asarray(value, dtype=object).reshape(-1)):
            raise TypeError
    except (TypeError, ValueError):
        array = None
    if array is None or array.size != size or not np.all(np.isfinite(array)):
        raise FlightFormatError(f"expected {size} finite numbers, got {value!r}", file=file, column=where)
    return array.reshape(-1) if size in (3, 5) else array


def _field(mapping: dict, key: str, where: str, file: str) -> Any:
    if not isinstance(mapping, dict):
        raise FlightFormatError(f"expected a mapping with field {key!r}, got {mapping!r}", file=file, column=where or key)
    if key not in mapping:
        raise FlightFormatError("required field is missing", file=file, column=f"{where}.{key}" if where else key)
    return mapping[key]


def _integer(mapping: dict, key: str, where: str, file: str, low: int, high: int) -> int:
    value = _number(mapping, key, where, file, low, high)
    if value != int(value):
        raise FlightFormatError(f"expected an integer, got {mapping[key]!r}", file=file, column=f"{where}.{key}")
    return int(value)


def _number(mapping: dict, key: str, where: str, file: str, low: float, high: float, default: float | None = None) -> float:
    if default is not None and (not isinstance(mapping, dict) or key not in mapping):
        return default
    value = _field(mapping, key, where, file)
    name = f"{where}.{key}" if where else key
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FlightFormatError(f"expected a number, got {value!r}", file=file, column=name)
    if not (low <= float(value) <= high):
        raise FlightFormatError(f"value {value!r} is outside [{low:g}, {high:g}]", file=file, column=name)
    return float(value)


def config_to_dict(config: FlightConfig) -> dict[str, Any]:
    """flight.yaml content of a configuration (plain lists and floats)."""
    camera = config.camera
    return {
        "schema_version": config.schema_version,
        "metadata": dict(config.metadata),
        "origin": {"lat": config.origin.latitude, "lon": config.origin.longitude, "h": config.origin.height},
        "camera": {
            "K": np.asarray(camera.model.K).tolist(),
            "distortion": np.asarray(camera.model.distortion).tolist(),
            "width": int(camera.model.width),
            "height": int(camera.model.height),
            "fps": float(camera.fps),
            "readout": float(camera.readout),
            "time_offset": float(camera.time_offset),
        },
        "extrinsics": {"R_BC": np.asarray(config.extrinsics.R_BC).tolist(), "p_BC": np.asarray(config.extrinsics.p_BC).tolist()},
        "markers": [
            {"id": int(m.id), "outer_d": float(m.outer_diameter), "inner_d": float(m.inner_diameter), "t_LF": np.asarray(m.t_LF).tolist()}
            for m in config.markers
        ],
        "rope": {"length": float(config.rope.length), "p_BA": np.asarray(config.rope.p_BA).tolist()},
        "imu": {f.name: float(getattr(config.imu, f.name)) for f in fields(config.imu)},
        "ahrs": {f.name: float(getattr(config.ahrs, f.name)) for f in fields(config.ahrs)},
        "gnss": {f.name: float(getattr(config.gnss, f.name)) for f in fields(config.gnss)},
    }


def _noise_record(record: type, data: dict, section: str, file: str, optional: dict[str, tuple[float, float]] | None = None) -> Any:
    """A sensor-noise record from its flight.yaml section: every field required and in [0, 1e4],
    except the ``optional`` ones (name -> range), which take the record's default when absent."""
    optional = optional or {}
    values = _field(data, section, "", file)
    fields_read = {f.name: _number(values, f.name, section, file, 0.0, 1e4) for f in fields(record) if f.name not in optional}
    for name, (low, high) in optional.items():
        fields_read[name] = _number(values, name, section, file, low, high, default=getattr(record, name))
    return record(**fields_read)


def config_from_dict(data: Any, file: str = FLIGHT_YAML) -> FlightConfig:
    """Validate and convert parsed flight.yaml content."""
    if not isinstance(data, dict):
        raise FlightFormatError("top level must be a mapping", file=file)
    version = _field(data, "schema_version", "", file)
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise FlightFormatError(f"schema_version {version!r} is not supported (expected {SCHEMA_VERSION})", file=file, column="schema_version")
    origin_data = _field(data, "origin", "", file)
    origin = GeodeticOrigin(
        _number(origin_data, "lat", "origin", file, -90, 90),
        _number(origin_data, "lon", "origin", file, -180, 360),
        _number(origin_data, "h", "origin", file, -1e4, 1e5),
    )
    cam = _field(data, "camera", "", file)
    K = _vector(_field(cam, "K", "camera", file), 9, "camera.K", file).reshape(3, 3)
    if K[0, 0] <= 0.0 or K[1, 1] <= 0.0 or np.any(K[1:, 0] != 0.0) or K[2, 1] != 0.0 or K[2, 2] != 1.0:
        raise FlightFormatError(
            "K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 (pixels)", file=file, column="camera.K"
        )
    distortion = _vector(cam.get("distortion", [0, 0, 0, 0, 0]), 5, "camera.distortion", file)
    width = _integer(cam, "width", "camera", file, 16, 100000)
    height = _integer(cam, "height", "camera", file, 16, 100000)
    camera = CameraConfig(
        PinholeCamera(K, distortion, width, height),
        fps=_number(cam, "fps", "camera", file, 0.1, 10000),
        readout=_number(cam, "readout", "camera", file, 0.0, 1.0, default=0.0),
        time_offset=_number(cam, "time_offset", "camera", file, -100.0, 100.0, default=0.0),
    )
    ext = _field(data, "extrinsics", "", file)
    R_BC = _vector(_field(ext, "R_BC", "extrinsics", file), 9, "extrinsics.R_BC", file).reshape(3, 3)
    if np.abs(R_BC @ R_BC.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R_BC) < 0:
        raise FlightFormatError("R_BC is not a rotation matrix", file=file, column="extrinsics.R_BC")
    extrinsics = Extrinsics(R_BC, _vector(_field(ext, "p_BC", "extrinsics", file), 3, "extrinsics.p_BC", file))
    marker_list = _field(data, "markers", "", file)
    if not isinstance(marker_list, list) or not marker_list:
        raise FlightFormatError("markers must be a non-empty list", file=file, column="markers")
    markers = []
    for k, item in enumerate(marker_list):
        where = f"markers[{k}]"
        marker_id = _field(item, "id", where, file)
        if isinstance(marker_id, bool) or not isinstance(marker_id, int):
            raise FlightFormatError(f"id must be an integer, got {marker_id!r}", file=file, column=f"{where}.id")
        outer = _number(item, "outer_d", where, file, 0.005, 5.0)
        inner = _number(item, "inner_d", where, file, 0.0, 5.0)
        if inner >= outer:
            raise FlightFormatError(f"inner_d {inner} must be below outer_d {outer}", file=file, column=f"{where}.inner_d")
        markers.append(Marker(marker_id, outer, inner, _vector(_field(item, "t_LF", where, file), 3, f"{where}.t_LF", file)))
    if len({m.id for m in markers}) != len(markers):
        raise FlightFormatError("marker ids are not unique", file=file, column="markers")
    rope_data = _field(data, "rope", "", file)
    rope = Rope(_number(rope_data, "length", "rope", file, 0.1, 200.0), _vector(_field(rope_data, "p_BA", "rope", file), 3, "rope.p_BA", file))
    imu = _noise_record(ImuNoise, data, "imu", file)
    ahrs = _noise_record(AttitudeNoise, data, "ahrs", file, {"tilt_correlation_time": (0.0, 1e6), "heading_correlation_time": (0.0, 1e6)})
    gnss = _noise_record(GnssNoise, data, "gnss", file, {"position_correlation_time": (0.01, 1e6)})
    metadata = data.get("metadata") or {}
    if not isinstance(metadata, dict):
        raise FlightFormatError(f"metadata must be a mapping, got {metadata!r}", file=file, column="metadata")
    return FlightConfig(origin, camera, extrinsics, tuple(markers), rope, imu, ahrs, gnss, dict(metadata), version)


def read_config(path: Path) -> FlightConfig:
    """flight.yaml of a flight directory."""
    if not path.is_file():
        raise FlightFormatError("file is missing", file=str(path))
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise FlightFormatError(f"not valid YAML ({error})", file=str(path)) from error
    return config_from_dict(data, str(path))


# --------------------------------------------------------------------------------------------
# Whole directories


def load_flight(directory: Path | str, conics_file: str = CONICS_CSV) -> Flight:
    """Read and validate a flight directory. Optional files (frames, conics, truth) may be absent."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FlightFormatError("flight directory does not exist", file=str(directory))
    config = read_config(directory / FLIGHT_YAML)
    optional = lambda name: directory / name if (directory / name).is_file() else None  # noqa: E731
    frames_path, conics_path, truth_path = optional(FRAMES_CSV), optional(conics_file), optional(TRUTH_CSV)
    master = read_master(directory / MASTER_CSV)
    imu = read_imu(directory / IMU_CSV)
    ahrs = read_ahrs(directory / AHRS_CSV)
    check_gyro_units(imu, ahrs, directory / IMU_CSV)
    frames = read_frames(frames_path) if frames_path else None
    return Flight(
        config=config,
        master=master,
        imu=imu,
        ahrs=ahrs,
        frames=frames,
        conics=read_conics(conics_path, config.marker_ids, None if frames is None else frames.frame)
        if conics_path
        else None,
        truth=read_trajectory(truth_path) if truth_path else None,
        directory=directory,
    )


def write_flight_files(flight: Flight, directory: Path | str) -> None:
    """Write every part of a flight into an existing folder, each file atomically."""
    directory = Path(directory)
    atomic_write_text(directory / FLIGHT_YAML, yaml.safe_dump(config_to_dict(flight.config), sort_keys=False))
    atomic_write_csv(directory / MASTER_CSV, _pose_frame(flight.master))
    imu = flight.imu
    atomic_write_csv(
        directory / IMU_CSV,
        pd.DataFrame({"t": imu.t, **dict(zip(["gx", "gy", "gz"], imu.gyro.T)), **dict(zip(["ax", "ay", "az"], imu.accel.T))}),
    )
    atomic_write_csv(directory / AHRS_CSV, pd.DataFrame({"t": flight.ahrs.t, **dict(zip(QUATERNION_COLUMNS, flight.ahrs.quaternion.T))}))
    if flight.frames is not None:
        data: dict[str, Any] = {"frame": flight.frames.frame, "t": flight.frames.t}
        if flight.frames.file is not None:
            data["file"] = flight.frames.file
        atomic_write_csv(directory / FRAMES_CSV, pd.DataFrame(data))
    if flight.conics is not None:
        atomic_write_csv(directory / CONICS_CSV, conics_frame(flight.conics))
    if flight.truth is not None:
        write_trajectory(directory / TRUTH_CSV, flight.truth)


def save_flight(flight: Flight, directory: Path | str, force: bool = False) -> Path:
    """Write a whole flight directory atomically (see :func:`atomic_directory`)."""
    with atomic_directory(directory, force=force) as temporary:
        write_flight_files(flight, temporary)
    return Path(directory)
