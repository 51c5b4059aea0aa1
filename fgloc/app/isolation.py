"""One costly step of a run on a flight directory in a process of its own.

A 30-minute flight's UKF, batch smoother and Cramer-Rao bound each peak near 1 GB, and a process
gives little of that back when a step ends (fragmented small objects, allocator arenas, caches):
``fgloc compare`` ran them one after another in one process and peaked at 1.3 GB. With
:func:`run_isolated` each step's memory is the operating system's again when it ends.

The child is a fresh interpreter (``python -m fgloc.app.isolation``): nothing of the parent's
memory is inherited, no BLAS or numba threads are forked, and, unlike multiprocessing's spawn, the
caller's main script is not imported again (a script without an ``if __name__ == "__main__"``
guard works). The job (the step, its arguments, the parent's ``sys.path``) goes to the child as a
pickle file; the child loads the flight itself, runs the step and pickles the result into another
file that the parent reads back (a 30-minute estimate is ~100 MB: a file, not a pipe). Progress
comes back as lines on a pipe of its own. The step is a module-level function
``step(flight, *args, report)`` whose result pickles; :func:`run_here` runs the same function on a
flight already in memory, so both ways compute the same thing. A child that ends without a result
(killed, out of memory, an error the step did not catch) is an
:class:`~fgloc.base.errors.EstimationError` naming the step and why.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable

from fgloc.base.errors import EstimationError

Progress = Callable[[str, float], None]

_PROGRESS_STEP = 0.01  # fraction: finer progress is not sent to the parent


def _serve_job(job_path: str, channel: int) -> int:
    """A child's whole life: read the job, load the flight, run the step, pickle its result."""
    with open(channel, "w", buffering=1) as parent:
        sent: dict[str, float] = {}

        def report(stage: str, fraction: float) -> None:
            if fraction in (0.0, 1.0) or fraction - sent.get(stage, -1.0) >= _PROGRESS_STEP:
                sent[stage] = fraction
                parent.write(f"progress\t{stage}\t{float(fraction)!r}\n")

        try:
            with open(job_path, "rb") as stream:
                path = pickle.load(stream)
                sys.path[:] = path  # the parent's, before the step's module is unpickled
                directory, truth, step, args, result_path = pickle.load(stream)
            from fgloc.base.flight import load_flight

            result = step(load_flight(Path(directory), truth=truth), *args, report)
            with open(result_path, "wb") as stream:
                pickle.dump(result, stream, protocol=pickle.HIGHEST_PROTOCOL)
        except BaseException as error:  # noqa: BLE001  the parent says what failed; a traceback here would go nowhere
            first = " ".join((str(error).strip().splitlines() or [""])[:1])
            parent.write(f"error\t{type(error).__name__}: {first}\n" if first else f"error\t{type(error).__name__}\n")
            return 1
        parent.write("done\n")
    return 0


def run_isolated(step: Callable, directory: Path | str, args: tuple, scratch: Path | str, report: Progress | None = None,
                 truth: bool = False, label: str | None = None) -> Any:
    """``step(load_flight(directory, truth=truth), *args, report)`` in a child process; its result.

    ``scratch``: an existing folder for the job and result files (removed when done; put it on the
    output's disk, not in a RAM-backed /tmp). POSIX only: the progress pipe is passed to the child
    as a file descriptor. ``report(stage, fraction)`` receives the step's
    progress. Raises :class:`EstimationError` when the child ends without a result."""
    name = label or getattr(step, "__name__", "step")
    report = report or (lambda stage, fraction: None)
    files = []
    for suffix in (".job", ".result"):
        handle, path = tempfile.mkstemp(prefix=f".{name}.", suffix=suffix, dir=scratch)
        os.close(handle)
        files.append(path)
    job_path, result_path = files
    try:
        with open(job_path, "wb") as stream:
            pickle.dump(list(sys.path), stream)
            pickle.dump((str(directory), truth, step, args, result_path), stream, protocol=pickle.HIGHEST_PROTOCOL)
        read_end, write_end = os.pipe()
        try:
            process = subprocess.Popen([sys.executable, "-m", "fgloc.app.isolation", job_path, str(write_end)],
                                       pass_fds=(write_end,), env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
        finally:
            os.close(write_end)
        outcome = None
        try:
            with open(read_end, "r") as lines:
                for line in lines:
                    kind, _, rest = line.rstrip("\n").partition("\t")
                    if kind == "progress":
                        stage, _, fraction = rest.rpartition("\t")
                        report(stage, float(fraction))
                    else:
                        outcome = (kind, rest)
            code = process.wait()
        finally:
            if process.poll() is None:  # the parent was interrupted: the child must not outlive it
                process.kill()
                process.wait()
        if outcome is None or outcome[0] != "done" or code != 0:
            why = outcome[1] if outcome is not None and outcome[0] == "error" else f"its process ended with exit code {code} and no result"
            raise EstimationError(f"{name}: {why}")
        with open(result_path, "rb") as stream:
            return pickle.load(stream)
    finally:
        for path in files:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)


def run_here(step: Callable, flight, args: tuple, report: Progress | None = None) -> Any:
    """``step(flight, *args, report)`` in this process, on a flight already loaded."""
    return step(flight, *args, report or (lambda stage, fraction: None))


if __name__ == "__main__":
    raise SystemExit(_serve_job(sys.argv[1], int(sys.argv[2])))
