"""The batch smoother's speed against a baseline checkout, interleaved on one flight.

    .venv/bin/python benchmarks/bench_batch_speed.py --flight FLIGHT_DIR --baseline CHECKOUT [--baseline-commit REV] [--repeats 2]
        [--out benchmarks/results/batch_speed.json]

CHECKOUT is an older tree of the project (``git archive <commit> | tar -x -C DIR``). Each pair runs
the batch (``run_smoother(flight, BATCH)``, default options: one window up to 180 s) under the
baseline, then under this checkout, each in a fresh process after a warm-up run
(:func:`interleave.stage_cpu`), so both see the machine's load of the same minutes; the ratio of
the best CPU times is the speed-up. On a loaded machine absolute CPU times are inflated, the ratio
much less.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from interleave import interleaved  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from fgloc.base.flight import load_flight  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "batch_speed.json"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flight", type=Path, required=True, help="A saved flight directory (e.g. survey30 cut to 180 s).")
    parser.add_argument("--baseline", type=Path, required=True, help="The older checkout to compare against.")
    parser.add_argument("--baseline-commit", default=None, help="The commit the baseline was exported from (a git-archive tree has no git).")
    parser.add_argument("--repeats", type=int, default=2, help="Interleaved (baseline, current) pairs.")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    flight = load_flight(args.flight, truth=False)
    load = os.getloadavg()[0]
    timing = interleaved(args.baseline, ROOT, args.flight, "batch", args.repeats)
    if args.baseline_commit:
        timing["baseline"] = args.baseline_commit
    result = {"flight": f"{args.flight.parent.name}/{args.flight.name}", "duration_s": float(flight.end - flight.start), "stage": "batch",
              "load_before": load, "load_after": os.getloadavg()[0], **timing,
              "measurement": "CPU (user + sys) of the second of two runs in a fresh process per checkout, pairs interleaved",
              "provenance": provenance()}
    atomic_write_text(args.out, json.dumps(result, indent=1) + "\n")
    print(f"batch {result['duration_s']:.0f} s: baseline {timing['best_baseline_cpu_s']:.2f} s, current "
          f"{timing['best_current_cpu_s']:.2f} s CPU (best of {args.repeats}): x{timing['ratio_of_best']:.2f}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
