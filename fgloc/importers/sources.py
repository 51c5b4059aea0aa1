"""Readers of raw sources into tables of named columns: CSV exports, ROS 1/2 bags (rosbags), PX4
ULog (pyulog) and video presentation timestamps (PyAV, chapters joined).

Each reader returns a :class:`Table`; the importer then picks columns by the spec's names. A bag
message is flattened to dotted field names (``angular_velocity.x``, ``header.stamp`` in seconds,
arrays as ``name[i]``), a ULog topic keeps pyulog's names (``q[0]``, ``timestamp``), a video has the
column ``pts`` (s). Nothing is ever written to a source.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from fgloc.base.errors import SourceDataError
from fgloc.base.flight.validation import shown_columns
from fgloc.importers.spec import SourceFormat, SourceSpec

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_MAX_ARRAY = 36  # array fields longer than this (image data, point clouds) are not flattened


@dataclass
class Table:
    """Columns of one source (or one topic of a bag or log) as arrays, one row per record.
    ``images``: the encoded image of each row (image topics); ``boot_unix``: a ULog's boot time
    (UTC Unix s) from its GPS receiver, when it has one."""

    file: Path
    topic: str | None
    columns: dict[str, np.ndarray]
    images: list[tuple[bytes, str]] | None = None  # (encoded bytes, extension)
    boot_unix: float | None = None
    chapters: list[tuple[Path, float]] = field(default_factory=list)  # video: (file, time shift s)

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def where(self, column: str) -> str:
        return f"{self.topic}:{column}" if self.topic else column

    def raw(self, column: str) -> np.ndarray:
        """A column as stored (strings for CSV); :class:`SourceDataError` names what exists."""
        if column not in self.columns:
            raise SourceDataError(f"has no column {column!r} (has {shown_columns(sorted(self.columns))})", str(self.file), None, self.where(column))
        return self.columns[column]

    def numeric(self, column: str) -> np.ndarray:
        """A column as float64; a value that is no finite number is named by row."""
        values = pd.to_numeric(pd.Series(self.raw(column)), errors="coerce").to_numpy(float)
        bad = ~np.isfinite(values)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise SourceDataError(f"value {self.raw(column)[row]!r} is not a finite number", str(self.file), row + 1, self.where(column))
        return values


def _require(path: Path) -> None:
    if not path.exists():
        raise SourceDataError("source file is missing", str(path))


def read_csv_source(source: SourceSpec) -> Table:
    """A delimited text export, every column as strings (converted when the spec names them)."""
    path = source.files[0]
    _require(path)
    try:
        frame = pd.read_csv(path, sep=source.delimiter, dtype=str, skipinitialspace=True, comment="#")
    except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as error:
        raise SourceDataError(f"cannot be read as CSV ({error})", str(path)) from error
    if frame.empty:
        raise SourceDataError("has no data rows", str(path))
    frame.columns = [str(c).strip() for c in frame.columns]
    return Table(path, None, {c: frame[c].str.strip().to_numpy(dtype=object) for c in frame.columns})


def _flatten(message, prefix: str, out: dict) -> None:
    for name in getattr(message, "__dataclass_fields__", {}):
        if name == "__msgtype__":
            continue
        value, key = getattr(message, name), f"{prefix}{name}"
        if hasattr(value, "__dataclass_fields__"):
            fields_ = set(value.__dataclass_fields__) - {"__msgtype__"}
            if fields_ == {"sec", "nanosec"}:  # builtin_interfaces/Time (ROS 1 stamps included)
                out[key] = value.sec + 1e-9 * value.nanosec
            else:
                _flatten(value, key + ".", out)
        elif isinstance(value, np.ndarray):
            if value.size <= _MAX_ARRAY:
                for k, item in enumerate(value.ravel()):
                    out[f"{key}[{k}]"] = item
        elif isinstance(value, (bool, int, float, str)):
            out[key] = value


def _encode_image(message, msgtype: str) -> tuple[bytes, str]:
    import cv2

    if msgtype.endswith("CompressedImage"):
        kind = message.format.lower()
        return bytes(message.data), ".png" if "png" in kind else ".jpg"
    encoding = message.encoding.lower()
    channels = {"mono8": 1, "8uc1": 1, "bgr8": 3, "rgb8": 3, "8uc3": 3}.get(encoding)
    if channels is None:
        raise ValueError(f"image encoding {message.encoding!r} is not supported (mono8, bgr8, rgb8)")
    image = np.asarray(message.data, np.uint8).reshape(message.height, message.step)[:, : message.width * channels]
    image = image.reshape(message.height, message.width, channels) if channels == 3 else image
    if encoding == "rgb8":
        image = image[:, :, ::-1]
    ok, data = cv2.imencode(".png", image)
    return data.tobytes(), ".png"


def read_bag_topic(source: SourceSpec, topic: str) -> Table:
    """One topic of a ROS 1 bag or ROS 2 bag folder: every message flattened (module doc), plus
    ``log_time`` (s, when the recorder received it); image topics also keep the encoded images."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = source.files[0]
    _require(path)
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as error:  # rosbags raises its own classes for every kind of broken bag
        raise SourceDataError(f"cannot be read as a ROS bag ({type(error).__name__}: {error})", str(path)) from error
    try:
        connections = [c for c in reader.connections if c.topic == topic]
        if not connections:
            topics = sorted({c.topic for c in reader.connections})
            raise SourceDataError(f"has no topic {topic!r} (topics: {topics})", str(path), None, topic)
        rows: list[dict] = []
        images: list[tuple[bytes, str]] = []
        for connection, timestamp, raw in reader.messages(connections=connections):
            message = reader.deserialize(raw, connection.msgtype)
            row = {"log_time": timestamp * 1e-9}
            _flatten(message, "", row)
            rows.append(row)
            if connection.msgtype in IMAGE_TYPES:
                try:
                    images.append(_encode_image(message, connection.msgtype))
                except ValueError as error:
                    raise SourceDataError(str(error), str(path), len(rows), f"{topic}:encoding") from error
    finally:
        reader.close()
    if not rows:
        raise SourceDataError(f"topic {topic!r} has no messages", str(path), None, topic)
    frame = pd.DataFrame(rows)
    return Table(path, topic, {c: frame[c].to_numpy() for c in frame.columns}, images or None)


def read_ulog_topic(source: SourceSpec, topic: str) -> Table:
    """One topic of a PX4 ULog (``name`` or ``name:instance``), pyulog's field names; ``boot_unix``
    from ``vehicle_gps_position``/``sensor_gps`` (``time_utc_usec`` against ``timestamp``)."""
    from pyulog import ULog

    path = source.files[0]
    _require(path)
    name, _, instance = topic.partition(":")
    try:
        log = ULog(str(path))
    except Exception as error:  # pyulog raises bare exceptions on corrupt files
        raise SourceDataError(f"cannot be read as a ULog ({type(error).__name__}: {error})", str(path)) from error
    found = [d for d in log.data_list if d.name == name and d.multi_id == int(instance or 0)]
    if not found:
        topics = sorted({f"{d.name}:{d.multi_id}" if d.multi_id else d.name for d in log.data_list})
        raise SourceDataError(f"has no topic {topic!r} (topics: {shown_columns(topics, 30)})", str(path), None, topic)
    boot_unix = None
    for gps in (d for d in log.data_list if d.name in ("vehicle_gps_position", "sensor_gps")):
        utc, stamp = gps.data.get("time_utc_usec"), gps.data.get("timestamp")
        valid = utc > 0 if utc is not None else None
        if valid is not None and valid.any():
            boot_unix = float(np.median(utc[valid] * 1e-6 - stamp[valid] * 1e-6))
            break
    return Table(path, topic, dict(found[0].data), boot_unix=boot_unix)


def read_video_times(source: SourceSpec) -> Table:
    """Presentation times (s) of every frame of a video, chapters joined: the first chapter keeps
    its own clock (a non-zero start time included), each next chapter starts where the previous
    one ended (last frame plus one frame period), as a GoPro splits one recording."""
    import av

    times, chapters, start = [], [], None
    for path in source.files:
        _require(path)
        try:
            with av.open(str(path)) as container:
                if not container.streams.video:
                    raise SourceDataError("has no video stream", str(path))
                stream = container.streams.video[0]
                pts = sorted(p.pts for p in container.demux(stream) if p.pts is not None and p.size > 0)
                base = float(stream.time_base)
                rate = stream.average_rate or stream.guessed_rate
        except av.error.FFmpegError as error:
            raise SourceDataError(f"cannot be read as a video ({error})", str(path)) from error
        if not pts:
            raise SourceDataError("has no video frames", str(path))
        seconds = np.asarray(pts, float) * base
        shift = 0.0 if start is None else start - seconds[0]
        chapters.append((path, shift))
        times.append(seconds + shift)
        period = 1.0 / float(rate) if rate else float(np.median(np.diff(seconds))) if len(seconds) > 1 else 0.0
        start = times[-1][-1] + period
    return Table(source.files[0], None, {"pts": np.concatenate(times)}, chapters=chapters)


def read_source(source: SourceSpec, topic: str | None) -> Table:
    """The table of ``source`` (and ``topic`` for bags and logs)."""
    if source.format is SourceFormat.CSV:
        return read_csv_source(source)
    if source.format is SourceFormat.ROSBAG:
        return read_bag_topic(source, topic)
    if source.format is SourceFormat.ULOG:
        return read_ulog_topic(source, topic)
    return read_video_times(source)
