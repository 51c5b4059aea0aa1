"""Where and when a benchmark result was measured, recorded in every ``benchmarks/results/*.json``.

A timing or an accuracy figure means little without the code it was measured on and the machine
that ran it, so every benchmark script adds ``"provenance": provenance()`` to the JSON it writes:

    {"commit": "<git describe --always --dirty>",
     "machine": {"cores": ..., "cpu": "<model name from /proc/cpuinfo>", "platform": ..., "python": ...},
     "date": "<ISO 8601, UTC>"}

Scripts that merge into an existing file (a scenario replaced, peers added) pass the file's earlier
provenance as ``previous``: it is kept under ``"previous"``, because the untouched entries were
measured then, not now. ``docs/results.md`` (``make results``) prints these fields beside each table.
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def git_commit() -> str:
    """``git describe --always --dirty`` of the repository, or "unknown" outside a git checkout."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True, text=True, check=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def cpu_model() -> str:
    """The first ``model name`` of /proc/cpuinfo (Linux), else ``platform.processor()``."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict:
    return {"cores": os.cpu_count(), "cpu": cpu_model(), "platform": platform.platform(), "python": platform.python_version()}


def provenance(previous: dict | None = None) -> dict:
    """The commit, machine and UTC date of a result written now (``previous``: see the module doc)."""
    record = {
        "commit": git_commit(),
        "machine": machine(),
        "date": datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat(),
    }
    if previous:
        record["previous"] = previous
    return record
