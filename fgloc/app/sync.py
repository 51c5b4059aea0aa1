"""``fgloc sync DIR --out OUT``: the flight with its camera clock aligned to the IMU's.

The offset comes from :func:`fgloc.estimation.sync.estimate_time_offset`. The flight format's
contract is that frame times are already corrected (``t_common = t_camera + camera.time_offset``),
so the aligned flight adds the offset to the ``t`` of frames.csv, conics.csv and truth_conics.csv
and to ``camera.time_offset`` in flight.yaml (with the estimate under ``metadata.sync``); every
other value and file is carried over unchanged (media hard-linked where the disk allows, else
copied). The input directory is never modified; OUT is written atomically.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pandas as pd
import yaml

from fgloc.base.atomic import OUTPUT_MARKER, OutputKind, atomic_directory, atomic_write_csv, atomic_write_text
from fgloc.base.flight import CONICS_CSV, FLIGHT_YAML, FRAMES_CSV, TRUTH_CONICS_CSV, load_flight
from fgloc.estimation.sync import SyncOptions, SyncResult, estimate_time_offset

SHIFTED = (FRAMES_CSV, CONICS_CSV, TRUTH_CONICS_CSV)


def _link_or_copy(source: str, target: str) -> None:
    try:
        os.link(source, target)
    except OSError:
        shutil.copy2(source, target)


def write_aligned(directory: Path, out: Path, result: SyncResult, force: bool = False) -> None:
    """OUT = DIR with the offset applied (module doc)."""
    with atomic_directory(out, OutputKind.FLIGHT, force=force) as temporary:
        for entry in sorted(directory.iterdir()):
            if entry.name == OUTPUT_MARKER or entry.name.startswith("."):
                continue
            target = temporary / entry.name
            if entry.name == FLIGHT_YAML:
                data = yaml.safe_load(entry.read_text())
                camera = data["camera"]
                camera["time_offset"] = float(camera.get("time_offset", 0.0)) + result.offset
                data.setdefault("metadata", {})["sync"] = {
                    "offset": result.offset, "std": result.std, "contrast": result.contrast, "halves": list(result.halves),
                    "pairs": result.pairs, "confident": result.confident,
                }
                atomic_write_text(target, yaml.safe_dump(data, sort_keys=False))
            elif entry.name in SHIFTED and entry.is_file():
                table = pd.read_csv(entry)
                table["t"] = table["t"] + result.offset
                atomic_write_csv(target, table)
            elif entry.is_dir():
                shutil.copytree(entry, target, copy_function=_link_or_copy)
            else:
                _link_or_copy(str(entry), str(target))
        load_flight(temporary)


def run_sync(directory: Path | str, out: Path | str, options: SyncOptions = SyncOptions(), force: bool = False) -> SyncResult:
    """Estimate the offset of the flight in ``directory`` and write the aligned flight to ``out``."""
    directory = Path(directory)
    result = estimate_time_offset(load_flight(directory), options)
    write_aligned(directory, Path(out), result, force)
    return result
