"""Filter-versus-smoother benchmark: `fgloc.app.pipeline.compare` on simulated flights (conic level).

Run: ``.venv/bin/python benchmarks/bench_compare.py [--scenario flight2] [--duration 180] [--seed S]``.
Prints the paper-format table and the summary per method (wall clock, CPU, x real time, RMSE,
RMSE/sqrt(CRB), NEES) and writes ``benchmarks/results/compare.json`` (one entry per scenario, the
report folder's summary.json content plus the machine). Timings on a shared machine are noisy; the
CPU column (process CPU time, all threads) is the steadier one.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console

from evaluation.comparison import SUMMARY_JSON
from fgloc.app.pipeline import compare, print_comparison
from fgloc.sim import simulate
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = Path(__file__).resolve().parent / "results" / "compare.json"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", action="append", help="flight1/2/3 (repeatable; default flight2)")
    parser.add_argument("--duration", type=float, default=None, help="s of flight (default: the scenario's)")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--measurement", default="position", choices=["position", "conic"])
    args = parser.parse_args()
    results = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {}
    console = Console()
    for scenario in args.scenario or ["flight2"]:
        with tempfile.TemporaryDirectory(prefix="bench-compare-") as work:
            started = time.perf_counter()
            simulation = simulate(scenario, seed=args.seed, duration=args.duration)
            simulation.save(Path(work) / "flight")
            result = compare(Path(work) / "flight", Path(work) / "report", measurement=args.measurement, use_video=False)
            wall = time.perf_counter() - started
            print_comparison(result, console)
            summary = json.loads((Path(work) / "report" / SUMMARY_JSON).read_text())
        flight = simulation.flight
        results[scenario] = {
            "seed": simulation.seed,
            "duration": flight.end - flight.start,
            "measurement": args.measurement,
            "total_wall_seconds": wall,
            "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count(),
                        "load_average": list(os.getloadavg())},
            "summary": summary,
            # per scenario: an entry not rerun keeps the provenance of its own run
            "provenance": provenance(),
        }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    console.print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
