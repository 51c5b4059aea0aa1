"""Filter against smoothers over many seeds: is the ordering batch <= fixed-lag <= UKF a property
of the estimators or of one realization?

Per-axis RMSE of one 100-180 s flight is dominated by draws that no estimator observes (the UAV's
GNSS/INS error, one rope length and camera offset per flight), so one seed decides an ordering by
chance at the millimetre level. This runs :func:`bench_smoothing.run_scenario` for every flight x
seed and reports, per axis, the mean RMSE of each method, the paired difference of each ordering
(mean and standard error over cases, the count of cases where it holds) and the same per flight.

    .venv/bin/python benchmarks/seeds_smoothing.py [--scenarios flight1,flight2,flight3]
        [--seeds default,11,12,13,21,22,23] [--methods ukf,fixed-lag,batch-position]
        [--lag 2.0] [--reuse bench_smoothing.json ...] [--out benchmarks/results/smoothing_seeds.json]

``--reuse`` takes cases (scenario, seed) from earlier ``bench_smoothing.py`` outputs instead of
running them again (only with the default lag). ``--lag`` (s) sets the fixed lag's window (the lag
study of the README: ``--seeds default,11,12 --lag 5 --methods ukf,fixed-lag --out ...``). RMSE in
metres; ``default`` is each scenario's own seed.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_smoothing import AXES, run_scenario  # noqa: E402
from fgloc.sim import load_scenario  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

ORDERINGS = (("batch-position", "fixed-lag"), ("fixed-lag", "ukf"), ("batch-position", "ukf"))


def _seed_value(name: str, seed: str) -> int:
    return load_scenario(name).seed if seed == "default" else int(seed)


def paired(cases: list[dict], better: str, worse: str) -> dict:
    """Mean and standard error (m) over cases of RMSE(better) - RMSE(worse) per axis, and how many
    cases have it <= 0 (the ordering holds)."""
    difference = np.array([np.subtract(c["methods"][better]["rmse"], c["methods"][worse]["rmse"]) for c in cases])
    n = len(difference)
    standard_error = difference.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.full(3, np.nan)
    return {
        "mean": difference.mean(axis=0).tolist(),
        "standard_error": standard_error.tolist(),
        "holds": (difference <= 0.0).sum(axis=0).tolist(),
        "cases": n,
    }


def summarize(cases: list[dict], methods: list[str]) -> dict:
    """Mean RMSE per method and axis and the paired orderings, over the cases given."""
    present = [m for m in methods if all(m in c["methods"] for c in cases)]
    return {
        "mean_rmse": {m: np.mean([c["methods"][m]["rmse"] for c in cases], axis=0).tolist() for m in present},
        "orderings": {f"{a} <= {b}": paired(cases, a, b) for a, b in ORDERINGS if a in present and b in present},
    }


def _print(summary: dict, title: str) -> None:
    print(f"\n{title}: mean RMSE (mm) {'/'.join(a[0].upper() for a in AXES)}")
    for method, values in summary["mean_rmse"].items():
        print(f"  {method:15s} " + " ".join(f"{1000 * v:6.1f}" for v in values))
    for name, o in summary["orderings"].items():
        cells = " ".join(f"{1000 * m:+5.1f}+-{1000 * s:3.1f} ({h}/{o['cases']})" for m, s, h in zip(o["mean"], o["standard_error"], o["holds"]))
        print(f"  {name:28s} {cells}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", default="flight1,flight2,flight3")
    parser.add_argument("--seeds", default="default,11,12,13,21,22,23")
    parser.add_argument("--methods", default="ukf,fixed-lag,batch-position")
    parser.add_argument("--lag", type=float, default=None, help="Fixed-lag window (s); default: SmootherOptions().lag.")
    parser.add_argument("--reuse", nargs="*", default=[], help="bench_smoothing.py JSON outputs whose cases are taken as they are.")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "smoothing_seeds.json"))
    args = parser.parse_args()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    seeds = [s.strip() for s in args.seeds.split(",") if s.strip()]
    reused = {}
    if args.lag is not None and args.reuse:
        parser.error("--reuse takes cases run with the default lag; drop it with --lag")
    for path in args.reuse:
        for case in json.loads(Path(path).read_text())["results"]:
            if all(m in case["methods"] for m in methods):
                reused[(case["scenario"], int(case["seed"]))] = case
    cases = []
    for name in scenarios:
        for seed in seeds:
            key = (name, _seed_value(name, seed))
            if key not in reused:
                reused[key] = run_scenario(name, None if seed == "default" else int(seed), do_outliers=False, selected=tuple(methods), lag=args.lag)
            case = reused[key]
            kept = {m: {k: case["methods"][m][k] for k in ("rmse", "realtime_factor_cpu") if k in case["methods"][m]} for m in methods}
            cases.append({"scenario": name, "seed": key[1], "methods": kept})
            print(name, key[1], " | ".join(f"{m} " + " ".join(f"{1000 * v:.1f}" for v in case["methods"][m]["rmse"]) for m in methods), flush=True)
    summary = {"all": summarize(cases, methods)}
    summary.update({name: summarize([c for c in cases if c["scenario"] == name], methods) for name in scenarios})
    for title, s in summary.items():
        _print(s, title)
    from fgloc.base.atomic import atomic_write_text

    payload = {"machine": platform.platform(), "python": platform.python_version(), "units": "m", "lag": args.lag,
               "cases": cases, "summary": summary, "provenance": provenance()}
    atomic_write_text(args.out, json.dumps(payload, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
