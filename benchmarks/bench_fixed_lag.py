"""Fixed-lag smoother benchmark: the sliding-window solver against gtsam's IncrementalFixedLagSmoother
(ISAM2) on conic-level flight2: CPU time, x real time, RMSE per axis (E/N/U) of the lagged and head
estimates against the truth, and a cProfile breakdown of where each solver's time goes.

    .venv/bin/python benchmarks/bench_fixed_lag.py [--durations 60,180] [--solvers sliding-window,isam2]
        [--profile-duration 20] [--seed N] [--out benchmarks/results/fixed_lag.json] [--append]
        [--baseline DIR --repeats 3 --interleave-duration 180]

CPU seconds are user + sys of this process (``resource.getrusage``) around ``run_smoother`` (graph
building, keyframes and outputs included; the simulation is not). The machine is a 2-core one shared
with other jobs: CPU time is the steadier figure, wall time is recorded beside it. The profile runs
under cProfile (which inflates Python-heavy parts); its shares, not its seconds, are the result.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluation.metrics import rmse  # noqa: E402
from interleave import _under, outermost_seconds  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, run_smoother  # noqa: E402
from fgloc.estimation.smoothing.options import FixedLagSolver  # noqa: E402
from fgloc.sim import load_scenario, simulate  # noqa: E402

SCENARIO = "flight2"

# Profile categories: (name, predicate on a pstats entry (file, line, function)), cumulative time
# of the outermost matching entries; "other" is the rest of run_smoother.
CATEGORIES = {
    "isam2": [
        ("custom_factor_callbacks", lambda f, fn: "/factors/" in f and fn == "error"),
        ("isam2_update_cpp", lambda f, fn: fn == "<built-in method gtsam.gtsam.update>"),
        ("marginal_recovery", lambda f, fn: fn in ("<built-in method gtsam.gtsam.marginalCovariance>", "<built-in method gtsam.gtsam.jointMarginalCovariance>")),
        ("calculate_estimate", lambda f, fn: fn == "<built-in method gtsam.gtsam.calculateEstimate>"),
        ("factor_building", lambda f, fn: f.endswith("graph.py") and fn == "keyframe_factors"),
        ("prediction", lambda f, fn: f.endswith("fixed_lag.py") and fn == "predict_keyframe"),
        ("heading_alignment_fixes", lambda f, fn: f.endswith("heading.py") and fn == "align_flight_heading"),
        ("graph_setup_keyframes_fixes", lambda f, fn: f.endswith("api.py") and fn in ("build_graph", "initial_values")),
        ("outputs", lambda f, fn: fn in ("fixed_lag_result", "store_keyframe")),
    ],
    "sliding-window": [
        ("linearize_builtin_gtsam", lambda f, fn: fn in ("<built-in method gtsam.gtsam.linearize>", "<built-in method gtsam.gtsam.augmentedInformation>")),
        ("linearize_vectorized", lambda f, fn: f.endswith("sliding_window.py") and fn == "_linearize"),
        ("factor_building", lambda f, fn: f.endswith("graph.py") and fn == "builtin_factors"),
        ("window_solve", lambda f, fn: f.endswith("sliding_window.py") and fn == "solve"),
        ("marginal_covariances", lambda f, fn: f.endswith("sliding_window.py") and fn == "covariance_blocks"),
        ("marginalization", lambda f, fn: f.endswith("sliding_window.py") and fn == "marginalize_oldest"),
        ("relinearization_check", lambda f, fn: f.endswith("sliding_window.py") and fn == "relinearize"),
        ("keyframe_entry", lambda f, fn: f.endswith("sliding_window.py") and fn == "add"),
        ("prediction", lambda f, fn: f.endswith("fixed_lag.py") and fn == "predict_keyframe"),
        ("estimates", lambda f, fn: f.endswith("sliding_window.py") and fn == "estimate"),
        ("heading_alignment", lambda f, fn: f.endswith("heading.py") and fn == "align_flight_heading"),
        ("conic_geometry", lambda f, fn: f.endswith("measurements/fixes.py") and fn == "conic_observations"),
        ("fixes", lambda f, fn: f.endswith("measurements/fixes.py") and fn == "fiducial_fixes"),
        ("keyframes", lambda f, fn: f.endswith("keyframes.py") and fn == "build_keyframes"),
        ("graph_setup_preintegration", lambda f, fn: f.endswith("smoothing/graph.py") and fn == "__init__"),
        ("initial_states", lambda f, fn: f.endswith("api.py") and fn == "initial_states"),
        ("outputs", lambda f, fn: fn in ("set_state", "set_std", "write_state", "trajectory") and (f.endswith("output.py") or f.endswith("sliding_window.py"))),
    ],
}


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def options_for(solver: FixedLagSolver) -> SmootherOptions:
    return SmootherOptions(fixed_lag_solver=solver)


def run(flight, solver: FixedLagSolver, duration: float) -> dict:
    wall, cpu = time.perf_counter(), cpu_seconds()
    result = run_smoother(flight, SmootherMethod.FIXED_LAG, options_for(solver))
    cpu, wall = cpu_seconds() - cpu, time.perf_counter() - wall
    d = result.diagnostics
    return {"solver": solver.value, "duration": duration, "keyframes": d["keyframes"], "cpu_seconds": cpu, "wall_seconds": wall,
            "realtime_factor_cpu": duration / cpu, "realtime_factor_wall": duration / wall,
            "rmse": [float(x) for x in rmse(result.trajectory, flight.truth)],
            "head_rmse": [float(x) for x in rmse(result.head, flight.truth)],
            "recoveries": len(d.get("recoveries", [])),
            **{key: d[key] for key in ("solves", "relinearized_variables", "damped_solves") if key in d}}


def profile(flight, solver: FixedLagSolver, duration: float) -> dict:
    profiler = cProfile.Profile()
    cpu = cpu_seconds()
    profiler.enable()
    run_smoother(flight, SmootherMethod.FIXED_LAG, options_for(solver))
    profiler.disable()
    cpu = cpu_seconds() - cpu
    stats = pstats.Stats(profiler)
    total = outermost_seconds(stats, lambda f, fn: f.endswith("api.py") and fn == "run_smoother")
    parts = {name: outermost_seconds(stats, predicate) for name, predicate in CATEGORIES[solver.value]}
    if solver is FixedLagSolver.ISAM2:
        # The callbacks run inside ISAM2's update (relinearization) and inside graph building
        # (none): the C++ part of the update is its cumulative time less the callbacks under it.
        parts["isam2_update_cpp"] -= parts["custom_factor_callbacks"]
    if solver is FixedLagSolver.SLIDING_WINDOW:
        parts["linearize_vectorized"] -= parts["linearize_builtin_gtsam"]
        parts["keyframe_entry"] -= parts["linearize_vectorized"] + parts["linearize_builtin_gtsam"] + parts["factor_building"]
        parts["relinearization_check"] = max(parts["relinearization_check"], 0.0)
        # the heading alignment makes its own fixes: they count under the alignment
        predicates = dict(CATEGORIES[solver.value])
        parts["fixes"] -= _under(stats, predicates["fixes"], predicates["heading_alignment"])
    counted = sum(parts.values())
    parts["other"] = total - counted
    return {"solver": solver.value, "duration": duration, "cpu_seconds_profiled": cpu, "profiled_total_seconds": total,
            "seconds": parts, "shares": {name: value / total for name, value in parts.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--durations", default="60,180")
    parser.add_argument("--solvers", default=",".join(s.value for s in FixedLagSolver))
    parser.add_argument("--profile-duration", type=float, default=20.0, help="0: no profile.")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "fixed_lag.json"))
    parser.add_argument("--append", action="store_true", help="Keep OUT's runs of other (solver, duration) pairs.")
    parser.add_argument("--baseline", type=Path, default=None,
                        help="checkout of older code: time it and this code interleaved on the profile flight (benchmarks/interleave.py)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved pairs with --baseline")
    parser.add_argument("--interleave-duration", type=float, default=None,
                        help="flight length (s) of the --baseline pairs (default: --profile-duration)")
    args = parser.parse_args()
    solvers = [FixedLagSolver(s.strip()) for s in args.solvers.split(",") if s.strip()]
    out_path = Path(args.out)
    previous = json.loads(out_path.read_text()) if args.append and out_path.is_file() else {}
    runs = {(r["solver"], r["duration"]): r for r in previous.get("runs", [])}
    profiles = {p["solver"]: p for p in previous.get("profiles", [])}
    scenario = load_scenario(SCENARIO)
    interleaving = previous.get("interleaved")
    if args.profile_duration > 0:
        simulation = simulate(scenario, seed=args.seed, duration=args.profile_duration)
        flight = simulation.flight
        run_smoother(flight, SmootherMethod.FIXED_LAG)  # compiled kernels loaded (numba cache) before profiling
        for solver in solvers:
            profiles[solver.value] = profile(flight, solver, args.profile_duration)
            print(f"profiled {solver.value} on {args.profile_duration:g} s", flush=True)
    if args.baseline is not None:
        import tempfile

        from interleave import interleaved

        duration = args.interleave_duration or args.profile_duration
        if duration <= 0:
            parser.error("--baseline needs --interleave-duration or --profile-duration")
        directory = Path(tempfile.mkdtemp(prefix="bench_fixed_lag_")) / "flight"
        directory = simulate(scenario, seed=args.seed, duration=duration).save(directory)
        interleaving = {"duration": duration, "solver": SmootherOptions().fixed_lag_solver.value,
                        **interleaved(args.baseline, ROOT, directory, "fixed-lag", args.repeats)}
        print(f"interleaved on {duration:g} s: {json.dumps(interleaving)}", flush=True)
    for duration in [float(d) for d in args.durations.split(",") if d.strip()]:
        simulation = simulate(scenario, seed=args.seed, duration=duration)
        for solver in solvers:
            entry = run(simulation.flight, solver, duration)
            entry["seed"] = simulation.seed
            runs[(solver.value, duration)] = entry
            print(f"{solver.value:15s} {duration:6.0f} s: {entry['cpu_seconds']:7.1f} s CPU (x{entry['realtime_factor_cpu']:.1f} real time), "
                  f"RMSE E/N/U {' / '.join(f'{100 * x:.2f}' for x in entry['rmse'])} cm", flush=True)
    result = {"scenario": SCENARIO, "level": "conic", "lag": SmootherOptions().lag,
              "runs": sorted(runs.values(), key=lambda r: (r["duration"], r["solver"])),
              "profiles": list(profiles.values()), "provenance": provenance(previous.get("provenance"))}
    if interleaving is not None:
        result["interleaved"] = interleaving
    print("\nsolver           duration   CPU s   x real time   RMSE E / N / U (cm)    head RMSE E / N / U (cm)")
    for r in result["runs"]:
        print(f"{r['solver']:15s} {r['duration']:8.0f} {r['cpu_seconds']:7.1f} {r['realtime_factor_cpu']:11.1f}   "
              f"{' / '.join(f'{100 * x:.2f}' for x in r['rmse']):20s}   {' / '.join(f'{100 * x:.2f}' for x in r['head_rmse'])}")
    for p in result["profiles"]:
        print(f"\nprofile {p['solver']} ({p['duration']:g} s, {p['profiled_total_seconds']:.1f} s under cProfile):")
        for name, share in sorted(p["shares"].items(), key=lambda item: -item[1]):
            print(f"  {name:26s} {100 * share:5.1f} %  {p['seconds'][name]:6.2f} s")
    atomic_write_text(out_path, json.dumps(result, indent=1) + "\n")
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()
