"""Does the radius-scale state cost anything where there is no shared scale error (conic level)?

The conic simulator's fixes have white errors (benchmarks/radius_error.py on its conics: no slow
part), so a per-marker radius-scale Gauss-Markov state (``radius_scale_state``) has nothing to
explain there and can only cost accuracy or time. For each built-in flight and seed the conic-level
flight is simulated at the scenario's own duration (cached under ``--cache``) and run with the state
off and on, interleaved in the same process (off, on, per estimator, so that a load change on the
shared machine hits both alike): the UKF and the batch smoother. Per run: position RMSE E/N/U after
``--settle`` s, the parameters' z-scores at the end (rope, dt, t_F), CPU (user + sys) of the run.

    .venv/bin/python benchmarks/radius_scale_conic.py [--flights flight1 flight2 flight3] [--seeds default 11]

Writes ``benchmarks/results/radius_scale_conic.json`` and prints a Markdown table: per method, the
RMSE ratio on / off (3-D norm, pooled over the flights), the share of parameters within 2 sigma,
and the CPU ratio.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from consistency_parameters import parameter_names  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "radius_scale_conic.json"


def flight_dir(cache: Path, name: str, seed: str, duration: float | None = None) -> Path:
    """The cached conic-level flight (simulated and written when absent; ``duration`` None: the
    scenario's own)."""
    from fgloc.base.atomic import OutputKind, atomic_directory
    from fgloc.sim import load_scenario, simulate, write_simulation_files

    scenario = load_scenario(name)
    seed_value = scenario.seed if seed == "default" else int(seed)
    directory = cache / (f"{name}_seed{seed_value}" + ("" if duration is None else f"_{duration:g}s"))
    if not (directory / "conics.csv").is_file():
        with atomic_directory(directory, OutputKind.FLIGHT, force=True) as temporary:
            write_simulation_files(simulate(scenario, seed=seed_value, duration=duration), temporary)
    return directory


def run(flight, method: str, on: bool, settle: float) -> dict:
    from evaluation.metrics import rmse
    from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, run_smoother
    from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter

    start = time.process_time()  # user + sys of this process
    if method == "ukf":
        trajectory = run_filter(flight, FilterMethod.UKF, FilterOptions(radius_scale_state=on)).trajectory
    else:
        trajectory = run_smoother(flight, SmootherMethod.BATCH, SmootherOptions(radius_scale_state=on)).trajectory
    spent = time.process_time() - start
    truth = flight.truth
    j = int(np.clip(np.searchsorted(truth.t, trajectory.t[-1]), 0, len(truth.t) - 1))
    z = {n: float((trajectory.columns[n][-1] - truth.columns[n][j]) / trajectory.std[n][-1]) for n in parameter_names(flight)}
    return {"rmse_m": rmse(trajectory, truth, t_min=float(trajectory.t[0]) + settle).tolist(), "z": z, "cpu_s": spent}


def summary(rows: list[dict]) -> dict:
    out = {}
    for method in ("ukf", "batch"):
        mine = [r for r in rows if r["method"] == method]
        if not mine:
            continue
        norm = {state: np.sqrt(np.mean([np.sum(np.square(r[state]["rmse_m"])) for r in mine])) for state in ("off", "on")}
        out[method] = {"runs": len(mine), "rmse_3d_cm": {k: 100 * float(v) for k, v in norm.items()},
                       "rmse_ratio": float(norm["on"] / norm["off"]),
                       "worst_flight_ratio": float(max(np.linalg.norm(r["on"]["rmse_m"]) / np.linalg.norm(r["off"]["rmse_m"]) for r in mine)),
                       "within_2sigma": {state: float(np.mean([abs(v) <= 2.0 for r in mine for v in r[state]["z"].values()])) for state in ("off", "on")},
                       "cpu_s": {state: float(sum(r[state]["cpu_s"] for r in mine)) for state in ("off", "on")},
                       "cpu_ratio": float(sum(r["on"]["cpu_s"] for r in mine) / sum(r["off"]["cpu_s"] for r in mine))}
    return out


def markdown(rows: list[dict], total: dict) -> str:
    lines = ["| flight | method | RMSE E/N/U off (cm) | RMSE E/N/U on (cm) | \\|z\\|<=2 off / on | CPU off / on (s) |", "|---|---|---|---|---|---|"]
    for r in rows:
        share = {s: np.mean([abs(v) <= 2 for v in r[s]["z"].values()]) for s in ("off", "on")}
        lines.append(f"| {r['flight']} seed {r['seed']} | {r['method']} | " + " / ".join(f"{100 * v:.2f}" for v in r["off"]["rmse_m"]) + " | "
                     + " / ".join(f"{100 * v:.2f}" for v in r["on"]["rmse_m"]) + f" | {100 * share['off']:.0f} / {100 * share['on']:.0f} % | "
                     f"{r['off']['cpu_s']:.1f} / {r['on']['cpu_s']:.1f} |")
    lines += ["", "| method | runs | RMSE 3-D off / on (cm) | ratio on/off (worst flight) | \\|z\\|<=2 off / on | CPU ratio on/off |", "|---|---:|---|---|---|---:|"]
    for method, t in total.items():
        lines.append(f"| {method} | {t['runs']} | {t['rmse_3d_cm']['off']:.2f} / {t['rmse_3d_cm']['on']:.2f} | {t['rmse_ratio']:.3f} ({t['worst_flight_ratio']:.3f}) | "
                     f"{100 * t['within_2sigma']['off']:.0f} / {100 * t['within_2sigma']['on']:.0f} % | {t['cpu_ratio']:.2f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", nargs="+", default=["flight1", "flight2", "flight3"])
    parser.add_argument("--seeds", nargs="+", default=["default", "11"])
    parser.add_argument("--methods", nargs="+", default=["ukf", "batch"], choices=["ukf", "batch"])
    parser.add_argument("--settle", type=float, default=3.0)
    parser.add_argument("--duration", type=float, default=None, help="s (default: each scenario's own)")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_radius_scale_conic")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    from fgloc.base.flight import load_flight

    started = provenance()
    rows, warm = [], set()
    for name in args.flights:
        for seed in args.seeds:
            directory = flight_dir(args.cache, name, seed, args.duration)
            flight = load_flight(directory)
            for method in args.methods:
                if method not in warm:  # compilation and caches out of the timed runs
                    run(flight, method, False, args.settle)
                    run(flight, method, True, args.settle)
                    warm.add(method)
                record = {"flight": name, "seed": directory.name.split("seed")[-1].split("_")[0], "method": method}
                for state in ("off", "on"):
                    record[state] = run(flight, method, state == "on", args.settle)
                rows.append(record)
                print(f"{name} {seed} {method}: RMSE 3-D off {100 * np.linalg.norm(record['off']['rmse_m']):.2f} cm, "
                      f"on {100 * np.linalg.norm(record['on']['rmse_m']):.2f} cm", flush=True)
    total = summary(rows)
    print(markdown(rows, total))
    atomic_write_text(args.out, json.dumps({"settle_s": args.settle, "rows": rows, "summary": total, "provenance": started}, indent=1))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
