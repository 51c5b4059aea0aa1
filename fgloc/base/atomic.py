"""Atomic output: files written through a temporary sibling and ``os.replace``, folders filled aside
and swapped in whole, so that a crash or an error never leaves a half-written result."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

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


def _atomic_write(path: Path | str, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") if isinstance(data, bytes) else os.fdopen(handle, "w", newline="") as stream:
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
