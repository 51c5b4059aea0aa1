"""A writer of PX4's ULog binary format, written from the format's specification
(docs.px4.io, "ULog File Format") and independent of pyulog, whose own writer only writes back a
log it has read: the definitions section (flag bits, message formats, info) and the data section
(subscriptions, data messages, a logged string), little-endian, fields packed without padding.
The import tests read what it writes with pyulog through fgloc's ULog reader."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
# ULog field types and their struct codes.
TYPES = {
    "int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
    "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?", "char": "c",
}


@dataclass(frozen=True)
class Field:
    """One field of a message format: ULog type, name and array length (1: a scalar)."""

    kind: str
    name: str
    count: int = 1

    def declaration(self) -> str:
        return f"{self.kind}[{self.count}] {self.name}" if self.count > 1 else f"{self.kind} {self.name}"


class ULogWriter:
    """Collects formats, infos, subscriptions and data messages, then writes the file."""

    def __init__(self, start_us: int):
        self.start_us = int(start_us)
        self.formats: dict[str, list[Field]] = {}
        self.infos: list[tuple[str, bytes]] = []
        self.subscriptions: list[tuple[int, int, str]] = []  # (msg_id, multi_id, name)
        self.data: list[tuple[int, int, bytes]] = []  # (timestamp us, order, message)
        self.logged: list[tuple[int, int, str]] = []  # (timestamp us, level, text)

    def add_format(self, name: str, fields: list[Field]) -> None:
        if fields[0].name != "timestamp" or fields[0].kind != "uint64_t":
            raise ValueError("a ULog message starts with its uint64_t timestamp (us since boot)")
        self.formats[name] = fields

    def add_info(self, key: str, value: str) -> None:
        encoded = value.encode()
        self.infos.append((f"char[{len(encoded)}] {key}", encoded))

    def subscribe(self, name: str, multi_id: int = 0) -> int:
        msg_id = len(self.subscriptions)
        self.subscriptions.append((msg_id, multi_id, name))
        return msg_id

    def write(self, msg_id: int, values: dict[str, object]) -> None:
        """One data message of subscription ``msg_id``; arrays as sequences of ``count`` values."""
        name = self.subscriptions[msg_id][2]
        payload = b"".join(_pack(f, values[f.name]) for f in self.formats[name])
        self.data.append((int(values["timestamp"]), len(self.data), struct.pack("<H", msg_id) + payload))

    def log(self, timestamp_us: int, text: str, level: int = 6) -> None:
        self.logged.append((int(timestamp_us), level, text))

    def save(self, path: Path) -> None:
        out = bytearray(MAGIC + struct.pack("<BQ", VERSION, self.start_us))
        # Flag bits: no compatible or incompatible flags, no appended data.
        out += _message("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
        for key, value in self.infos:
            out += _message("I", struct.pack("<B", len(key)) + key.encode() + value)
        for name, fields in self.formats.items():
            out += _message("F", f"{name}:{''.join(f.declaration() + ';' for f in fields)}".encode())
        for msg_id, multi_id, name in self.subscriptions:
            out += _message("A", struct.pack("<BH", multi_id, msg_id) + name.encode())
        events = [(t, 0, order, _message("D", body)) for t, order, body in self.data]
        events += [(t, 1, k, _message("L", struct.pack("<BQ", 48 + level, t) + text.encode())) for k, (t, level, text) in enumerate(self.logged)]
        for *_, message in sorted(events):
            out += message
        Path(path).write_bytes(bytes(out))


def _message(kind: str, body: bytes) -> bytes:
    """A message: uint16 size of the body, uint8 type, the body."""
    return struct.pack("<HB", len(body), ord(kind)) + body


def _pack(field: Field, value: object) -> bytes:
    code = TYPES[field.kind]
    values = np.ravel(np.asarray(value)).tolist() if field.count > 1 else [value]
    if len(values) != field.count:
        raise ValueError(f"{field.name}: {field.count} values expected, got {len(values)}")
    if code in "bBhHiIqQ":
        values = [int(v) for v in values]
    return struct.pack(f"<{field.count}{code}", *values)
