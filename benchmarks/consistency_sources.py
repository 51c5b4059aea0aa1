"""Which error source makes an estimator's per-parameter NEES leave [0.5, 2]: the same simulated
flights (same seeds, same draws) with the simulator's error sources switched off and on one at a
time (:class:`fgloc.sim.simulator.ErrorSource`; flight.yaml keeps the nominal noise levels, so the
estimators' tuning is the same in every configuration).

Configurations: ``all-on``; ``all-off`` (what remains is model error: propagation, the process
model, the rope/bird dynamics against the estimator's); ``only-<source>`` (that source alone);
``all-but-<source>``. For each, the UKF (and optionally the batch on the flight cut there) at
``--at`` s after the first fix: per parameter the NEES over the seeds (mean (error / sigma)^2;
t_F pooled over markers and axes), rms error and mean sigma.

    .venv/bin/python benchmarks/consistency_sources.py [--flight flight3-excited] [--seeds 0 1 2 3]
        [--at 30] [--configs all-on all-off only-ahrs ...] [--methods ukf batch] [--paper-state] [--update]

``--paper-state`` runs the UKF with the paper's state (``FilterOptions(time_offset_state=False)``:
no camera time-offset state, a white time-sync noise instead); results are kept per UKF model
(``models.paper`` / ``models.time-offset-state``) in one JSON.

Writes ``benchmarks/results/consistency_sources.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from consistency_parameters import SCENARIOS, _sample, parameter_names  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from fgloc.sim.simulator import ErrorSource  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "consistency_sources.json"
ALL = tuple(ErrorSource)
GROUPS = (("l", ["rope_length"]), ("dt_x", ["dt_x"]), ("dt_y", ["dt_y"]), ("dt_z", ["dt_z"]), ("t_F", None))


def configurations() -> dict[str, frozenset[ErrorSource]]:
    """Name -> the sources switched OFF."""
    configs = {"all-on": frozenset(), "all-off": frozenset(ALL)}
    configs.update({f"only-{s.value}": frozenset(ALL) - {s} for s in ALL})
    configs.update({f"all-but-{s.value}": frozenset({s}) for s in ALL})
    return configs


def run_source_case(flight_name: str, seed: int, off: frozenset[ErrorSource], at: float, methods: list[str], options) -> dict:
    from fgloc.sim import load_scenario, simulate
    from fgloc.estimation.measurements import fiducial_fixes
    from fgloc.estimation.smoothing import SmootherMethod, run_smoother
    from fgloc.estimation.ukf import FilterMethod, run_filter

    scenario = load_scenario(SCENARIOS[flight_name])
    # Simulate a little past the cut only (the UKF is causal; the front end's per-flight
    # calibration then sees the same stretch as the batch cut there).
    flight = simulate(scenario, seed=seed, duration=at + 2.0, errors_off=off).flight
    names = parameter_names(flight)
    t_cut = fiducial_fixes(flight)[0].t + at
    record = {"seed": seed, "t_cut": t_cut}
    if "ukf" in methods:
        start = time.process_time()
        est = run_filter(flight, FilterMethod.UKF, options).trajectory
        record["ukf"] = {"sample": _sample(est, flight.truth, t_cut, names), "cpu_s": time.process_time() - start}
    if "batch" in methods:
        from bound_ukf import truncate

        start = time.process_time()
        est = run_smoother(truncate(flight, t_cut), SmootherMethod.BATCH).trajectory
        record["batch"] = {"sample": _sample(est, flight.truth, t_cut, names), "cpu_s": time.process_time() - start}
    return record


def source_statistics(cases: list[dict], method: str) -> dict:
    """NEES, rms error and mean sigma per parameter group over the cases."""
    samples = [c[method]["sample"] for c in cases if method in c]
    out = {"seeds": len(samples)}
    for label, keys in GROUPS:
        keys = keys or [k for k in samples[0] if k.startswith("tf")]
        e = np.array([s[k]["error"] for s in samples for k in keys])
        sd = np.array([s[k]["sigma"] for s in samples for k in keys])
        out[label] = {"nees": float(np.mean((e / sd) ** 2)), "rms_error": float(np.sqrt(np.mean(e**2))), "mean_sigma": float(np.mean(sd))}
    return out


def sources_markdown(result: dict) -> str:
    lines = ["| UKF model | configuration | method | seeds | NEES l | NEES dt_x / dt_y / dt_z | NEES t_F | l rms / sigma (cm) | t_F rms / sigma (cm) |",
             "|---|---|---|---:|---:|---|---:|---|---|"]
    for model, configs in result["models"].items():
        for name, entry in configs.items():
            for method, s in entry["stats"].items():
                lines.append(f"| {model} | {name} | {method} | {s['seeds']} | {s['l']['nees']:.2f} | {s['dt_x']['nees']:.2f} / "
                             f"{s['dt_y']['nees']:.2f} / {s['dt_z']['nees']:.2f} | {s['t_F']['nees']:.2f} | "
                             f"{100 * s['l']['rms_error']:.2f} / {100 * s['l']['mean_sigma']:.2f} | "
                             f"{100 * s['t_F']['rms_error']:.2f} / {100 * s['t_F']['mean_sigma']:.2f} |")
    return "\n".join(lines)


def main() -> None:
    from fgloc.estimation.ukf import FilterOptions

    configs = configurations()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flight", default="flight3-excited", choices=list(SCENARIOS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--at", type=float, default=30.0, help="s after the first fix")
    parser.add_argument("--configs", nargs="+", default=list(configs), choices=list(configs))
    parser.add_argument("--methods", nargs="+", default=["ukf"], choices=["ukf", "batch"])
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--paper-state", action="store_true", help="UKF without the time-offset state")
    parser.add_argument("--update", action="store_true", help="merge into --out (configurations not rerun are kept)")
    args = parser.parse_args()
    previous = json.loads(args.out.read_text()) if args.update and args.out.is_file() else None
    result = previous or {"flight": args.flight, "at_s": args.at, "models": {}}
    if (result["flight"], result["at_s"]) != (args.flight, args.at):
        raise SystemExit(f"{args.out} holds {result['flight']} at {result['at_s']} s; use another --out")
    earlier = previous.get("provenance") if previous else None  # once: result is previous, rewritten per configuration
    model = "paper" if args.paper_state else "time-offset-state"
    options = FilterOptions(time_offset_state=not args.paper_state)
    for name in args.configs:
        cases = [run_source_case(args.flight, seed, configs[name], args.at, args.methods, options) for seed in args.seeds]
        entry = {"off": sorted(s.value for s in configs[name]), "cases": cases,
                 "stats": {m: source_statistics(cases, m) for m in args.methods}}
        result["models"].setdefault(model, {})[name] = entry
        s = entry["stats"]
        print(name + ": " + "; ".join(f"{m} NEES l {s[m]['l']['nees']:.2f} dt_z {s[m]['dt_z']['nees']:.2f} t_F {s[m]['t_F']['nees']:.2f}"
                                      for m in args.methods), flush=True)
        result["provenance"] = provenance(earlier)
        atomic_write_text(args.out, json.dumps(result, indent=1))
    print(sources_markdown(result))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
