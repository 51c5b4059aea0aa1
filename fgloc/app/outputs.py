"""Where a command may write: the checks every command's ``--out`` passes before any work.

An output folder is replaced whole when a run succeeds (:func:`fgloc.base.atomic.atomic_directory`),
so a wrong ``--out`` with ``--force`` could delete a flight. :func:`check_output` refuses, before
anything is computed:

* an ``--out`` that is, or holds, a folder the run reads (the flight itself, or a folder above it);
* an ``--out`` that is a file, or lies where nothing can be created (read-only, not a folder);
* a non-empty ``--out`` without ``--force``, and with ``--force`` one that fgloc did not write as
  the same kind of output (every folder fgloc writes carries :data:`fgloc.base.atomic.OUTPUT_MARKER`
  naming its :class:`fgloc.base.atomic.OutputKind`): ``fgloc filter --force`` replaces an earlier
  estimate, never a flight.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterable

from fgloc.base.atomic import OUTPUT_MARKER, OutputKind, read_output_marker
from fgloc.base.errors import OutputExistsError, OutputNotWritableError, OutputOverlapsInputError

def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(path.anchor or ".")


def _probe_writable(folder: Path, out: Path) -> None:
    """Create and remove a hidden folder in ``folder``: the only test of writability that also holds
    for root and for read-only mounts."""
    try:
        probe = tempfile.mkdtemp(prefix=".fgloc-probe.", dir=folder)
        os.rmdir(probe)
    except OSError as error:
        raise OutputNotWritableError(f"--out {out}: cannot create anything in {folder} ({error.strerror or error})") from error


def check_output(out: Path | str, kind: OutputKind, inputs: Iterable[Path | str] = (), force: bool = False) -> Path:
    """Refuse an ``--out`` that would destroy an input or cannot be written (see the module
    docstring); returns the resolved path. Raises :class:`OutputOverlapsInputError`,
    :class:`OutputExistsError` or :class:`OutputNotWritableError`."""
    out = Path(out).expanduser().resolve()
    for source in inputs:
        source = Path(source).expanduser().resolve()
        if out == source or out in source.parents:
            what = "is" if out == source else "holds"
            raise OutputOverlapsInputError(f"--out {out} {what} the input {source}: the run would replace what it reads")
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise OutputExistsError(f"--out {out} is not empty (use --force to replace a previous output)")
        written = read_output_marker(out)
        if written is None:
            raise OutputExistsError(f"--out {out} was not written by fgloc (no {OUTPUT_MARKER}): --force replaces only fgloc's own outputs")
        if written is not kind:
            raise OutputExistsError(f"--out {out} holds a {written.value} written by fgloc, not a {kind.value}: --force will not replace it")
    folder = _nearest_existing(out.parent if not out.exists() else out)
    if not folder.is_dir():
        raise OutputNotWritableError(f"--out {out}: {folder} is a file, not a folder")
    _probe_writable(folder, out)
    return out
