"""What ``fgloc vision --overlay`` costs: a rendered flight2 (seeded, video) through the vision
pipeline twice, without and with the overlay (every 10th frame drawn), as subprocesses. Records the
overlay video's and the contact sheet's sizes, the overlay's own drawing time as the command
reports it, and both commands' wall times (a shared machine: the difference is noisy, the drawing
time the steadier figure). Keeps the contact sheet in ``benchmarks/results/``.

    .venv/bin/python benchmarks/bench_overlay.py [--duration 20] [--seed 2] [--every 10]

Writes ``benchmarks/results/overlay.json`` and ``benchmarks/results/overlay_contact_sheet.jpg``.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = ROOT / "benchmarks" / "results" / "overlay.json"
SHEET = ROOT / "benchmarks" / "results" / "overlay_contact_sheet.jpg"
FGLOC = ROOT / ".venv" / "bin" / "fgloc"


def timed(*args: str) -> tuple[float, str]:
    start = time.perf_counter()
    run = subprocess.run([str(FGLOC), *args], capture_output=True, text=True, check=True)
    return time.perf_counter() - start, " ".join((run.stdout + run.stderr).split())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--every", type=int, default=10)
    args = parser.parse_args()
    flight = Path(tempfile.mkdtemp(prefix="bench_overlay_")) / "flight"
    render_s, _ = timed("simulate", "--scenario", "flight2", "--seed", str(args.seed), "--duration", str(args.duration), "--render", "--out", str(flight))
    plain_s, _ = timed("vision", str(flight))
    overlay_s, output = timed("vision", str(flight), "--overlay", "--overlay-every", str(args.every))
    drawn = re.search(r"(\d+) overlay frames, ([0-9.]+) MB, ([0-9.]+) s added", output)
    video, sheet = flight / "vision_overlay.mp4", flight / "vision_contact_sheet.jpg"
    shutil.copy(sheet, SHEET)
    frames = len((flight / "frames.csv").read_text().splitlines()) - 1
    report = {
        "flight": {"scenario": "flight2", "seed": args.seed, "duration_s": args.duration, "frames": frames},
        "every": args.every,
        "render_s": render_s,
        "vision_s": plain_s,
        "vision_with_overlay_s": overlay_s,
        "overlay_frames": int(drawn.group(1)) if drawn else None,
        "overlay_drawing_s": float(drawn.group(3)) if drawn else None,
        "video_bytes": video.stat().st_size,
        "sheet_bytes": sheet.stat().st_size,
        "provenance": provenance(),
    }
    RESULTS.write_text(json.dumps(report, indent=2) + "\n")
    print(f"{frames} frames; vision {plain_s:.1f} s, with overlay {overlay_s:.1f} s; overlay {report['overlay_frames']} frames drawn in "
          f"{report['overlay_drawing_s']} s; video {report['video_bytes'] / 1e6:.2f} MB, contact sheet {report['sheet_bytes'] / 1e6:.2f} MB")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
