"""Speed of the paper's UKF on Lie groups (fgloc.estimation.ukf) on a full-length simulated flight.

A 180 s flight2 (200 Hz bird IMU, 30 Hz camera, two markers) is simulated at conic level (seeded),
then filtered end to end (fix extraction from conics included) a few times. Reports wall-clock and
process CPU time, the real-time factor (flight seconds per second of filtering; the target is
>= 20) and the work done (epochs, updates). The machine is shared by several developers: wall times
are noisy, the CPU time and the best of the repeats are the more faithful numbers.

    .venv/bin/python benchmarks/bench_ukf.py [--duration 180] [--repeats 3] [--flight DIR]

Writes ``benchmarks/results/ukf.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fgloc.base.flight import load_flight, save_flight  # noqa: E402
from fgloc.estimation.ukf import FilterMethod, run_filter  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = ROOT / "benchmarks" / "results" / "ukf.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=180.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--flight", type=Path, default=None, help="existing flight directory (skips simulation)")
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
    runs = []
    for _ in range(args.repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        result = run_filter(flight, FilterMethod.UKF)
        runs.append({"wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu})
    best_wall = min(r["wall_s"] for r in runs)
    best_cpu = min(r["cpu_s"] for r in runs)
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
        "target_realtime_factor": 20.0,
        "note": "shared 2-core machine; wall times are noisy",
        "provenance": provenance(),
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(report, indent=2))
    print(f"UKF on Lie groups, {duration:.0f} s flight, {flight.config.imu.rate:.0f} Hz IMU, {len(flight.conics)} conics")
    print(f"{'run':>4} {'wall (s)':>9} {'cpu (s)':>8} {'x real time (wall)':>19}")
    for k, run in enumerate(runs):
        print(f"{k:>4} {run['wall_s']:9.2f} {run['cpu_s']:8.2f} {duration / run['wall_s']:19.1f}")
    print(f"best: {best_wall:.2f} s wall ({duration / best_wall:.1f}x real time), {best_cpu:.2f} s CPU "
          f"({duration / best_cpu:.1f}x); target >= 20x -> {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
