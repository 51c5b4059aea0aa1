"""Giving a process's freed memory back to the operating system.

CPython and numpy free into glibc's heap; blocks below glibc's (dynamic) mmap threshold stay
resident after they are freed, so a stage that made and dropped a large intermediate (a flight
read and released, the fix front end's per-ring geometry) keeps its peak as the process's
footprint for the rest of the run. :func:`release_memory` collects garbage and asks glibc to
return the free heap (``malloc_trim``). Measured at 30 minutes: a flight loaded and dropped left
63 of its 106 MB resident before the trim; the UKF's run loop sat ~230 MB above its live data.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import gc


@functools.lru_cache(maxsize=1)
def _libc():
    name = ctypes.util.find_library("c")
    if not name:
        return None
    with contextlib.suppress(OSError):
        library = ctypes.CDLL(name)
        return library if hasattr(library, "malloc_trim") else None
    return None


def release_memory() -> None:
    """A garbage collection, then glibc's ``malloc_trim(0)`` (a no-op where the C library has none)."""
    gc.collect()
    library = _libc()
    if library is not None:
        library.malloc_trim(0)
