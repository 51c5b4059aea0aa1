"""Clock-alignment benchmark: the camera-to-IMU offset found by ``fgloc sync`` on simulated flights
whose camera clock is off by 0.3-2 s (random sign), unknown to fgloc.

Run: ``.venv/bin/python benchmarks/bench_sync.py [--scenario flight2] [--seeds 0-9] [--duration 60]``.
Prints a table and writes ``benchmarks/results/sync.json``. Must show: every seed within one frame
period of the truth; the reported standard error checked by the z-scores of the errors.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from fgloc.estimation.sync import SyncOptions, estimate_time_offset
from fgloc.sim import simulate
from fgloc.sim.scenarios import load_scenario
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = Path(__file__).resolve().parent / "results" / "sync.json"
OFFSETS = (0.3, 2.0)


def _seeds(text: str) -> list[int]:
    first, _, last = text.partition("-")
    return list(range(int(first), int(last or first) + 1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="flight2")
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--duration", type=float, default=60.0)
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    scenario = dataclasses.replace(scenario, duration=args.duration, errors=dataclasses.replace(scenario.errors, time_offset=OFFSETS))
    options = SyncOptions()
    rows = []
    print(f"{'seed':>4} {'true (s)':>9} {'found (s)':>10} {'error (ms)':>10} {'std (ms)':>8} {'z':>6} {'contrast':>8} {'confident':>9} {'s':>5}")
    for seed in _seeds(args.seeds):
        simulation = simulate(scenario, seed=seed)
        start, cpu = time.perf_counter(), time.process_time()
        result = estimate_time_offset(simulation.flight, options)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        truth = simulation.hidden.time_offset
        error = result.offset - truth
        row = {"seed": seed, "true_offset_s": truth, "offset_s": result.offset, "error_s": error, "std_s": result.std,
               "z": error / result.std, "contrast": result.contrast, "halves_s": list(result.halves), "pairs": result.pairs,
               "confident": result.confident, "frame_period_s": result.frame_period,
               "within_frame": abs(error) < result.frame_period, "wall_s": wall, "cpu_s": cpu}
        rows.append(row)
        print(f"{seed:>4} {truth:>9.4f} {result.offset:>10.4f} {error * 1e3:>10.2f} {result.std * 1e3:>8.2f} {row['z']:>6.2f} "
              f"{result.contrast:>8.3f} {str(result.confident):>9} {wall:>5.1f}")
    z = np.array([r["z"] for r in rows])
    summary = {"seeds": len(rows), "within_frame": sum(r["within_frame"] for r in rows), "confident": sum(r["confident"] for r in rows),
               "max_abs_error_s": max(abs(r["error_s"]) for r in rows), "rms_z": float(np.sqrt(np.mean(z**2))),
               "share_abs_z_below_2": float(np.mean(np.abs(z) < 2.0))}
    print(f"within one frame: {summary['within_frame']} of {summary['seeds']}; max |error| {summary['max_abs_error_s'] * 1e3:.2f} ms; "
          f"RMS z {summary['rms_z']:.2f}; |z| < 2 in {100 * summary['share_abs_z_below_2']:.0f} %")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({
        "scenario": args.scenario, "duration_s": args.duration, "offset_range_s": list(OFFSETS), "options": dataclasses.asdict(options),
        "rows": rows, "summary": summary, "provenance": provenance(),
    }, indent=2) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
