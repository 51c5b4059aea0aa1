"""Speed and fidelity of ``fgloc export --at``: the bird's estimate at a magnetometer's sample times.

A flight2 flight (seeded, conic level) is filtered (UKF) and smoothed (batch); then, for each
estimate:

* speed: :func:`fgloc.base.flight.survey.samples_at` (interpolation, flags, lever arm) on 1 kHz
  times over the flight and on 1 M times, best of the repeats (samples per second), the CSV text
  of the 1 kHz samples, and the whole ``fgloc export --at`` command as a subprocess (reading,
  the flight for the outage flags, writing);
* fidelity against the truth at its 200 Hz times, which no estimator sample sits on: RMS z-score
  per axis between the estimator's rows against at them, and the position error of the motion
  interpolation against linear interpolation, on the estimate and on the truth thinned to 10 Hz.

    .venv/bin/python benchmarks/bench_export.py [--duration 30] [--seed 2] [--repeats 3]

Writes ``benchmarks/results/export.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fgloc.base.flight import Interpolation, load_flight, read_trajectory  # noqa: E402
from fgloc.base.flight.exchange import csv_text  # noqa: E402
from fgloc.base.flight.survey import samples_at  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = ROOT / "benchmarks" / "results" / "export.json"
AXES = ("east", "north", "up")
FGLOC = ROOT / ".venv" / "bin" / "fgloc"


def best(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def z_spread(estimate, truth, settle: float) -> tuple[list[float], list[float]]:
    """RMS z-score per axis at the truth's times between the rows, and at the rows."""
    inside = (truth.t >= estimate.t[0] + settle) & (truth.t <= estimate.t[-1])
    resampled = samples_at(estimate, truth.t[inside]).trajectory
    between = (resampled.position - truth.position[inside]) / np.column_stack([resampled.std[a] for a in AXES])
    rows = estimate.t >= estimate.t[0] + settle
    own = (estimate.position[rows] - truth.at(estimate.t[rows]).position) / np.column_stack([estimate.std[a][rows] for a in AXES])
    return np.sqrt(np.mean(between**2, axis=0)).tolist(), np.sqrt(np.mean(own**2, axis=0)).tolist()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_export_"))
    flight_dir = work / "flight"
    subprocess.run([str(FGLOC), "simulate", "--scenario", "flight2", "--seed", str(args.seed), "--duration", str(args.duration), "--out", str(flight_dir)], check=True)
    subprocess.run([str(FGLOC), "filter", str(flight_dir), "--out", str(work / "ukf")], check=True)
    subprocess.run([str(FGLOC), "smooth", str(flight_dir), "--method", "batch", "--out", str(work / "batch")], check=True)
    flight = load_flight(flight_dir)
    truth = flight.truth
    thinned = truth.at(truth.t[::20])
    inside = truth.t <= thinned.t[-1]
    truth_motion = float(np.abs(thinned.at(truth.t[inside], Interpolation.MOTION).position - truth.position[inside]).max())
    truth_linear = float(np.abs(thinned.at(truth.t[inside]).position - truth.position[inside]).max())
    rows = []
    for method in ("ukf", "batch"):
        estimate = read_trajectory(work / method / "estimate.csv")
        khz = np.arange(estimate.t[0], estimate.t[-1], 1e-3)
        million = np.sort(np.random.default_rng(0).uniform(estimate.t[0], estimate.t[-1], 1_000_000))
        samples_at(estimate, khz[:10])  # compile (or load) the numba kernels outside the timing
        khz_s = best(lambda: samples_at(estimate, khz, lever_arm=np.array([0.0, 0.0, -0.1])), args.repeats)
        million_s = best(lambda: samples_at(estimate, million), args.repeats)
        samples = samples_at(estimate, khz)
        csv_s = best(lambda: csv_text(samples), 1)
        pd.DataFrame({"t": khz}).to_csv(work / "mag.csv", index=False, float_format="%.6f")
        start = time.perf_counter()
        subprocess.run([str(FGLOC), "export", str(work / method), "--format", "csv", "--at", str(work / "mag.csv"), "--flight", str(flight_dir),
                        "--out", str(work / f"{method}_mag.csv"), "--force"], check=True, capture_output=True)
        command_s = time.perf_counter() - start
        between, own = z_spread(estimate, truth, settle=3.0)
        span = (truth.t >= estimate.t[0]) & (truth.t <= estimate.t[-1])
        motion = estimate.at(truth.t[span], Interpolation.MOTION)
        linear = estimate.at(truth.t[span])
        rmse = lambda p: np.sqrt(np.mean((p - truth.position[span]) ** 2, axis=0)).tolist()  # noqa: E731
        rows.append({
            "method": method, "estimate_rows": len(estimate), "estimate_rate_hz": float((len(estimate) - 1) / (estimate.t[-1] - estimate.t[0])),
            "khz_samples": len(khz), "khz_seconds": khz_s, "khz_samples_per_s": len(khz) / khz_s,
            "million_seconds": million_s, "million_samples_per_s": 1e6 / million_s,
            "csv_seconds": csv_s, "csv_rows_per_s": len(khz) / csv_s, "command_seconds": command_s,
            "z_rms_between_rows": between, "z_rms_at_rows": own,
            "rmse_motion_m": rmse(motion.position), "rmse_linear_m": rmse(linear.position),
        })
    report = {
        "flight": {"scenario": "flight2", "seed": args.seed, "duration_s": args.duration},
        "repeats": args.repeats,
        "truth_thinned_10hz_max_error_m": {"motion": truth_motion, "linear": truth_linear},
        "rows": rows,
        "provenance": provenance(),
    }
    RESULTS.write_text(json.dumps(report, indent=2) + "\n")
    print(f"{'method':<6} {'rows':>6} {'1 kHz samples/s':>16} {'1 M samples/s':>14} {'CSV rows/s':>11} {'command s':>9}  z RMS between / at rows (E N U)")
    for r in rows:
        z = " ".join(f"{v:.2f}" for v in r["z_rms_between_rows"]) + " / " + " ".join(f"{v:.2f}" for v in r["z_rms_at_rows"])
        print(f"{r['method']:<6} {r['estimate_rows']:>6} {r['khz_samples_per_s']:>16.3g} {r['million_samples_per_s']:>14.3g} {r['csv_rows_per_s']:>11.3g} "
              f"{r['command_seconds']:>9.1f}  {z}")
    print(f"truth thinned to 10 Hz, max position error: motion {1e3 * truth_motion:.4f} mm, linear {1e3 * truth_linear:.3f} mm")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
