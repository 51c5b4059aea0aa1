"""Speed of the paper's UKF on Lie groups (fgloc.estimation.ukf) on a full-length simulated flight.

A 180 s flight2 (200 Hz bird IMU, 30 Hz camera, two markers) is simulated at conic level (seeded),
then filtered end to end (fix extraction from conics included) a few times. Reports wall-clock and
process CPU time (user + sys), the real-time factor (flight seconds per second of filtering; the
target is >= 50, issue 20) and the work done (epochs, updates), and a cProfile breakdown of one run
(updates, propagation, the fix front end, the heading alignment, the schedule). The machine is
shared by several developers: wall times are noisy, the CPU time and the best of the repeats are
the more faithful numbers.

``--baseline DIR`` (a checkout of an older commit, e.g. ``git archive <commit> | tar -x -C DIR``)
also times that code on the same flight, interleaved with the current code run for run (each in
its own process, the flight loaded from disk, one warm-up run then a timed one), so that both see
the same load and their ratio is fair on a shared machine.

    .venv/bin/python benchmarks/bench_ukf.py [--duration 180] [--repeats 3] [--flight DIR] [--baseline DIR]

Writes ``benchmarks/results/ukf.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fgloc.base.atomic import atomic_write_text  # noqa: E402
from fgloc.base.flight import load_flight, save_flight  # noqa: E402
from fgloc.estimation.ukf import FilterMethod, run_filter  # noqa: E402
from bench_fixed_lag import cpu_seconds  # noqa: E402
from interleave import interleaved, ukf_profile, ukf_profile_in  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = ROOT / "benchmarks" / "results" / "ukf.json"
TARGET = 50.0

def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=180.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--flight", type=Path, default=None, help="existing flight directory (skips simulation)")
    parser.add_argument("--baseline", type=Path, default=None, help="checkout of older code to time interleaved with this one")
    parser.add_argument("--no-profile", action="store_true")
    args = parser.parse_args()
    if args.flight is None:
        from fgloc.sim import load_scenario, simulate

        simulation = simulate(load_scenario("flight2"), seed=args.seed, duration=args.duration)
        directory = Path(tempfile.mkdtemp(prefix="bench_ukf_")) / "flight"
        save_flight(simulation.flight, directory)
    else:
        directory = args.flight
    flight = load_flight(directory)
    duration = flight.end - flight.start
    run_filter(flight, FilterMethod.UKF)  # compiled kernels loaded (numba cache) before timing
    runs = []
    for _ in range(args.repeats):
        wall, cpu = time.perf_counter(), cpu_seconds()
        result = run_filter(flight, FilterMethod.UKF)
        runs.append({"wall_s": time.perf_counter() - wall, "cpu_s": cpu_seconds() - cpu})
    best_wall = min(r["wall_s"] for r in runs)
    best_cpu = min(r["cpu_s"] for r in runs)
    load_average = os.getloadavg()
    report = {
        # Provenance from flight.yaml rather than the (temporary, machine-specific) folder.
        "flight": {k: flight.config.metadata.get(k) for k in ("scenario", "seed", "perfect")},
        "flight_duration_s": duration,
        "imu_rate_hz": float(flight.config.imu.rate),
        "imu_samples": len(flight.imu),
        "conics": len(flight.conics),
        "fixes_used": result.used["fiducial"],
        "updates": len(result.updates),
        "output_samples": len(result.trajectory),
        "runs": runs,
        "best_wall_s": best_wall,
        "best_cpu_s": best_cpu,
        "realtime_factor_wall": duration / best_wall,
        "realtime_factor_cpu": duration / best_cpu,
        "target_realtime_factor": TARGET,
        "load_average_1_5_15": list(load_average),
        "note": "shared 2-core machine; wall times are noisy",
    }
    if not args.no_profile:
        report["profile"] = ukf_profile(flight)
    if args.baseline is not None:
        report["interleaved"] = interleaved(args.baseline, ROOT, directory, "ukf", args.repeats)
        if not args.no_profile:
            report["baseline_profile"] = ukf_profile_in(args.baseline, directory)
    report["provenance"] = provenance()
    atomic_write_text(RESULTS, json.dumps(report, indent=2) + "\n")
    print(f"UKF on Lie groups, {duration:.0f} s flight, {flight.config.imu.rate:.0f} Hz IMU, {len(flight.conics)} conics "
          f"(load average {load_average[0]:.1f})")
    print(f"{'run':>4} {'wall (s)':>9} {'cpu (s)':>8} {'x real time (CPU)':>18}")
    for k, run in enumerate(runs):
        print(f"{k:>4} {run['wall_s']:9.2f} {run['cpu_s']:8.2f} {duration / run['cpu_s']:18.1f}")
    print(f"best: {best_wall:.2f} s wall, {best_cpu:.2f} s CPU ({duration / best_cpu:.1f}x real time); target >= {TARGET:.0f}x")
    if "profile" in report:
        p = report["profile"]
        print(f"profile ({p['profiled_total_seconds']:.1f} s under cProfile):")
        for name, share in sorted(p["shares"].items(), key=lambda item: -item[1]):
            print(f"  {name:18s} {100 * share:5.1f} %  {p['seconds'][name]:6.2f} s")
    if "baseline_profile" in report:
        p = report["baseline_profile"]
        print(f"baseline profile ({p['profiled_total_seconds']:.1f} s under cProfile):")
        for name, share in sorted(p["shares"].items(), key=lambda item: -item[1]):
            print(f"  {name:18s} {100 * share:5.1f} %  {p['seconds'][name]:6.2f} s")
    if "interleaved" in report:
        i = report["interleaved"]
        print(f"interleaved best: baseline {i['best_baseline_cpu_s']:.2f} s, current {i['best_current_cpu_s']:.2f} s CPU: x{i['ratio_of_best']:.2f}")
    print(f"-> {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
