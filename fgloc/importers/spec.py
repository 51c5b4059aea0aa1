"""The import spec: a YAML file that says, for each file of a flight directory, which raw source
holds it and how to read it (columns or message fields, units, angle conventions, time base).

The schema is documented in docs/real-flights.md ("The import spec"). Parsing checks the whole spec
before any source is opened: an unknown key (a typo), a missing field, a unit that does not fit its
quantity or a source that is not declared raise :class:`ImportSpecError` naming the spec file and
the dotted field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import yaml

from fgloc.base.errors import ImportSpecError
from fgloc.base.geometry.frames import GeodeticOrigin
from fgloc.importers.conventions import UNITS, BodyFrame, Quantity, QuaternionOrder, WorldFrame
from fgloc.importers.timebase import CURRENT_LEAP_SECONDS, TimeBase

SPEC_VERSION = 1


class SourceFormat(str, Enum):
    """Raw formats the importer reads."""

    CSV = "csv"  # any delimited text export (INS, AHRS logger, DJI/ArduPilot CSV)
    ROSBAG = "rosbag"  # ROS 1 .bag or ROS 2 bag folder (rosbags)
    ULOG = "ulog"  # PX4 ULog (pyulog)
    VIDEO = "video"  # MP4/MOV, one or more chapters in order (PyAV)


class PositionKind(str, Enum):
    GEODETIC = "geodetic"  # latitude, longitude, ellipsoidal height
    LOCAL = "local"  # metres in a local-level frame about the flight's origin


class AttitudeKind(str, Enum):
    EULER = "euler"
    QUATERNION = "quaternion"


@dataclass(frozen=True)
class SourceSpec:
    """A raw source: its format and file(s) (video chapters in order), paths resolved against the spec."""

    name: str
    format: SourceFormat
    files: tuple[Path, ...]
    delimiter: str = ","


@dataclass(frozen=True)
class TimeSpec:
    """How a time column becomes GPS seconds: ``column`` (for a video: ``pts``), its ``base`` and
    ``units``, the GPS ``week`` (a number or ``week_column``), ``leap_seconds`` (UTC bases) and an
    ``offset`` (s) added after conversion (required for ``boot``, where it is the boot's GPS time;
    for ULog ``offset: gps`` takes it from the log's GPS receiver)."""

    column: str
    base: TimeBase
    units: str = "s"
    week: float | None = None
    week_column: str | None = None
    leap_seconds: float = CURRENT_LEAP_SECONDS
    offset: float = 0.0
    offset_from_gps: bool = False


@dataclass(frozen=True)
class Rows:
    """Where a table's rows come from: a source and, for bags and logs, its topic."""

    source: str
    topic: str | None = None


@dataclass(frozen=True)
class PositionSpec:
    kind: PositionKind
    columns: tuple[str, str, str]
    units: tuple[str, str, str]
    world: WorldFrame = WorldFrame.ENU


@dataclass(frozen=True)
class AttitudeSpec:
    """Euler angles (columns in the order of ``sequence``, in ``units``) or quaternions (``order``),
    of ``R_world,body``; ``rows``/``time`` when they come from another table than the positions."""

    kind: AttitudeKind
    columns: tuple[str, ...]
    world: WorldFrame
    body: BodyFrame
    units: str = "rad"
    sequence: str = "ZYX"
    order: QuaternionOrder = QuaternionOrder.WXYZ
    rows: Rows | None = None
    time: TimeSpec | None = None


@dataclass(frozen=True)
class VectorSpec:
    columns: tuple[str, str, str]
    units: str


@dataclass(frozen=True)
class MasterSpec:
    rows: Rows
    time: TimeSpec
    position: PositionSpec
    attitude: AttitudeSpec
    std: dict[str, str] = field(default_factory=dict)  # east/north/up -> column
    std_units: str = "m"


@dataclass(frozen=True)
class ImuSpec:
    rows: Rows
    time: TimeSpec
    gyro: VectorSpec
    accel: VectorSpec
    body: BodyFrame


@dataclass(frozen=True)
class AhrsSpec:
    rows: Rows
    time: TimeSpec
    attitude: AttitudeSpec


@dataclass(frozen=True)
class FramesSpec:
    rows: Rows
    time: TimeSpec


@dataclass(frozen=True)
class ImportSpec:
    """A whole spec. ``origin`` None: the template's; ``origin_first``: the first master position.
    ``time_zero`` (GPS s) None: the first master sample."""

    file: Path
    template: Path
    camera: Path | None
    origin: GeodeticOrigin | None
    origin_first: bool
    time_zero: float | None
    sources: dict[str, SourceSpec]
    master: MasterSpec
    imu: ImuSpec
    ahrs: AhrsSpec
    frames: FramesSpec | None


class _Fields:
    """Typed access to one mapping of the spec, naming the dotted field in every error and refusing
    keys it does not know (a misspelt key would otherwise be ignored silently)."""

    def __init__(self, data: Any, where: str, file: str, known: tuple[str, ...]):
        if not isinstance(data, dict):
            raise ImportSpecError(f"must be a mapping, got {data!r}", file, where or None)
        unknown = sorted(set(map(str, data)) - set(known))
        if unknown:
            raise ImportSpecError(f"unknown key(s) {unknown} (known: {list(known)})", file, where or None)
        self.data, self.where, self.file = data, where, file

    def name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def error(self, key: str, message: str) -> ImportSpecError:
        return ImportSpecError(message, self.file, self.name(key))

    def get(self, key: str, default: Any = ..., ) -> Any:
        if key not in self.data:
            if default is ...:
                raise self.error(key, "is required")
            return default
        return self.data[key]

    def text(self, key: str, default: Any = ...) -> Any:
        value = self.get(key, default)
        if value is not default and not isinstance(value, str):
            raise self.error(key, f"must be a string, got {value!r}")
        return value

    def number(self, key: str, default: Any = ...) -> Any:
        value = self.get(key, default)
        if value is not default and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise self.error(key, f"must be a number, got {value!r}")
        return value if value is default else float(value)

    def choice(self, key: str, enum: type[Enum], default: Any = ...) -> Any:
        value = self.get(key, default)
        if value is default:
            return value
        try:
            return enum(str(value).lower())
        except ValueError:
            raise self.error(key, f"{value!r} is not one of {[e.value for e in enum]}") from None

    def columns(self, key: str, count: int) -> tuple[str, ...]:
        value = self.get(key)
        if not isinstance(value, list) or len(value) != count or not all(isinstance(v, str) and v for v in value):
            raise self.error(key, f"must be a list of {count} column names, got {value!r}")
        return tuple(value)

    def unit(self, key: str, quantity: Quantity, default: Any = ...) -> str:
        value = self.get(key, default)
        if not isinstance(value, str) or value not in UNITS[quantity]:
            raise self.error(key, f"unit {value!r} does not fit {quantity.value} (one of {list(UNITS[quantity])})")
        return value

    def section(self, key: str, known: tuple[str, ...], optional: bool = False) -> "_Fields | None":
        if optional and self.data.get(key) is None:
            return None
        return _Fields(self.get(key), self.name(key), self.file, known)


_TIME_KEYS = ("column", "base", "units", "week", "week_column", "leap_seconds", "offset")


def _time(f: _Fields | None, where: str) -> TimeSpec:
    if f is None:
        raise ImportSpecError("is required", None, where)
    base = f.choice("base", TimeBase)
    week, week_column = f.number("week", None), f.text("week_column", None)
    if base is TimeBase.GPS_WEEK_SECONDS and (week is None) == (week_column is None):
        raise f.error("week", "gps_week_seconds needs exactly one of week (a number) or week_column")
    offset = f.get("offset", 0.0)
    from_gps = offset == "gps"
    if not from_gps:
        offset = f.number("offset", 0.0)
    if base is TimeBase.BOOT and "offset" not in f.data:
        raise f.error("offset", "a boot time base needs the boot's GPS time as offset (s), or 'gps' for a ULog")
    return TimeSpec(
        column=f.text("column", "pts"),
        base=base,
        units=f.unit("units", Quantity.TIME, "s"),
        week=week,
        week_column=week_column,
        leap_seconds=f.number("leap_seconds", float(CURRENT_LEAP_SECONDS)),
        offset=0.0 if from_gps else offset,
        offset_from_gps=from_gps,
    )


def _rows(f: _Fields, sources: dict[str, SourceSpec]) -> Rows:
    source = f.text("source")
    if source not in sources:
        raise f.error("source", f"source {source!r} is not declared under sources (declared: {sorted(sources)})")
    topic = f.text("topic", None)
    if sources[source].format in (SourceFormat.ROSBAG, SourceFormat.ULOG) and topic is None:
        raise f.error("topic", f"a {sources[source].format.value} source needs the topic to read")
    return Rows(source, topic)


_ATTITUDE_KEYS = ("kind", "columns", "units", "sequence", "order", "world", "body", "source", "topic", "time")


def _attitude(f: _Fields, sources: dict[str, SourceSpec]) -> AttitudeSpec:
    kind = f.choice("kind", AttitudeKind)
    rows = _rows(f, sources) if "source" in f.data else None
    time = _time(f.section("time", _TIME_KEYS, optional=True), f.name("time")) if rows is not None else None
    common = dict(world=f.choice("world", WorldFrame), body=f.choice("body", BodyFrame), rows=rows, time=time)
    if kind is AttitudeKind.EULER:
        sequence = f.text("sequence", "ZYX")
        if len(sequence) != 3 or not (set(sequence) <= set("XYZ") or set(sequence) <= set("xyz")):
            raise f.error("sequence", f"{sequence!r} is no Euler sequence (three of XYZ, upper case intrinsic, lower extrinsic)")
        return AttitudeSpec(kind, f.columns("columns", 3), units=f.unit("units", Quantity.ANGLE), sequence=sequence, **common)
    return AttitudeSpec(kind, f.columns("columns", 4), order=f.choice("order", QuaternionOrder), **common)


def _vector(f: _Fields, quantity: Quantity) -> VectorSpec:
    return VectorSpec(f.columns("columns", 3), f.unit("units", quantity))


def _source(name: str, f: _Fields, base: Path) -> SourceSpec:
    fmt = f.choice("format", SourceFormat)
    if "files" in f.data:
        files = f.get("files")
        if not isinstance(files, list) or not files or not all(isinstance(x, str) for x in files):
            raise f.error("files", f"must be a non-empty list of paths, got {files!r}")
    else:
        files = [f.text("file")]
    if len(files) > 1 and fmt is not SourceFormat.VIDEO:
        raise f.error("files", "only a video source may have several files (chapters)")
    delimiter = f.text("delimiter", ",")
    return SourceSpec(name, fmt, tuple((base / x).resolve() for x in files), delimiter)


def parse_spec(data: Any, file: Path) -> ImportSpec:
    """Validate parsed spec content (see the module doc); paths relative to the spec's folder."""
    name, base = str(file), file.parent
    top = _Fields(data, "", name, ("spec_version", "template", "camera", "origin", "time_zero", "sources", "master", "imu", "ahrs", "frames"))
    version = top.get("spec_version")
    if version != SPEC_VERSION:
        raise top.error("spec_version", f"{version!r} is not supported (expected {SPEC_VERSION})")
    source_map = top.get("sources")
    if not isinstance(source_map, dict) or not source_map:
        raise top.error("sources", "must map source names to {format, file}")
    sources = {
        str(key): _source(str(key), _Fields(value, f"sources.{key}", name, ("format", "file", "files", "delimiter")), base)
        for key, value in source_map.items()
    }
    origin, origin_first = None, False
    raw_origin = top.get("origin", None)
    if raw_origin == "first":
        origin_first = True
    elif raw_origin is not None:
        o = top.section("origin", ("lat", "lon", "h"))
        origin = GeodeticOrigin(o.number("lat"), o.number("lon"), o.number("h"))
    time_zero = top.get("time_zero", None)
    if isinstance(time_zero, dict):
        z = top.section("time_zero", ("week", "seconds"))
        time_zero = z.number("week") * 604800.0 + z.number("seconds")
    elif time_zero is not None:
        time_zero = top.number("time_zero")

    m = top.section("master", ("source", "topic", "time", "position", "attitude", "std", "std_units"))
    p = m.section("position", ("kind", "columns", "units", "world"))
    kind = p.choice("kind", PositionKind)
    units = p.get("units")
    if not isinstance(units, list) or len(units) != 3:
        raise p.error("units", f"must list three units, got {units!r}")
    quantities = (Quantity.ANGLE, Quantity.ANGLE, Quantity.LENGTH) if kind is PositionKind.GEODETIC else (Quantity.LENGTH,) * 3
    for k, (unit, quantity) in enumerate(zip(units, quantities)):
        if unit not in UNITS[quantity]:
            raise p.error(f"units[{k}]", f"unit {unit!r} does not fit {quantity.value} (one of {list(UNITS[quantity])})")
    position = PositionSpec(kind, p.columns("columns", 3), tuple(units), p.choice("world", WorldFrame, WorldFrame.ENU))
    std = m.get("std", {}) or {}
    if not isinstance(std, dict) or not set(std) <= {"east", "north", "up"}:
        raise m.error("std", f"must map east/north/up to columns, got {std!r}")
    master = MasterSpec(
        _rows(m, sources), _time(m.section("time", _TIME_KEYS), m.name("time")), position,
        _attitude(m.section("attitude", _ATTITUDE_KEYS), sources), dict(std), m.unit("std_units", Quantity.LENGTH, "m"),
    )
    i = top.section("imu", ("source", "topic", "time", "gyro", "accel", "body"))
    imu = ImuSpec(
        _rows(i, sources), _time(i.section("time", _TIME_KEYS), i.name("time")),
        _vector(i.section("gyro", ("columns", "units")), Quantity.RATE),
        _vector(i.section("accel", ("columns", "units")), Quantity.ACCELERATION),
        i.choice("body", BodyFrame),
    )
    a = top.section("ahrs", ("source", "topic", "time", "attitude"))
    ahrs = AhrsSpec(_rows(a, sources), _time(a.section("time", _TIME_KEYS), a.name("time")), _attitude(a.section("attitude", _ATTITUDE_KEYS), sources))
    frames = None
    fr = top.section("frames", ("source", "topic", "time"), optional=True)
    if fr is not None:
        frames = FramesSpec(_rows(fr, sources), _time(fr.section("time", _TIME_KEYS), fr.name("time")))
    camera = top.text("camera", None)
    return ImportSpec(
        file=file, template=(base / top.text("template")).resolve(), camera=None if camera is None else (base / camera).resolve(),
        origin=origin, origin_first=origin_first, time_zero=time_zero, sources=sources,
        master=master, imu=imu, ahrs=ahrs, frames=frames,
    )


def load_spec(path: Path | str) -> ImportSpec:
    """Read and validate an import spec file."""
    path = Path(path).resolve()
    if not path.is_file():
        raise ImportSpecError("file is missing", str(path))
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ImportSpecError(f"not valid YAML ({error})", str(path)) from error
    return parse_spec(data, path)
