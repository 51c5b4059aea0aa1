"""Simulator benchmark: wall time of a conic-level flight2 (180 s) and what it produced.

Run: ``.venv/bin/python benchmarks/bench_sim.py [--scenario flight2] [--repeat 1]``. Prints a table
and writes ``benchmarks/results/sim.json`` (one entry per scenario). Target: simulate() of flight2 in at most 15 s on one
core. Timings on a shared machine are noisy: the JSON records every repeat.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fgloc.base.flight import Ring
from fgloc.base.geometry.conics import circle_poses_from_conic, coefficients_to_matrix, pixel_to_normalized_conic
from fgloc.sim import simulate, write_simulation_files
from fgloc.sim.world import circles_in_camera
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = Path(__file__).resolve().parent / "results" / "sim.json"


def _circle_pose_errors(sim, stride: int = 10) -> np.ndarray:
    """Centre error (m) of the circle pose from each `stride`-th measured outer conic."""
    world, conics = sim.world, sim.flight.conics
    camera = world.config.camera.model
    errors = []
    for r in np.flatnonzero(conics.ring == Ring.OUTER.value)[::stride]:
        marker_id = int(conics.marker[r])
        t = world.exposure_time(float(conics.t[r]))
        for _ in range(2):
            circle = next(c for c in circles_in_camera(world, t) if c.marker == marker_id and c.ring is Ring.OUTER)
            t = world.exposure_time(float(conics.t[r]), camera.project(circle.center, distorted=True)[0, 1])
        circle = next(c for c in circles_in_camera(world, t) if c.marker == marker_id and c.ring is Ring.OUTER)
        Q = pixel_to_normalized_conic(coefficients_to_matrix(conics.coefficients[r]), camera.K)
        errors.append(min(np.linalg.norm(p.center - circle.center) for p in circle_poses_from_conic(Q, circle.radius)))
    return np.array(errors)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="flight2")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--seed", type=int, default=None)
    args = parser.parse_args()

    runs = []
    for _ in range(args.repeat):
        start, cpu = time.perf_counter(), time.process_time()
        sim = simulate(args.scenario, seed=args.seed)
        simulate_s, simulate_cpu_s = time.perf_counter() - start, time.process_time() - cpu
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            write_simulation_files(sim, folder)
            write_s = time.perf_counter() - start
        runs.append({"simulate_s": simulate_s, "simulate_cpu_s": simulate_cpu_s, "write_s": write_s})

    flight = sim.flight
    errors = _circle_pose_errors(sim)
    truth = flight.truth
    result = {
        "scenario": args.scenario,
        "seed": sim.seed,
        "duration_s": sim.scenario.duration,
        "runs": runs,
        "simulate_s_best": min(r["simulate_s"] for r in runs),
        "simulate_cpu_s_best": min(r["simulate_cpu_s"] for r in runs),
        "write_s_best": min(r["write_s"] for r in runs),
        "target_simulate_s": 15.0,
        "dynamics_rate_hz": sim.scenario.dynamics_rate,
        "rows": {
            "imu": len(flight.imu),
            "master": len(flight.master),
            "ahrs": len(flight.ahrs),
            "frames": len(flight.frames),
            "conics": len(flight.conics),
        },
        "marker_visibility": {str(k): float(v.mean()) for k, v in sim.visible.items()},
        "swing_deg": {"max": float(np.degrees(truth.columns["swing"].max())), "rms": float(np.degrees(np.sqrt(np.mean(truth.columns["swing"] ** 2))))},
        "uav_speed_max_m_s": float(np.linalg.norm(sim.path.position(flight.master.t, 1), axis=1).max()),
        "uav_bank_max_deg": float(np.degrees(sim.path.bank_angles(flight.master.t).max())),
        "outer_circle_centre_error_m": {
            "median": float(np.median(errors)),
            "p95": float(np.percentile(errors, 95)),
            "n": int(len(errors)),
        },
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "note": "wall-clock on a shared 2-core machine; other developers' jobs add noise",
        # per scenario: an entry not rerun keeps the provenance of its own run
        "provenance": provenance(),
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    # One entry per scenario; re-running a scenario replaces its entry only.
    try:
        previous = json.loads(RESULTS.read_text())
        if not isinstance(previous, dict) or "scenario" in previous:
            previous = {}
    except (OSError, ValueError):
        previous = {}
    previous[args.scenario] = result
    RESULTS.write_text(json.dumps(previous, indent=2, sort_keys=True) + "\n")

    print(f"{'scenario':<28}{args.scenario}")
    print(f"{'simulated duration (s)':<28}{sim.scenario.duration:.0f}")
    all_runs = ", ".join(f"{r['simulate_s']:.2f}" for r in runs)
    print(f"{'simulate() wall (s)':<28}{result['simulate_s_best']:.2f}   (target <= 15; runs: {all_runs})")
    print(f"{'simulate() CPU (s)':<28}{result['simulate_cpu_s_best']:.2f}   (process time: less sensitive to other jobs)")
    print(f"{'write files wall (s)':<28}{result['write_s_best']:.2f}")
    print(f"{'frames / conics':<28}{len(flight.frames)} / {len(flight.conics)}")
    print(f"{'marker visibility':<28}" + ", ".join(f"{k}: {100 * v:.1f} %" for k, v in result["marker_visibility"].items()))
    print(f"{'swing max / rms (deg)':<28}{result['swing_deg']['max']:.1f} / {result['swing_deg']['rms']:.1f}")
    print(f"{'UAV speed max (m/s)':<28}{result['uav_speed_max_m_s']:.2f}")
    print(f"{'UAV bank max (deg)':<28}{result['uav_bank_max_deg']:.1f}")
    print(f"{'circle centre err med/p95':<28}{100 * result['outer_circle_centre_error_m']['median']:.2f} / {100 * result['outer_circle_centre_error_m']['p95']:.2f} cm (one outer conic)")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
