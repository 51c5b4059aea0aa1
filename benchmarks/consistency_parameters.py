"""Per-parameter consistency of the UKF and the batch smoother over seeds: rope length l, camera
offset dt_x/y/z and marker centres t_F, cut at ``--at`` s after the first fix and at the end.

For each flight and seed the conic-level flight is simulated (or read from ``--cache``; the
simulator draws l, dt and t_F from the Gaussian priors it writes into flight.yaml, which both
estimators take as theirs). The UKF runs once over the whole flight (it is causal: its estimate at
first fix + ``--at`` is what a run cut there gives); the batch runs on the flight cut at that time
(:func:`bound_ukf.truncate`) and on the whole flight, both with marginals. Per parameter the error
and reported sigma at the two times; per flight, method and time the NEES of each parameter over
the seeds (mean of (error / sigma)^2, with its chi-square 95 % band for that many seeds), and the
seeds with |l| and max |dt| within 2 cm. Flights: built-ins and ``flight3-excited``
(``benchmarks/flight3_excited.yaml``: 40 m legs, swing up to ~45 deg).

    .venv/bin/python benchmarks/consistency_parameters.py [--flights flight1 flight2 flight3 flight3-excited]
        [--seeds 0 1 ...] [--at 30] [--cache DIR] [--methods ukf batch] [--ukf-rope default|flight] [--batch-rope default|flight] [--out FILE]
        [--update [--merge PART.json ...]]

Writes ``benchmarks/results/consistency_parameters.json`` and prints Markdown tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bound_ukf import truncate  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from fgloc.base.flight import Flight  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "consistency_parameters.json"
SCENARIOS = {"flight1": "flight1", "flight2": "flight2", "flight3": "flight3",
             "flight3-excited": str(ROOT / "benchmarks" / "flight3_excited.yaml")}
WHEN = ("mid", "end")


def _flight(cache: Path, name: str, seed: int) -> Flight:
    from flight_cache import cached_flight

    return cached_flight(cache / f"{name}_seed{seed}", SCENARIOS[name], seed)


def parameter_names(flight: Flight) -> list[str]:
    return ["rope_length", "dt_x", "dt_y", "dt_z"] + [f"tf{m.id}_{a}" for m in flight.config.markers for a in "xyz"]


def _sample(trajectory, truth, t: float, names: list[str]) -> dict:
    """Error and sigma of each parameter at the last output at or before ``t``."""
    i = int(np.clip(np.searchsorted(trajectory.t, t, side="right") - 1, 0, len(trajectory.t) - 1))
    j = int(np.clip(np.searchsorted(truth.t, trajectory.t[i]), 0, len(truth.t) - 1))
    return {n: {"error": float(trajectory.columns[n][i] - truth.columns[n][j]), "sigma": float(trajectory.std[n][i])} for n in names}


def run_case(name: str, seed: int, cache: Path, at: float, methods: list[str], ukf_rope: str = "default", batch_rope: str = "default") -> dict:
    from fgloc.estimation.measurements import fiducial_fixes
    from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, run_smoother
    from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter

    flight = _flight(cache, name, seed)
    names = parameter_names(flight)
    t_mid = fiducial_fixes(flight)[0].t + at
    record = {"flight": name, "seed": seed, "t_mid": t_mid, "t_end": float(flight.truth.t[-1]),
              "priors": {"rope_length": flight.config.priors.rope_length, "lever_arm": flight.config.priors.lever_arm,
                         "marker_position": flight.config.priors.marker_position}}
    if "ukf" in methods:
        start = time.perf_counter()
        options = FilterOptions(rope_sigma=None) if ukf_rope == "flight" else FilterOptions()
        est = run_filter(flight, FilterMethod.UKF, options).trajectory
        record["ukf"] = {"mid": _sample(est, flight.truth, t_mid, names), "end": _sample(est, flight.truth, est.t[-1], names),
                         "runtime_s": time.perf_counter() - start}
    if "batch" in methods:
        start = time.perf_counter()
        options = SmootherOptions(rope_sigma=None) if batch_rope == "flight" else SmootherOptions()
        mid = run_smoother(truncate(flight, t_mid), SmootherMethod.BATCH, options).trajectory
        end = run_smoother(flight, SmootherMethod.BATCH, options).trajectory
        record["batch"] = {"mid": _sample(mid, flight.truth, t_mid, names), "end": _sample(end, flight.truth, end.t[-1], names),
                           "runtime_s": time.perf_counter() - start}
    return record


def summary(runs: list[dict]) -> list[dict]:
    """Per flight, method and time: NEES per parameter (tf pooled over markers and axes), its band, and
    the seeds with |l| <= 2 cm and max |dt| <= 2 cm."""
    rows = []
    for name in dict.fromkeys(r["flight"] for r in runs):
        for method in ("ukf", "batch"):
            mine = [r for r in runs if r["flight"] == name and method in r]
            if not mine:
                continue
            for when in WHEN:
                samples = [r[method][when] for r in mine]
                row = {"flight": name, "method": method, "when": when, "seeds": len(mine)}
                for label, keys in (("l", ["rope_length"]), ("dt_x", ["dt_x"]), ("dt_y", ["dt_y"]), ("dt_z", ["dt_z"]),
                                    ("t_F", [k for k in samples[0] if k.startswith("tf")])):
                    z2 = [(s[k]["error"] / s[k]["sigma"]) ** 2 for s in samples for k in keys]
                    row[f"nees_{label}"] = float(np.mean(z2))
                    row[f"band_{label}"] = [float(chi2.ppf(0.025, len(z2)) / len(z2)), float(chi2.ppf(0.975, len(z2)) / len(z2))]
                row["l_within_2cm"] = sum(abs(s["rope_length"]["error"]) <= 0.02 for s in samples)
                row["dt_within_2cm"] = sum(max(abs(s[k]["error"]) for k in ("dt_x", "dt_y", "dt_z")) <= 0.02 for s in samples)
                row["both_within_2cm"] = sum(abs(s["rope_length"]["error"]) <= 0.02
                                             and max(abs(s[k]["error"]) for k in ("dt_x", "dt_y", "dt_z")) <= 0.02 for s in samples)
                rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| flight | method | when | seeds | NEES l | NEES dt_x / dt_y / dt_z | NEES t_F | 95 % band (one parameter) | "
             "l within 2 cm | dt within 2 cm |", "|---|---|---|---:|---:|---|---:|---|---:|---:|"]
    for r in rows:
        band = r["band_l"]
        lines.append(f"| {r['flight']} | {r['method']} | {r['when']} | {r['seeds']} | {r['nees_l']:.2f} | "
                     f"{r['nees_dt_x']:.2f} / {r['nees_dt_y']:.2f} / {r['nees_dt_z']:.2f} | {r['nees_t_F']:.2f} | "
                     f"[{band[0]:.2f}, {band[1]:.2f}] | {r['l_within_2cm']}/{r['seeds']} | {r['dt_within_2cm']}/{r['seeds']} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", nargs="*", default=list(SCENARIOS), choices=list(SCENARIOS))
    parser.add_argument("--seeds", nargs="+", type=int, default=list(range(12)))
    parser.add_argument("--at", type=float, default=30.0, help="s after the first fix")
    parser.add_argument("--methods", nargs="+", default=["ukf", "batch"], choices=["ukf", "batch"])
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_consistency_parameters")
    parser.add_argument("--ukf-rope", default="default", choices=["default", "flight"],
                        help="the UKF's rope constraint: its default (UKF_ROPE_SIGMA) or the flight's rope (rope.stretch_sigma)")
    parser.add_argument("--batch-rope", default="default", choices=["default", "flight"],
                        help="the batch's rope constraint: its default (5 mm) or the flight's rope (rope.stretch_sigma)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--update", action="store_true", help="merge into --out: keep its cases, and for a rerun case the methods not rerun here")
    parser.add_argument("--merge", nargs="+", type=Path, default=[],
                        help="with --update: first merge these JSONs' cases (of parallel runs, --flights/--methods split) into --out, "
                             "their methods' entries replacing --out's; then run the --flights asked (none: --flights with no names)")
    args = parser.parse_args()
    previous = json.loads(args.out.read_text()) if args.update and args.out.is_file() else None
    runs = {(r["flight"], r["seed"]): r for r in (previous["runs"] if previous else [])}
    for other in args.merge:
        part = json.loads(other.read_text())
        for r in part["runs"]:
            runs[(r["flight"], r["seed"])] = {**runs.get((r["flight"], r["seed"]), {}), **r}
        if previous is not None:
            previous["provenance"] = {**part["provenance"], "previous": previous["provenance"], "note": f"merged from {other.name}"}
    rows = summary(list(runs.values()))
    if args.merge:
        atomic_write_text(args.out, json.dumps({"at_s": args.at, "runs": list(runs.values()), "summary": rows,
                          "provenance": previous["provenance"] if previous else provenance()}, indent=1))
    for name in args.flights:
        for seed in args.seeds:
            record = run_case(name, seed, args.cache, args.at, args.methods, args.ukf_rope, args.batch_rope)
            runs[(name, seed)] = {**runs.get((name, seed), {}), **record}  # --update: other methods' entries kept
            cells = [f"{m} {w}: l {100 * record[m][w]['rope_length']['error']:+.1f}+-{100 * record[m][w]['rope_length']['sigma']:.1f} "
                     f"dt_z {100 * record[m][w]['dt_z']['error']:+.1f}+-{100 * record[m][w]['dt_z']['sigma']:.1f} cm"
                     for m in args.methods for w in WHEN]
            print(f"{name} seed {seed}: " + "; ".join(cells), flush=True)
            rows = summary(list(runs.values()))
            # After every case, atomically: a run stopped part way keeps the cases done.
            atomic_write_text(args.out, json.dumps({"at_s": args.at, "runs": list(runs.values()), "summary": rows,
                              "provenance": provenance(previous.get("provenance") if previous else None)}, indent=1))
    print(markdown(rows))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
