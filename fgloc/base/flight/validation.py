"""The checks the flight readers apply: CSV tables (columns, finite numbers, increasing time, unit
quaternions, plausible ranges and units, the gyro against the AHRS) and flight.yaml fields. Each
failure is a :class:`FlightFormatError` naming file, row and column."""

from __future__ import annotations

import re
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp

from fgloc.base.errors import FlightFormatError
from fgloc.base.flight.types import IMU_CSV, AttitudeSeries, ImuSeries
from fgloc.base.geometry.so3 import wxyz_to_xyzw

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


# --------------------------------------------------------------------------------------------
# CSV tables


def require_file(path: Path) -> None:
    """A file the flight needs must be there and be a file: a folder of that name says so."""
    path = Path(path)
    if path.is_dir():
        raise FlightFormatError("is a directory, not a file", file=str(path))
    if not path.exists():
        raise FlightFormatError("file is missing", file=str(path))
    if not path.is_file():
        raise FlightFormatError("is not a regular file", file=str(path))


def shown_columns(columns: list[str], limit: int = 12) -> str:
    """A header for a message: all its names when few, else the first ones and the count."""
    names = [name if len(name) <= 24 else name[:21] + "..." for name in columns[:limit]]
    more = f" ... {len(columns)} columns in all" if len(columns) > limit else ""
    return f"{names}{more}"


def read_table(path: Path, required: list[str], optional: list[str] = (), keep_all: bool = False,
               text: tuple[str, ...] = ()) -> pd.DataFrame:
    """A CSV file with its required columns present and at least one row; only the required,
    optional and ``std_*`` columns unless ``keep_all``. The ``text`` columns are read as strings,
    every other column as numbers where all its cells parse (float64 or int64, one compact array:
    a 30-minute truth.csv read as Python strings took ~1 GB) and as strings otherwise, so that
    :func:`numeric_column` can name the first cell that is not a number."""
    require_file(path)
    try:
        header = list(pd.read_csv(path, nrows=0).columns)
        # All columns are read (a usecols selection would let ragged rows through), then selected.
        frame = pd.read_csv(path, dtype={name: str for name in header if name.strip() in text}, keep_default_na=False, na_values=[],
                            low_memory=False)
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
                f"required column is missing (header has {shown_columns([c.strip() for c in header])})", file=str(path), row=0, column=column
            )
    if len(frame) == 0:
        raise FlightFormatError("file has no data rows", file=str(path))
    if keep_all:
        return frame
    return frame[[c for c in frame.columns if c in required or c in optional or c.startswith("std_")]]


def numeric_column(path: Path, frame: pd.DataFrame, column: str, integer: bool = False) -> np.ndarray:
    """A column as float (or int) array; the first non-numeric or non-finite cell is an error."""
    cells = frame[column]
    if pd.api.types.is_numeric_dtype(cells.dtype) and not pd.api.types.is_bool_dtype(cells.dtype):
        values = cells.to_numpy(float)
        raw = None
    else:  # some cell did not parse as a number: find the first one, by its text
        raw = cells.astype(str).str.strip()
        values = pd.to_numeric(raw, errors="coerce").to_numpy(float)
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        shown = str(values[row]) if raw is None else raw.iloc[row]
        raise FlightFormatError(
            f"value {shown!r} is not a finite number", file=str(path), row=row + 1, column=column
        )
    if integer:
        if np.any(values != np.round(values)):
            row = int(np.flatnonzero(values != np.round(values))[0])
            shown = repr(values[row]) if raw is None else repr(raw.iloc[row])
            raise FlightFormatError(f"value {shown} is not an integer", str(path), row + 1, column)
        return values.astype(np.int64)
    return values


def check_time(path: Path, t: np.ndarray, strict: bool = True, column: str = "t") -> None:
    """Times (or another ``column``) increasing, or non-decreasing when not ``strict``."""
    steps = np.diff(t)
    bad = steps <= 0.0 if strict else steps < 0.0
    if bad.any():
        row = int(np.flatnonzero(bad)[0]) + 2
        word = "increasing" if strict else "non-decreasing"
        what = "time" if column == "t" else f"{column!r}"
        raise FlightFormatError(
            f"{what} is not {word} ({float(t[row - 2])!r} in row {row - 1}, then {float(t[row - 1])!r})", str(path), row, column
        )


def check_quaternions(path: Path, q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions of norm near 1, returned normalized."""
    norms = np.linalg.norm(q, axis=1)
    bad = np.abs(norms - 1.0) > _QUATERNION_NORM_TOLERANCE
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FlightFormatError(
            f"quaternion (qw, qx, qy, qz) has norm {norms[row]:.6g}, far from 1", str(path), row + 1, "qw"
        )
    return q / norms[:, None]


def check_range(path: Path, values: np.ndarray, column: str, limit: float, unit: str) -> None:
    """Every ``|value|`` at most ``limit``: beyond it the file is most likely in other units."""
    bad = np.abs(values) > limit
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FlightFormatError(
            f"value {values[row]:.6g} exceeds the plausible {limit:g} {unit} (wrong units?)", str(path), row + 1, column
        )


def numeric_columns(path: Path, frame: pd.DataFrame, names: list[str]) -> np.ndarray:
    """Several columns as one (N, len(names)) float array."""
    return np.column_stack([numeric_column(path, frame, name) for name in names])


def std_columns(path: Path, frame: pd.DataFrame) -> dict[str, np.ndarray]:
    """The ``std_<name>`` columns by ``name``, each non-negative."""
    std = {}
    for column in frame.columns:
        if column.startswith("std_"):
            values = numeric_column(path, frame, column)
            check_nonnegative(path, values, column)
            std[column[4:]] = values
    return std


def check_nonnegative(path: Path, values: np.ndarray, column: str) -> None:
    """Standard deviations are not negative."""
    bad = values < 0.0
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FlightFormatError(f"a standard deviation cannot be negative ({values[row]:.6g})", str(path), row + 1, column)


def check_imu_units(path: Path, gyro: np.ndarray, accel: np.ndarray, gyro_names: list[str], accel_names: list[str]) -> None:
    """Unit sanity of imu.csv on its own: every sample within what a MEMS IMU measures in rad/s and
    m/s^2, and a median specific force near g (a hanging bird's average)."""
    for k in range(3):
        check_range(path, gyro[:, k], gyro_names[k], _GYRO_LIMIT, "rad/s")
        check_range(path, accel[:, k], accel_names[k], _ACCEL_LIMIT, "m/s^2")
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


# --------------------------------------------------------------------------------------------
# flight.yaml fields


def yaml_vector(value: Any, size: int, where: str, file: str) -> np.ndarray:
    """A list of ``size`` finite numbers (no strings or booleans)."""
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


def yaml_field(mapping: dict, key: str, where: str, file: str) -> Any:
    """A required field of a mapping."""
    if not isinstance(mapping, dict):
        raise FlightFormatError(f"expected a mapping with field {key!r}, got {mapping!r}", file=file, column=where or key)
    if key not in mapping:
        raise FlightFormatError("required field is missing", file=file, column=f"{where}.{key}" if where else key)
    return mapping[key]


def yaml_integer(mapping: dict, key: str, where: str, file: str, low: int, high: int) -> int:
    """A required integer in ``[low, high]``."""
    value = yaml_number(mapping, key, where, file, low, high)
    if value != int(value):
        raise FlightFormatError(f"expected an integer, got {mapping[key]!r}", file=file, column=f"{where}.{key}")
    return int(value)


def yaml_number(mapping: dict, key: str, where: str, file: str, low: float, high: float, default: float | None = None) -> float:
    """A number in ``[low, high]``, required unless a ``default`` is given."""
    if default is not None and (not isinstance(mapping, dict) or key not in mapping):
        return default
    value = yaml_field(mapping, key, where, file)
    name = f"{where}.{key}" if where else key
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FlightFormatError(f"expected a number, got {value!r}", file=file, column=name)
    if not (low <= float(value) <= high):
        raise FlightFormatError(f"value {value!r} is outside [{low:g}, {high:g}]", file=file, column=name)
    return float(value)


def noise_record(record: type, data: dict, section: str, file: str, optional: dict[str, tuple[float, float]] | None = None) -> Any:
    """A sensor-noise record from its flight.yaml section: every field required and in [0, 1e4],
    except the ``optional`` ones (name -> range), which take the record's default when absent."""
    optional = optional or {}
    values = yaml_field(data, section, "", file)
    fields_read = {f.name: yaml_number(values, f.name, section, file, 0.0, 1e4) for f in fields(record) if f.name not in optional}
    for name, (low, high) in optional.items():
        fields_read[name] = yaml_number(values, name, section, file, low, high, default=getattr(record, name))
    return record(**fields_read)
