"""Atomic output: files written through a temporary sibling and ``os.replace``, folders filled aside
and swapped in whole, so that a crash or an error never leaves a half-written result.

Every folder :func:`atomic_directory` writes carries :data:`OUTPUT_MARKER`, a small JSON naming the
:class:`OutputKind` and the writing process: the application replaces with ``--force`` only a
folder fgloc wrote as the same kind, and a temporary folder whose process is gone (a ``kill -9``)
is recognised as stale and removed by the next run on the same output."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import tempfile
import time
from enum import Enum
from pathlib import Path
from typing import IO, Callable, Iterable, Iterator

import pandas as pd

from fgloc.base.errors import OutputExistsError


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


def _atomic_write(path: Path | str, data: str | bytes | Callable[[IO[str]], None]) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``;
    ``data`` may be a function that writes text to the open stream (large tables, streamed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") if isinstance(data, bytes) else os.fdopen(handle, "w", newline="") as stream:
            if callable(data):
                data(stream)
            else:
                stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())  # the rename must not outrun the data after a crash
        _publish_mode(temporary)
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def atomic_write_text(path: Path | str, text: str) -> None:
    """Write text to ``path`` atomically, its line ends as given (no newline translation)."""
    _atomic_write(path, text)


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write bytes to ``path`` atomically."""
    _atomic_write(path, bytes(data))


def atomic_write_csv(path: Path | str, frame: pd.DataFrame) -> None:
    """Write a DataFrame as CSV atomically, full float precision. Streamed to the file in chunks of
    rows: the whole text of a 30-minute truth.csv would be a ~200 MB string, and pandas formats a chunk
    through an object array of strings (5,000 rows of truth.csv: ~15 MB; 20,000 rows added ~60 MB to
    a simulation's peak)."""
    _atomic_write(path, lambda stream: frame.to_csv(stream, index=False, float_format="%.17g", lineterminator="\n", chunksize=5000))


def atomic_write_csv_chunks(path: Path | str, chunks: Iterable[pd.DataFrame]) -> None:
    """Write consecutive row chunks of one table as CSV atomically, formatted as
    :func:`atomic_write_csv` formats a whole frame (the header from the first chunk): the caller
    never holds the whole table as one DataFrame (a 30-minute truth.csv's is an 80 MB copy, at the
    simulator's memory peak)."""

    def write(stream: IO[str]) -> None:
        for k, chunk in enumerate(chunks):
            chunk.to_csv(stream, index=False, header=k == 0, float_format="%.17g", lineterminator="\n")

    _atomic_write(path, write)


OUTPUT_MARKER = ".fgloc-output"
_RETIRED = "old"  # the previous output inside a retired folder while the new one moves in
_EMPTY_GRACE = 60.0  # s: an empty temporary folder younger than this may be a run that just started


class OutputKind(str, Enum):
    """What an output folder holds: ``--force`` replaces a folder only with one of the same kind."""

    FLIGHT = "flight"
    ESTIMATE = "estimate"
    REPORT = "report"
    DEMO = "demo"
    CAMPAIGN = "campaign"  # written run by run and resumed, not replaced whole (fgloc.app.campaign)
    DETECTIONS = "detections"
    PLAN = "plan"  # fgloc plan: sigmas predicted before the flight


def _write_marker(folder: Path, kind: OutputKind) -> None:
    owner = {"kind": kind.value, "pid": os.getpid(), "host": socket.gethostname(), "started": time.time()}
    (folder / OUTPUT_MARKER).write_text(json.dumps(owner) + "\n")


def mark_output(folder: Path | str, kind: OutputKind) -> None:
    """Mark a folder that fgloc fills piece by piece (each piece atomically) as its output of ``kind``."""
    folder = Path(folder)
    if read_output_marker(folder) is not kind:
        _write_marker(folder, kind)


def _read_marker(folder: Path) -> dict | None:
    try:
        data = json.loads((folder / OUTPUT_MARKER).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def read_output_marker(folder: Path | str) -> OutputKind | None:
    """The kind of output fgloc wrote into ``folder``, or None when fgloc did not write it."""
    data = _read_marker(Path(folder))
    try:
        return OutputKind(data["kind"]) if data else None
    except (KeyError, ValueError):
        return None


def _process_gone(owner: dict) -> bool:
    if owner.get("host") != socket.gethostname():
        return False  # another machine's run on a shared disk: not ours to judge
    try:
        os.kill(int(owner["pid"]), 0)
    except ProcessLookupError:
        return True
    except (PermissionError, KeyError, TypeError, ValueError, OverflowError):
        return False
    return False


def clean_stale_temporaries(path: Path | str) -> list[Path]:
    """Remove the hidden temporary and retired folders of ``path`` that a killed run left behind
    (their writing process is gone); a previous output caught half-way through its swap is put back
    first. Returns the folders removed."""
    path = Path(path)
    removed = []
    if not path.parent.is_dir():
        return removed
    for sibling in sorted(path.parent.glob(f".{path.name}.*")):
        if not sibling.is_dir() or sibling.is_symlink():
            continue
        owner = _read_marker(sibling)
        if owner is None:
            empty = not any(sibling.iterdir())
            if not (empty and time.time() - sibling.stat().st_mtime > _EMPTY_GRACE):
                continue
        elif not _process_gone(owner):
            continue
        previous = sibling / _RETIRED
        if previous.is_dir() and not path.exists():
            os.replace(previous, path)
        shutil.rmtree(sibling, ignore_errors=True)
        removed.append(sibling)
    return removed


@contextlib.contextmanager
def atomic_directory(path: Path | str, kind: OutputKind, force: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling folder to fill; on success it replaces ``path`` whole, marked as
    ``kind`` (:data:`OUTPUT_MARKER`).

    Refuses (:class:`OutputExistsError`) a non-empty ``path`` unless ``force``. On any error the
    temporary folder is removed and ``path`` is left exactly as it was; stale temporaries of a
    killed earlier run are removed first (:func:`clean_stale_temporaries`).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"{path} exists and is not a folder")
    clean_stale_temporaries(path)
    if path.exists() and any(path.iterdir()) and not force:
        raise OutputExistsError(f"{path} is not empty (use --force to overwrite)")
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        _write_marker(temporary, kind)
        _publish_mode(temporary, directory=True)
        yield temporary
        if path.exists():
            retired = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
            _write_marker(retired, kind)
            os.replace(path, retired / _RETIRED)
            os.replace(temporary, path)
            shutil.rmtree(retired, ignore_errors=True)
        else:
            os.replace(temporary, path)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
