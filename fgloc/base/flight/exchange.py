"""Trajectory files for other tools: TUM and KITTI (evo), CSV, geodetic CSV, GeoJSON and KML; the
TUM reader and the times file of ``--at``.

* **TUM** ``t x y z qx qy qz qw``, space separated, one pose per line, ``#`` comments: the bird's
  ENU position in G and ``R_GL`` (evo's ``tum`` format; its quaternion is scalar last).
* **KITTI** the 3x4 matrix ``[R_GL | p_L]`` row by row, 12 numbers a line, no time (evo's ``kitti``).
* **CSV** the flight format's trajectory columns ``t,east,north,up,qw,qx,qy,qz`` with ``std_<col>``
  and, for resampled values, ``status`` (:class:`~fgloc.base.flight.survey.SampleStatus`).
* **Geodetic CSV** ``t,latitude,longitude,height`` (WGS-84 degrees, ellipsoidal height in m, from
  flight.yaml's origin), the attitude, the ENU sigmas in metres, ``status``.
* **GeoJSON** (RFC 7946: longitude, latitude, ellipsoidal height) a LineString of the path and
  Points every ``point_interval`` s carrying their time and sigmas.
* **KML** the same path and points for Google Earth. KML's ``absolute`` altitude is above the geoid,
  not the ellipsoid; the file says so, and the geodetic CSV is the one to survey with.

Values that do not exist (samples outside the estimate) are written empty in the CSVs and left out
of the path. Every writer returns text; the caller writes it atomically.
"""

from __future__ import annotations

import io
import json
from enum import Enum
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from fgloc.base.errors import FlightFormatError
from fgloc.base.flight.survey import ROTATION_STD_COLUMNS, SurveySamples
from fgloc.base.flight.types import POSITION_COLUMNS, QUATERNION_COLUMNS, Trajectory
from fgloc.base.flight.validation import check_time, numeric_column, read_table
from fgloc.base.geometry import so3
from fgloc.base.geometry.frames import GeodeticOrigin, enu_to_geodetic

TUM_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
TIMES_COLUMN = "t"
FLOAT_FORMAT = "%.12g"  # 12 significant digits: 1e-9 m at a kilometre, 1e-9 s over 1000 s (table_text)


class ExportFormat(str, Enum):
    """The formats of ``fgloc export``."""

    TUM = "tum"
    KITTI = "kitti"
    CSV = "csv"
    GEODETIC = "geodetic"
    GEOJSON = "geojson"
    KML = "kml"

    @property
    def needs_origin(self) -> bool:
        """Whether the format is geodetic (needs flight.yaml's origin)."""
        return self in (ExportFormat.GEODETIC, ExportFormat.GEOJSON, ExportFormat.KML)


def table_text(columns: dict[str, np.ndarray]) -> str:
    """CSV text of named columns: numbers with :data:`FLOAT_FORMAT` (NaN as an empty cell), text as
    it is. Formatted column by column with ``str.format``, which measured faster than pandas'
    ``to_csv`` and numpy's ``savetxt`` on a magnetometer log's rows."""
    number = "{:.12g}".format
    cells = []
    for values in columns.values():
        values = np.asarray(values)
        if values.dtype.kind in "fiu":
            text = list(map(number, values.astype(float).tolist()))
            if values.dtype.kind == "f" and np.isnan(values).any():
                for row in np.flatnonzero(np.isnan(values)):
                    text[row] = ""
            cells.append(text)
        else:
            cells.append([str(v) for v in values.tolist()])
    lines = [",".join(columns)] + list(map(",".join, zip(*cells)))
    return "\n".join(lines) + "\n"


def _finite_rows(trajectory: Trajectory) -> np.ndarray:
    return np.all(np.isfinite(trajectory.position), axis=1) & np.all(np.isfinite(trajectory.quaternion), axis=1)


def tum_text(trajectory: Trajectory) -> str:
    """The TUM file of a trajectory (rows without a value are left out: TUM has no empty cells)."""
    keep = _finite_rows(trajectory)
    q = trajectory.quaternion[keep]
    table = np.column_stack([trajectory.t[keep], trajectory.position[keep], so3.wxyz_to_xyzw(q)])
    buffer = io.StringIO()
    buffer.write("# " + " ".join(TUM_COLUMNS) + "  (bird position in local ENU (m), R_GL, written by fgloc)\n")
    np.savetxt(buffer, table, fmt="%.17g", delimiter=" ")
    return buffer.getvalue()


def kitti_text(trajectory: Trajectory) -> str:
    """The KITTI poses file: ``[R_GL | p_L]`` row-major, 12 numbers a line, rows in time order."""
    keep = _finite_rows(trajectory)
    R = so3.quaternion_to_matrix(trajectory.quaternion[keep])
    poses = np.concatenate([R, trajectory.position[keep][:, :, None]], axis=2).reshape(-1, 12)
    buffer = io.StringIO()
    np.savetxt(buffer, poses, fmt="%.17g", delimiter=" ")
    return buffer.getvalue()


POSE_STD = (*POSITION_COLUMNS, *ROTATION_STD_COLUMNS)  # the sigmas an exported pose carries


def _table(samples: SurveySamples | Trajectory) -> tuple[Trajectory, np.ndarray | None]:
    """The trajectory (with only the pose's sigmas) and the status column, if any."""
    trajectory, status = (samples.trajectory, samples.status) if isinstance(samples, SurveySamples) else (samples, None)
    std = {name: trajectory.std[name] for name in POSE_STD if name in trajectory.std}
    return Trajectory(trajectory.t, trajectory.position, trajectory.quaternion, std=std), status


def csv_text(samples: SurveySamples | Trajectory) -> str:
    """The trajectory columns ``t,east,north,up,qw,qx,qy,qz``, the pose's ``std_<col>`` (east,
    north, up; roll, pitch, yaw where the estimate has them) and ``status``."""
    trajectory, status = _table(samples)
    return table_text(_pose_columns(trajectory, status, dict(zip(POSITION_COLUMNS, trajectory.position.T))))


def _pose_columns(trajectory: Trajectory, status: np.ndarray | None, position: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``t``, the position columns given, the quaternion, the sigmas and the status."""
    data: dict[str, np.ndarray] = {"t": trajectory.t, **position}
    data.update(dict(zip(QUATERNION_COLUMNS, trajectory.quaternion.T)))
    data.update({f"std_{name}": values for name, values in trajectory.std.items()})
    if status is not None:
        data["status"] = status
    return data


def _geodetic(trajectory: Trajectory, origin: GeodeticOrigin) -> np.ndarray:
    return enu_to_geodetic(trajectory.position, origin)


def geodetic_text(samples: SurveySamples | Trajectory, origin: GeodeticOrigin) -> str:
    """``t,latitude,longitude,height`` (deg, deg, m ellipsoidal), ``qw..qz`` (R_GL in the ENU frame
    at the origin), ``std_east/north/up`` (m) and the other sigmas, ``status``."""
    trajectory, status = _table(samples)
    geodetic = _geodetic(trajectory, origin)
    fixed = lambda values, digits: ["" if not np.isfinite(v) else f"{v:.{digits}f}" for v in values.tolist()]  # noqa: E731
    position = {"latitude": np.array(fixed(geodetic[:, 0], 10)), "longitude": np.array(fixed(geodetic[:, 1], 10)),
                "height": np.array(fixed(geodetic[:, 2], 4))}
    return table_text(_pose_columns(trajectory, status, position))


def _points(trajectory: Trajectory, point_interval: float) -> np.ndarray:
    """Indices of the rows with a value, at least ``point_interval`` s apart."""
    rows = np.flatnonzero(_finite_rows(trajectory))
    if point_interval <= 0.0 or len(rows) == 0:
        return rows
    kept, last = [], -np.inf
    for row in rows:
        if trajectory.t[row] - last >= point_interval - 1e-9:
            kept.append(row)
            last = trajectory.t[row]
    return np.asarray(kept, dtype=int)


def _point_properties(trajectory: Trajectory, status: np.ndarray | None, row: int) -> dict:
    properties: dict = {"t": float(trajectory.t[row])}
    for name, values in trajectory.std.items():
        if np.isfinite(values[row]):
            properties[f"std_{name}"] = float(values[row])
    if all(f"std_{a}" in properties for a in ("east", "north")):
        properties["std_horizontal"] = float(np.hypot(properties["std_east"], properties["std_north"]))
    if status is not None:
        properties["status"] = str(status[row])
    return properties


def geojson_text(samples: SurveySamples | Trajectory, origin: GeodeticOrigin, name: str, point_interval: float = 1.0) -> str:
    """A GeoJSON FeatureCollection: the path as a LineString (every row with a value) and Points
    every ``point_interval`` s with ``t``, ``std_*`` (m), ``std_horizontal`` and ``status``."""
    trajectory, status = _table(samples)
    geodetic = _geodetic(trajectory, origin)
    rows = np.flatnonzero(_finite_rows(trajectory))
    line = [[round(float(g[1]), 10), round(float(g[0]), 10), round(float(g[2]), 4)] for g in geodetic[rows]]
    features = [{
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": line},
        "properties": {"name": name, "start": float(trajectory.t[rows[0]]) if len(rows) else None,
                       "end": float(trajectory.t[rows[-1]]) if len(rows) else None,
                       "height": "ellipsoidal (WGS-84), m", "frame_origin": [origin.latitude, origin.longitude, origin.height]},
    }]
    for row in _points(trajectory, point_interval):
        g = geodetic[row]
        features.append({
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [round(float(g[1]), 10), round(float(g[0]), 10), round(float(g[2]), 4)]},
            "properties": _point_properties(trajectory, status, row),
        })
    return json.dumps({"type": "FeatureCollection", "features": features}) + "\n"


def kml_text(samples: SurveySamples | Trajectory, origin: GeodeticOrigin, name: str, point_interval: float = 1.0) -> str:
    """A KML document: the path as a LineString and a Placemark every ``point_interval`` s with its
    time and sigmas as ExtendedData (see the module docstring about KML altitudes)."""
    trajectory, status = _table(samples)
    geodetic = _geodetic(trajectory, origin)
    rows = np.flatnonzero(_finite_rows(trajectory))
    coordinates = " ".join(f"{g[1]:.10f},{g[0]:.10f},{g[2]:.4f}" for g in geodetic[rows])
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<kml xmlns="http://www.opengis.net/kml/2.2"><Document>',
        f"<name>{escape(name)}</name>",
        "<description>Bird path from fgloc. Altitudes are WGS-84 ellipsoidal heights; KML reads 'absolute' as above the "
        "geoid, so the path may show offset vertically by the geoid undulation. Sigmas are one-sigma in metres (ENU).</description>",
        '<Style id="path"><LineStyle><color>ff0000ff</color><width>2</width></LineStyle></Style>',
        f"<Placemark><name>{escape(name)} path</name><styleUrl>#path</styleUrl><LineString><altitudeMode>absolute</altitudeMode>"
        f"<coordinates>{coordinates}</coordinates></LineString></Placemark>",
        "<Folder><name>samples with sigma</name>",
    ]
    for row in _points(trajectory, point_interval):
        g = geodetic[row]
        properties = _point_properties(trajectory, status, row)
        data = "".join(f'<Data name="{escape(k)}"><value>{escape(str(v))}</value></Data>' for k, v in properties.items())
        parts.append(
            f"<Placemark><name>t={trajectory.t[row]:.2f} s</name><ExtendedData>{data}</ExtendedData>"
            f"<Point><altitudeMode>absolute</altitudeMode><coordinates>{g[1]:.10f},{g[0]:.10f},{g[2]:.4f}</coordinates></Point></Placemark>"
        )
    parts += ["</Folder>", "</Document></kml>"]
    return "\n".join(parts) + "\n"


# --------------------------------------------------------------------------------------------
# Readers


def read_times(path: Path | str) -> np.ndarray:
    """The ``t`` column (s, finite; any order) of a CSV file of sample times (e.g. a magnetometer
    log). Raises :class:`FlightFormatError` naming the file, row and column."""
    path = Path(path)
    frame = read_table(path, [TIMES_COLUMN])
    return numeric_column(path, frame, TIMES_COLUMN)


def read_tum(path: Path | str) -> Trajectory:
    """A TUM trajectory file (``t x y z qx qy qz qw``, ``#`` comments) as a Trajectory with the
    quaternions normalized. Raises :class:`FlightFormatError` naming the line (as ``row``, 1-based
    over the whole file) and the field of the first bad value, or a non-increasing time."""
    path = Path(path)
    if not path.is_file():
        raise FlightFormatError("file is missing", file=str(path))
    rows, lines = [], []
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = text.replace(",", " ").split()
        if len(fields) != len(TUM_COLUMNS):
            raise FlightFormatError(f"{len(fields)} fields, a TUM line has {len(TUM_COLUMNS)} ({' '.join(TUM_COLUMNS)})", file=str(path), row=number)
        try:
            values = [float(f) for f in fields]
        except ValueError:
            bad = next(k for k, f in enumerate(fields) if not _is_float(f))
            raise FlightFormatError(f"value {fields[bad]!r} is not a number", file=str(path), row=number, column=TUM_COLUMNS[bad]) from None
        if not np.all(np.isfinite(values)):
            bad = int(np.flatnonzero(~np.isfinite(values))[0])
            raise FlightFormatError(f"value {fields[bad]!r} is not finite", file=str(path), row=number, column=TUM_COLUMNS[bad])
        rows.append(values)
        lines.append(number)
    if not rows:
        raise FlightFormatError("no poses in the file", file=str(path))
    table = np.asarray(rows)
    steps = np.diff(table[:, 0])
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise FlightFormatError(f"time {table[k, 0]!r} does not increase", file=str(path), row=lines[k], column="t")
    norms = np.linalg.norm(table[:, 4:8], axis=1)
    if np.any(norms < 0.5) or np.any(norms > 1.5):
        k = int(np.flatnonzero((norms < 0.5) | (norms > 1.5))[0])
        raise FlightFormatError(f"quaternion norm {norms[k]:.3f} is not 1", file=str(path), row=lines[k], column="qx..qw")
    quaternion = so3.xyzw_to_wxyz(table[:, 4:8] / norms[:, None])
    check_time(path, table[:, 0])
    return Trajectory(t=table[:, 0].copy(), position=table[:, 1:4].copy(), quaternion=quaternion)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
