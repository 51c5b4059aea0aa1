"""Why the UKF's camera offset dt_x / dt_y is conservative: its sigma and error per seed with the
parameters' random-walk densities (rope length, camera offset, marker centres) at several values,
beside the batch's sigma on the same flights and the prior's.

The simulated rig is rigid (the simulator draws l, dt and t_F once per flight), so a walk only
makes the filter forget what it learnt. The flights are those of
``benchmarks/consistency_parameters.py`` (same ``--cache``); the batch's sigmas are read from its
JSON (``--batch``), not rerun.

    .venv/bin/python benchmarks/consistency_densities.py [--flights flight1 flight3] [--seeds 0 1 2 3]
        [--densities 0 1e-5 1e-4] [--at 30] [--cache DIR] [--batch FILE] [--out FILE]

Writes ``benchmarks/results/consistency_densities.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from consistency_parameters import RESULTS as PARAMETERS_JSON  # noqa: E402
from consistency_parameters import SCENARIOS, WHEN, _flight, _sample, parameter_names  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "consistency_densities.json"
NAMES = ("rope_length", "dt_x", "dt_y", "dt_z")


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run_case(name: str, seed: int, cache: Path, at: float, densities: list[float], batch: dict | None) -> dict:
    """The UKF at each density (rope, dt and t_F walks set alike) on one cached flight."""
    from fgloc.estimation.measurements import fiducial_fixes
    from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter

    flight = _flight(cache, name, seed)
    names = parameter_names(flight)
    t_mid = fiducial_fixes(flight)[0].t + at
    record = {"flight": name, "seed": seed, "t_mid": t_mid, "prior": {"rope_length": flight.config.priors.rope_length,
              "dt": flight.config.priors.lever_arm, "tf": flight.config.priors.marker_position}, "ukf": {}}
    for density in densities:
        options = replace(FilterOptions(), rope_density=density, dt_density=density, tf_density=density)
        start = _cpu()
        est = run_filter(flight, FilterMethod.UKF, options).trajectory
        record["ukf"][repr(density)] = {"mid": _sample(est, flight.truth, t_mid, names),
                                        "end": _sample(est, flight.truth, est.t[-1], names), "cpu_s": _cpu() - start}
    if batch is not None:
        record["batch"] = {w: batch[w] for w in WHEN}
    return record


def summary(runs: list[dict]) -> list[dict]:
    """Per flight, density and time: NEES over the seeds of l and each dt axis, and the rms sigma."""
    rows = []
    for name in dict.fromkeys(r["flight"] for r in runs):
        mine = [r for r in runs if r["flight"] == name]
        sources = [(f"ukf {d}", lambda r, d=d: r["ukf"][d]) for d in mine[0]["ukf"]]
        if all("batch" in r for r in mine):
            sources.append(("batch", lambda r: r["batch"]))
        for label, get in sources:
            for when in WHEN:
                row = {"flight": name, "estimator": label, "when": when, "seeds": len(mine)}
                for k in NAMES:
                    s = [get(r)[when][k] for r in mine]
                    row[f"nees_{k}"] = float(np.mean([(x["error"] / x["sigma"]) ** 2 for x in s]))
                    row[f"rms_error_{k}"] = float(np.sqrt(np.mean([x["error"] ** 2 for x in s])))
                    row[f"rms_sigma_{k}"] = float(np.sqrt(np.mean([x["sigma"] ** 2 for x in s])))
                rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| flight | estimator (density m/sqrt(s)) | when | seeds | " + " | ".join(f"{k}: NEES, rms error / sigma (cm)" for k in NAMES) + " |",
             "|---|---|---|---:|" + "---|" * len(NAMES)]
    for r in rows:
        cells = [f"{r[f'nees_{k}']:.2f}, {100 * r[f'rms_error_{k}']:.2f} / {100 * r[f'rms_sigma_{k}']:.2f}" for k in NAMES]
        lines.append(f"| {r['flight']} | {r['estimator']} | {r['when']} | {r['seeds']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", nargs="+", default=["flight1", "flight3"], choices=list(SCENARIOS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--densities", nargs="+", type=float, default=[0.0, 1e-5, 1e-4])
    parser.add_argument("--at", type=float, default=30.0, help="s after the first fix")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_consistency_parameters")
    parser.add_argument("--batch", type=Path, default=PARAMETERS_JSON, help="consistency_parameters JSON with the batch's runs")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    batch_runs = {}
    if args.batch.is_file():
        batch_json = json.loads(args.batch.read_text())
        if batch_json.get("at_s") == args.at:
            batch_runs = {(r["flight"], r["seed"]): r["batch"] for r in batch_json["runs"] if "batch" in r}
    runs = []
    for name in args.flights:
        for seed in args.seeds:
            record = run_case(name, seed, args.cache, args.at, args.densities, batch_runs.get((name, seed)))
            runs.append(record)
            cells = [f"{d}: dt_x {100 * v['mid']['dt_x']['error']:+.2f}+-{100 * v['mid']['dt_x']['sigma']:.2f} "
                     f"dt_y {100 * v['mid']['dt_y']['error']:+.2f}+-{100 * v['mid']['dt_y']['sigma']:.2f}" for d, v in record["ukf"].items()]
            if "batch" in record:
                b = record["batch"]["mid"]
                cells.append(f"batch: dt_x {100 * b['dt_x']['error']:+.2f}+-{100 * b['dt_x']['sigma']:.2f} "
                             f"dt_y {100 * b['dt_y']['error']:+.2f}+-{100 * b['dt_y']['sigma']:.2f}")
            print(f"{name} seed {seed} at {args.at:g} s (cm): " + "; ".join(cells), flush=True)
            rows = summary(runs)
            atomic_write_text(args.out, json.dumps({"at_s": args.at, "densities": args.densities, "runs": runs,
                                                    "summary": rows, "batch_source": args.batch.name,
                                                    "provenance": provenance()}, indent=1))
    print(markdown(rows))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
