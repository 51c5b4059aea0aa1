"""Does the batch forget its rig as the UKF did? The batch's sigma and error of l, dt_x/y/z and t_F
on flights cut at ``--at`` s after the first fix, with the parameters' random walks as
the batch had them before session 8 (``DRIFTING_RIG_WALKS``) and with all four (rope, offset, marker, time offset) at a floor.

The simulated rig is rigid, so a walk only lets the graph forget; the floor is the smallest walk
that keeps the banded normal equations positive definite (0 makes them singular, see
``RIG_WALK_FLOOR``). Per run: converged, iterations, and whether the marginals came out
(every sigma finite and positive). The flights are ``consistency_parameters.py``'s (same ``--cache``).

    .venv/bin/python benchmarks/batch_walks.py [--flights flight1 flight3] [--seeds 0 1 2 3] [--at 30]
        [--floors 1e-5 1e-6] [--cache DIR] [--out FILE]

Writes ``benchmarks/results/batch_walks.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bound_ukf import truncate  # noqa: E402
from consistency_parameters import SCENARIOS, _flight, _sample, parameter_names  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "batch_walks.json"
GROUPS = {"l": ["rope_length"], "dt_x": ["dt_x"], "dt_y": ["dt_y"], "dt_z": ["dt_z"]}
AS_NOW = "drifting (1e-3 rope, 1e-4 offset/markers, 1e-5 time)"


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def walk_options(floor: float | None):
    """SmootherOptions with the drifting rig's walks (None: the walks before session 8) or all four at ``floor``."""
    from fgloc.estimation.smoothing.options import DRIFTING_RIG_WALKS, RigWalks, SmootherOptions

    return SmootherOptions().with_walks(DRIFTING_RIG_WALKS if floor is None else RigWalks(floor, floor, floor, floor))


def run_case(name: str, seed: int, cache: Path, at: float, floors: list[float | None]) -> dict:
    from fgloc.estimation.measurements import fiducial_fixes
    from fgloc.estimation.smoothing import SmootherMethod, run_smoother

    flight = _flight(cache, name, seed)
    names = parameter_names(flight)
    t_mid = fiducial_fixes(flight)[0].t + at
    cut = truncate(flight, t_mid)
    record = {"flight": name, "seed": seed, "t_mid": t_mid, "batch": {}}
    for floor in floors:
        start = _cpu()
        result = run_smoother(cut, SmootherMethod.BATCH, walk_options(floor))
        est = result.trajectory
        sample = _sample(est, flight.truth, t_mid, names)
        sigmas = np.array([s["sigma"] for s in sample.values()])
        record["batch"][AS_NOW if floor is None else repr(floor)] = {
            "mid": sample, "cpu_s": _cpu() - start, "converged": bool(result.diagnostics.get("converged")),
            "iterations": result.diagnostics.get("iterations"), "marginals_error": result.diagnostics.get("marginals_error"),
            "sigmas_positive": bool(np.all(np.isfinite(sigmas)) and np.all(sigmas > 0))}
    return record


def summary(runs: list[dict]) -> list[dict]:
    """Per flight and walk setting: NEES over the seeds, rms error and rms sigma of each parameter."""
    rows = []
    for name in dict.fromkeys(r["flight"] for r in runs):
        mine = [r for r in runs if r["flight"] == name]
        for label in mine[0]["batch"]:
            samples = [r["batch"][label]["mid"] for r in mine]
            row = {"flight": name, "walks": label, "seeds": len(mine),
                   "converged": sum(r["batch"][label]["converged"] for r in mine),
                   "sigmas_positive": sum(r["batch"][label]["sigmas_positive"] for r in mine)}
            groups = {**GROUPS, "t_F": [k for k in samples[0] if k.startswith("tf")]}
            for g, keys in groups.items():
                e = np.array([s[k]["error"] for s in samples for k in keys])
                s_ = np.array([s[k]["sigma"] for s in samples for k in keys])
                row[f"nees_{g}"] = float(np.mean((e / s_) ** 2))
                row[f"rms_error_{g}"] = float(np.sqrt(np.mean(e**2)))
                row[f"rms_sigma_{g}"] = float(np.sqrt(np.mean(s_**2)))
            rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    groups = [*GROUPS, "t_F"]
    lines = ["| flight | walks (m/sqrt(s)) | seeds | converged / marginals | "
             + " | ".join(f"{g}: NEES, rms error / sigma (cm)" for g in groups) + " |",
             "|---|---|---:|---|" + "---|" * len(groups)]
    for r in rows:
        cells = [f"{r[f'nees_{g}']:.2f}, {100 * r[f'rms_error_{g}']:.2f} / {100 * r[f'rms_sigma_{g}']:.2f}" for g in groups]
        lines.append(f"| {r['flight']} | {r['walks']} | {r['seeds']} | {r['converged']} / {r['sigmas_positive']} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", nargs="+", default=["flight1", "flight3"], choices=list(SCENARIOS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--floors", nargs="+", type=float, default=[1e-5, 1e-6], help="walk densities set alike for all four")
    parser.add_argument("--at", type=float, default=30.0, help="s after the first fix")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_consistency_parameters")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    floors: list[float | None] = [None, *args.floors]
    runs, rows = [], []
    for name in args.flights:
        for seed in args.seeds:
            record = run_case(name, seed, args.cache, args.at, floors)
            runs.append(record)
            cells = [f"{label}: dt_y {100 * v['mid']['dt_y']['error']:+.2f}+-{100 * v['mid']['dt_y']['sigma']:.2f} "
                     f"l {100 * v['mid']['rope_length']['error']:+.2f}+-{100 * v['mid']['rope_length']['sigma']:.2f}"
                     f"{'' if v['converged'] and v['sigmas_positive'] else ' (FAILED)'}" for label, v in record["batch"].items()]
            print(f"{name} seed {seed} at {args.at:g} s (cm): " + "; ".join(cells), flush=True)
            rows = summary(runs)
            atomic_write_text(args.out, json.dumps({"at_s": args.at, "floors": args.floors, "runs": runs, "summary": rows,
                                                    "provenance": provenance()}, indent=1))
    print(markdown(rows))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
