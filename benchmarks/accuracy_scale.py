"""Accuracy at 30 minutes against the 180 s flight, as a statement over seeds (issue 20).

    .venv/bin/python benchmarks/accuracy_scale.py [--seeds 1,2,3,4,5,6] [--duration 180] [--scenario survey30]
        [--scale benchmarks/results/scale.json] [--cache /tmp/fgloc_accuracy_scale]

"Accuracy per axis no worse than on the 180 s flight": one 180 s flight's RMSE is one draw, so the
short flight is simulated with several seeds (survey30 cut to ``--duration``: flight2's pattern)
and filtered and smoothed (UKF, batch; each in-process on the saved flight, as ``fgloc filter`` and
``fgloc smooth`` run them). Per method and axis the 30-minute RMSE (scale.json's rows of the
longest flight) is set against the seeds' mean and standard deviation and their one-sided 95 %
prediction bound for one more flight, ``mean + t(0.95, n-1) sd sqrt(1 + 1/n)``: the 30-minute
figure is "no worse" when it lies at or below it. The flights are cached under ``--cache``.
Writes ``benchmarks/results/accuracy_scale.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import t as student

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evaluation.metrics import rmse  # noqa: E402
from provenance import provenance  # noqa: E402
from fgloc.base.flight import TRUTH_CSV, load_flight  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
AXES = ("east", "north", "up")
METHODS = ("ukf", "batch")


def run(flight, method: str):
    """The method's estimate of ``flight`` (truth not read by the estimators)."""
    if method == "ukf":
        from fgloc.estimation.ukf import FilterMethod, run_filter

        return run_filter(flight, FilterMethod.UKF).trajectory
    from fgloc.estimation.smoothing import SmootherMethod, run_smoother

    return run_smoother(flight, SmootherMethod.BATCH).trajectory


def prediction_bound(values: list[float], probability: float = 0.95) -> float:
    """One-sided upper prediction bound for one more draw from the seeds' distribution."""
    n = len(values)
    return float(np.mean(values) + student.ppf(probability, n - 1) * np.std(values, ddof=1) * np.sqrt(1.0 + 1.0 / n))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1,2,3,4,5,6")
    parser.add_argument("--duration", type=float, default=180.0)
    parser.add_argument("--scenario", default="survey30")
    parser.add_argument("--scale", type=Path, default=RESULTS / "scale.json", help="bench_scale.py's JSON with the long flight's rows.")
    parser.add_argument("--cache", type=Path, default=Path("/tmp/fgloc_accuracy_scale"))
    parser.add_argument("--out", type=Path, default=RESULTS / "accuracy_scale.json")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    from fgloc.sim import simulate

    runs = []
    for seed in seeds:
        directory = args.cache / f"{args.scenario}_{args.duration:g}s_seed{seed}"
        if not (directory / TRUTH_CSV).is_file():
            simulate(args.scenario, seed=seed, duration=args.duration).save(directory)
        flight = load_flight(directory)
        for method in METHODS:
            start = time.process_time()
            error = rmse(run(flight, method), flight.truth)
            runs.append({"seed": seed, "method": method, "rmse_m": dict(zip(AXES, map(float, error))), "cpu_s": time.process_time() - start})
            print(f"seed {seed:3d} {method:6s} RMSE E/N/U " + " / ".join(f"{100 * v:.2f}" for v in error) + " cm", flush=True)
    scale = json.loads(args.scale.read_text())
    longest = max(r["duration_s"] for r in scale["rows"] if r["stage"] in METHODS)
    long_rows = {r["stage"]: r for r in scale["rows"] if r["stage"] in METHODS and r["duration_s"] == longest and r.get("rmse_m")}
    verdicts = {}
    for method in METHODS:
        verdicts[method] = {}
        for axis in AXES:
            values = [r["rmse_m"][axis] for r in runs if r["method"] == method]
            long = long_rows[method]["rmse_m"][axis] if method in long_rows else None
            bound = prediction_bound(values)
            verdicts[method][axis] = {"short_mean_m": float(np.mean(values)), "short_sd_m": float(np.std(values, ddof=1)),
                                      "short_min_m": min(values), "short_max_m": max(values), "prediction_bound_95_m": bound,
                                      "long_m": long, "no_worse": None if long is None else bool(long <= bound)}
    result = {"scenario": args.scenario, "short_duration_s": args.duration, "seeds": seeds, "long_duration_s": longest,
              "long_rows": {m: {"commit": r.get("commit"), "seed": scale.get("seed")} for m, r in long_rows.items()},
              "runs": runs, "verdicts": verdicts,
              "rule": "the long flight's RMSE per axis at or below the seeds' one-sided 95 % prediction bound for one more short flight",
              "provenance": provenance()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"\n{'method':6s} {'axis':6s} {f'{args.duration:g} s mean +- sd (cm)':>22s} {'95% bound':>10s} {'30 min':>8s}  no worse")
    for method, per_axis in verdicts.items():
        for axis, v in per_axis.items():
            long = "-" if v["long_m"] is None else f"{100 * v['long_m']:.2f}"
            print(f"{method:6s} {axis:6s} {100 * v['short_mean_m']:14.2f} +- {100 * v['short_sd_m']:.2f} {100 * v['prediction_bound_95_m']:10.2f} {long:>8s}  {v['no_worse']}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
