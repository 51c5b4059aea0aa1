"""``fgloc import``: raw sources to a flight directory, as an import spec says (spec.py).

Every series is put on GPS time (timebase.py), the flight's zero subtracted, sorted, and repeated
stamps dropped (counted); positions go to ENU about the origin with pymap3d, attitudes and IMU
vectors to ENU and the RFU body axes (conventions.py). The result is written atomically and read
back with the flight format's own readers (:func:`fgloc.base.flight.load_flight`) before it is
published, so an import that fgloc could not use leaves nothing behind. The values are checked
against their stated units on the way (an accelerometer in g declared as m/s^2, radians declared
as degrees), naming the source file, row and column.
"""

from __future__ import annotations

import dataclasses
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation, Slerp

from fgloc.base.atomic import OutputKind, atomic_directory, atomic_write_bytes
from fgloc.base.errors import FlightFormatError, SourceDataError
from fgloc.base.flight import (
    AHRS_CSV,
    FRAMES_CSV,
    IMU_CSV,
    MASTER_CSV,
    AttitudeSeries,
    Flight,
    FrameIndex,
    ImuSeries,
    PoseSeries,
    camera_from_dict,
    config_from_dict,
    config_to_dict,
    load_flight,
    read_config,
    write_flight_files,
)
from fgloc.base.flight.validation import check_imu_units
from fgloc.base.geometry.frames import GeodeticOrigin, geodetic_to_enu
from fgloc.importers import conventions as cv
from fgloc.importers.sources import Table, read_source
from fgloc.importers.spec import (
    AttitudeKind,
    AttitudeSpec,
    ImportSpec,
    PositionKind,
    Rows,
    SourceFormat,
    TimeSpec,
    load_spec,
)
from fgloc.importers.timebase import TimeBase, gps_from_unix, gps_from_week, unix_from_iso

VIDEO_FILE = "video.mp4"
IMAGES_DIR = "images"
_EULER_LIMIT = 2.0 * np.pi + 1e-6  # rad: an Euler angle beyond one turn was not in radians


@dataclass(frozen=True)
class ConvertedFile:
    """One file the import wrote: rows, time span (flight s), rows dropped and what was converted."""

    name: str
    source: str
    rows: int
    start: float
    end: float
    duplicates: int
    conversions: str


@dataclass(frozen=True)
class ImportReport:
    directory: Path
    origin: GeodeticOrigin
    time_zero_gps: float
    files: tuple[ConvertedFile, ...]


class _Tables:
    """Each (source, topic) read once."""

    def __init__(self, spec: ImportSpec):
        self.spec, self.cache = spec, {}

    def get(self, rows: Rows) -> Table:
        key = (rows.source, rows.topic)
        if key not in self.cache:
            self.cache[key] = read_source(self.spec.sources[rows.source], rows.topic)
        return self.cache[key]

    def describe(self, rows: Rows) -> str:
        source = self.spec.sources[rows.source]
        name = ", ".join(p.name for p in source.files)
        return f"{source.format.value} {name}" + (f" {rows.topic}" if rows.topic else "")


def gps_times(table: Table, time: TimeSpec, time_zero: float) -> np.ndarray:
    """Flight seconds (GPS time minus ``time_zero``) of every row of ``table``."""
    scale = cv.UNITS[cv.Quantity.TIME][time.units]
    if time.base is TimeBase.UTC:
        try:
            values = unix_from_iso(table.raw(time.column))
        except (ValueError, TypeError) as error:
            raise SourceDataError(f"is not an ISO 8601 date-time ({error})", str(table.file), None, table.where(time.column)) from error
    else:
        values = table.numeric(time.column) * scale
    offset = time.offset
    if time.offset_from_gps:
        if table.boot_unix is None:
            raise SourceDataError("offset 'gps' needs a GPS receiver topic (vehicle_gps_position or sensor_gps) with time_utc_usec", str(table.file))
        offset = gps_from_unix(table.boot_unix, time.leap_seconds)
    if time.base is TimeBase.GPS_WEEK_SECONDS:
        if np.any((values < 0.0) | (values > 604800.0 + 1.0)):
            row = int(np.flatnonzero((values < 0.0) | (values > 604801.0))[0])
            raise SourceDataError(f"{values[row]:.6g} s is not a second of a GPS week (0-604800)", str(table.file), row + 1, table.where(time.column))
        week = time.week if time.week_column is None else table.numeric(time.week_column)
        return (gps_from_week(week, 0.0) - time_zero) + values + offset
    if time.base in (TimeBase.UNIX, TimeBase.UTC):
        return gps_from_unix(values, time.leap_seconds) - time_zero + offset
    if time.base is TimeBase.RELATIVE:
        return values + offset
    return values + offset - time_zero  # GPS, BOOT (offset = the boot's GPS time)


def _ordered(t: np.ndarray) -> tuple[np.ndarray, int]:
    """Indices that sort ``t`` with repeated stamps dropped (the first kept), and how many were."""
    order = np.argsort(t, kind="stable")
    keep = np.concatenate([[True], np.diff(t[order]) > 0.0])
    return order[keep], int((~keep).sum())


def _columns(table: Table, names: tuple[str, ...]) -> np.ndarray:
    return np.column_stack([table.numeric(name) for name in names])


def _euler_units_fit(table: Table, names: tuple[str, ...], values: np.ndarray, units: str) -> None:
    if units == "rad" and np.abs(values).max() > _EULER_LIMIT:
        row, k = np.unravel_index(int(np.argmax(np.abs(values))), values.shape)
        raise SourceDataError(
            f"{values[row, k]:.6g} is beyond one turn: the angle is not in rad (deg?)", str(table.file), int(row) + 1, table.where(names[k])
        )


def attitudes(table: Table, spec: AttitudeSpec) -> np.ndarray:
    """(N, 3, 3) ``R_G,X`` (ENU, RFU) of every row."""
    values = _columns(table, spec.columns)
    if spec.kind is AttitudeKind.EULER:
        _euler_units_fit(table, spec.columns, values, spec.units)
        R = cv.euler_to_matrices(values * cv.UNITS[cv.Quantity.ANGLE][spec.units], spec.sequence)
    else:
        norm = np.linalg.norm(values, axis=1)
        bad = np.abs(norm - 1.0) > 1e-3
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise SourceDataError(f"quaternion norm {norm[row]:.6g} is not 1 (wrong columns or order?)", str(table.file), row + 1, table.where(spec.columns[0]))
        R = cv.quaternions_to_matrices(values, spec.order)
    return cv.attitude_to_flight(R, spec.world, spec.body)


def _positions(table: Table, spec: ImportSpec) -> np.ndarray:
    p = spec.master.position
    values = _columns(table, p.columns)
    if p.kind is PositionKind.LOCAL:
        scale = np.array([cv.UNITS[cv.Quantity.LENGTH][u] for u in p.units])
        return cv.local_to_enu(values * scale, p.world)
    lat = values[:, 0] * cv.UNITS[cv.Quantity.ANGLE][p.units[0]]
    lon = values[:, 1] * cv.UNITS[cv.Quantity.ANGLE][p.units[1]]
    for k, limit, column in ((0, np.pi / 2, lat), (1, 2 * np.pi, lon)):
        bad = np.abs(column) > limit + 1e-9
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise SourceDataError(
                f"{values[row, k]:.6g} {p.units[k]} is beyond {np.degrees(limit):.0f} deg: not in {p.units[k]}?",
                str(table.file), row + 1, table.where(p.columns[k]),
            )
    return np.column_stack([np.degrees(lat), np.degrees(lon), values[:, 2] * cv.UNITS[cv.Quantity.LENGTH][p.units[2]]])


def _slerp(t_from: np.ndarray, R: np.ndarray, t_to: np.ndarray) -> np.ndarray:
    return Slerp(t_from, Rotation.from_matrix(R))(np.clip(t_to, t_from[0], t_from[-1])).as_matrix()


def _convention(attitude: AttitudeSpec) -> str:
    if attitude.kind is AttitudeKind.EULER:
        return f"Euler {attitude.sequence} {attitude.units} {attitude.world.value}/{attitude.body.value}"
    return f"quaternion {attitude.order.value} {attitude.world.value}/{attitude.body.value}"


def convert(spec: ImportSpec) -> tuple[Flight, ImportReport, dict]:
    """The flight (not yet written), the report, and what the frames need copied
    (``{"video": [(path, shift)], "images": [(bytes, ext)]}``)."""
    tables = _Tables(spec)
    try:
        config = read_config(spec.template)
    except FlightFormatError as error:
        raise FlightFormatError(f"the spec's template is not a usable flight.yaml: {error}", str(spec.template)) from error
    if spec.camera is not None:
        data = yaml.safe_load(spec.camera.read_text()) if spec.camera.is_file() else None
        if data is None:
            raise FlightFormatError("camera file is missing or empty", str(spec.camera))
        config = dataclasses.replace(config, camera=camera_from_dict(data.get("camera", data), str(spec.camera)))
        if "extrinsics" in data:  # a Kalibr camchain's camera mounting (fgloc calibrate-camera CAMCHAIN.yaml)
            mounting = config_to_dict(config)
            mounting["extrinsics"] = data["extrinsics"]
            config = config_from_dict(mounting, str(spec.camera))
    report: list[ConvertedFile] = []

    m = spec.master
    table = tables.get(m.rows)
    raw_time = gps_times(table, m.time, 0.0)
    time_zero = float(raw_time.min()) if spec.time_zero is None else spec.time_zero
    t = raw_time - time_zero
    order, duplicates = _ordered(t)
    geodetic = _positions(table, spec)[order]
    origin = spec.origin or config.origin
    if spec.origin_first and m.position.kind is PositionKind.GEODETIC:
        origin = GeodeticOrigin(*map(float, geodetic[0]))
    position = geodetic_to_enu(geodetic, origin) if m.position.kind is PositionKind.GEODETIC else geodetic
    t = t[order]
    if m.attitude.rows is None:
        R = attitudes(table, m.attitude)[order]
    else:
        other = tables.get(m.attitude.rows)
        t_att = gps_times(other, m.attitude.time or m.time, time_zero)
        keep, _ = _ordered(t_att)
        R = _slerp(t_att[keep], attitudes(other, m.attitude)[keep], t)
    std = {}
    for axis, column in m.std.items():
        std[axis] = table.numeric(column)[order] * cv.UNITS[cv.Quantity.LENGTH][m.std_units]
    master = PoseSeries(t, position, cv.matrices_to_wxyz(R), std)
    conversions = f"{m.position.kind.value} {'/'.join(m.position.units)} -> ENU; {_convention(m.attitude)} -> ENU/RFU"
    report.append(ConvertedFile(MASTER_CSV, tables.describe(m.rows), len(t), t[0], t[-1], duplicates, conversions))

    i = spec.imu
    table = tables.get(i.rows)
    t = gps_times(table, i.time, time_zero)
    order, duplicates = _ordered(t)
    gyro = cv.vectors_to_flight(_columns(table, i.gyro.columns) * cv.UNITS[cv.Quantity.RATE][i.gyro.units], i.body)[order]
    accel = cv.vectors_to_flight(_columns(table, i.accel.columns) * cv.UNITS[cv.Quantity.ACCELERATION][i.accel.units], i.body)[order]
    # The units stated must fit the values: named by the source's own columns.
    check_imu_units(table.file, gyro, accel, [table.where(c) for c in i.gyro.columns], [table.where(c) for c in i.accel.columns])
    imu = ImuSeries(t[order], gyro, accel)
    report.append(ConvertedFile(IMU_CSV, tables.describe(i.rows), len(order), t[order][0], t[order][-1], duplicates,
                                f"gyro {i.gyro.units}, accel {i.accel.units}, body {i.body.value} -> RFU"))

    a = spec.ahrs
    table = tables.get(a.rows)
    t = gps_times(table, a.time, time_zero)
    order, duplicates = _ordered(t)
    ahrs = AttitudeSeries(t[order], cv.matrices_to_wxyz(attitudes(table, a.attitude)[order]))
    report.append(ConvertedFile(AHRS_CSV, tables.describe(a.rows), len(order), t[order][0], t[order][-1], duplicates, f"{_convention(a.attitude)} -> ENU/RFU"))

    frames, media = None, {}
    if spec.frames is not None:
        f = spec.frames
        table = tables.get(f.rows)
        t = gps_times(table, f.time, time_zero)
        order, duplicates = _ordered(t)
        fmt = spec.sources[f.rows.source].format
        files = None
        if fmt is SourceFormat.VIDEO:
            media["video"] = table.chapters
            if duplicates:
                raise SourceDataError(f"{duplicates} frames share a presentation time: the video's timestamps are broken", str(table.file))
        elif table.images is not None:
            media["images"] = [table.images[k] for k in order]
            files = [f"{IMAGES_DIR}/frame_{n:06d}{media['images'][n][1]}" for n in range(len(order))]
        frames = FrameIndex(np.arange(len(order), dtype=np.int64), t[order], files)
        what = "container PTS" + (f", {len(table.chapters)} chapters joined" if len(table.chapters) > 1 else "") if fmt is SourceFormat.VIDEO else f"{f.time.base.value} stamps"
        report.append(ConvertedFile(FRAMES_CSV, tables.describe(f.rows), len(order), t[order][0], t[order][-1], duplicates, what))

    metadata = dict(config.metadata)
    metadata.update({"source": "import", "import_spec": spec.file.name, "time_zero_gps": float(time_zero)})
    config = dataclasses.replace(config, origin=origin, metadata=metadata)
    flight = Flight(config=config, master=master, imu=imu, ahrs=ahrs, frames=frames)
    return flight, ImportReport(Path(), origin, float(time_zero), tuple(report)), media


def _write_video(chapters: list[tuple[Path, float]], target: Path) -> None:
    """One chapter is copied as it is; several are joined by remuxing their packets (no
    re-encoding), each next chapter's timestamps shifted to follow the previous one."""
    if len(chapters) == 1:
        shutil.copyfile(chapters[0][0], target)
        return
    import av

    with av.open(str(target), "w") as output:
        out_stream = None
        for path, shift in chapters:
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                if out_stream is None:
                    out_stream = output.add_stream_from_template(stream)
                step = int(round(shift / float(stream.time_base)))
                for packet in container.demux(stream):
                    if packet.dts is None:
                        continue
                    packet.pts += step
                    packet.dts += step
                    packet.stream = out_stream
                    output.mux(packet)


def run_import(spec_path: Path | str, out: Path | str, force: bool = False) -> ImportReport:
    """Import the sources of ``spec_path`` into the flight directory ``out`` (atomically; validated
    with :func:`load_flight` before it is published)."""
    spec = load_spec(spec_path)
    flight, report, media = convert(spec)
    with atomic_directory(out, OutputKind.FLIGHT, force=force) as temporary:
        write_flight_files(flight, temporary)
        if "video" in media:
            _write_video(media["video"], temporary / VIDEO_FILE)
        files = flight.frames.file if flight.frames is not None else None  # a spec without frames (logs only)
        for name, (data, _) in zip(files or [], media.get("images", [])):
            atomic_write_bytes(temporary / name, data)
        load_flight(temporary)
    return dataclasses.replace(report, directory=Path(out))
