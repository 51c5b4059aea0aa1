"""Smoother benchmark: speed (fixed-lag real-time factor, batch runtime) and accuracy against the
UKF and the Cramer-Rao bound on conic-level simulated flights, with an outlier test.

    .venv/bin/python benchmarks/bench_smoothing.py [--scenarios flight1,flight2,flight3] [--seed N]
        [--methods ukf,fixed-lag,batch-position,batch-conic] [--skip-outliers]
        [--out benchmarks/results/smoothing.json] [--append]

Per scenario: UKF (fgloc.estimation.ukf.run_filter), fixed-lag (position fixes; lagged and head estimates),
batch with position fixes, batch with the direct conic factor; RMSE per E/N/U axis against the
truth at each method's output times; the Cramer-Rao bound of each batch graph as modelled (graph
linearized at the truth) and RMSE / sqrt(mean bound variance) per axis. Outliers (flight2 only):
5 % of the conic rows moved by 8-40 px (random direction), batch with no kernel, Huber and Cauchy,
against the clean run. Wall-clock times on a shared 2-core machine are noisy (other jobs take the
cores); CPU seconds of this process are reported next to them.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evaluation.metrics import rmse  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)
from fgloc.base.flight import Flight  # noqa: E402
from fgloc.base.geometry.conics import matrix_to_coefficients, translate_conic  # noqa: E402
from fgloc.sim import load_scenario, simulate  # noqa: E402
from fgloc.estimation.smoothing import (  # noqa: E402
    RobustKernel,
    SmootherMethod,
    SmootherOptions,
    VisionFactor,
    cramer_rao_bound,
    run_smoother,
)

AXES = ("east", "north", "up")


def inject_outliers(flight: Flight, fraction: float, seed: int) -> Flight:
    """A copy of the flight with ``fraction`` of its conic rows translated by 8-40 px."""
    rng = np.random.default_rng(seed)
    conics = flight.conics
    chosen = rng.random(len(conics)) < fraction
    matrices = conics.matrices()
    coefficients = conics.coefficients.copy()
    for i in np.flatnonzero(chosen):
        angle = rng.uniform(0, 2 * np.pi)
        shift = rng.uniform(8.0, 40.0)
        moved = translate_conic(matrices[i], shift * np.cos(angle), shift * np.sin(angle))
        coefficients[i] = matrix_to_coefficients(moved / np.linalg.norm(moved))
    new_conics = replace(conics, coefficients=coefficients)
    return replace(flight, conics=new_conics)


def axis_rmse(trajectory, truth) -> list[float]:
    return [float(x) for x in rmse(trajectory, truth)]


def bound_sigma(bound) -> list[float]:
    return [float(np.sqrt(np.mean(bound.std[a] ** 2))) for a in AXES]


ALL_METHODS = ("ukf", "fixed-lag", "batch-position", "batch-conic")


def _ukf(name: str, flight: Flight, truth) -> dict:
    try:
        from fgloc.estimation.ukf.filter import run_filter

        start = time.perf_counter()
        cpu = time.process_time()
        result = run_filter(flight)
        print(f"  {name} ukf done", flush=True)
        return {"rmse": axis_rmse(result.trajectory, truth), "runtime": time.perf_counter() - start,
                "cpu_seconds": time.process_time() - cpu}
    except Exception as error:  # noqa: BLE001  the benchmark reports what it could not run
        return {"error": str(error).splitlines()[0]}


def _fixed_lag(flight: Flight, truth, duration: float, lag: float | None = None) -> dict:
    cpu = time.process_time()
    options = SmootherOptions() if lag is None else SmootherOptions(lag=lag)
    result = run_smoother(flight, SmootherMethod.FIXED_LAG, options)
    cpu = time.process_time() - cpu
    return {
        "rmse": axis_rmse(result.trajectory, truth),
        "head_rmse": axis_rmse(result.head, truth),
        "runtime": result.runtime,
        "cpu_seconds": cpu,
        "realtime_factor": duration / result.runtime,
        "realtime_factor_cpu": duration / cpu,
        "recoveries": len(result.diagnostics.get("recoveries", [])),
    }


def _batch(name: str, flight: Flight, truth, kind: VisionFactor) -> dict:
    options = SmootherOptions(measurement=kind)
    cpu = time.process_time()
    result = run_smoother(flight, SmootherMethod.BATCH, options)
    cpu = time.process_time() - cpu
    print(f"  {name} batch-{kind.value}: {result.runtime:.1f} s wall, {cpu:.1f} s cpu", flush=True)
    entry = {"rmse": axis_rmse(result.trajectory, truth), "runtime": result.runtime, "cpu_seconds": cpu,
             "iterations": result.diagnostics.get("iterations"),
             "std": [float(np.sqrt(np.mean(result.trajectory.std[a] ** 2))) for a in AXES]}
    start = time.perf_counter()
    bound = cramer_rao_bound(flight, options)
    entry["bound_sigma"] = bound_sigma(bound)
    entry["rmse_over_bound"] = [r / b for r, b in zip(entry["rmse"], entry["bound_sigma"])]
    entry["bound_seconds"] = time.perf_counter() - start
    return entry


def run_scenario(name: str, seed: int | None, do_outliers: bool, selected: tuple[str, ...] = ALL_METHODS, lag: float | None = None) -> dict:
    out: dict = {"scenario": name}
    start = time.perf_counter()
    simulation = simulate(load_scenario(name), seed=seed)
    flight = simulation.flight
    duration = float(flight.frames.t[-1] - flight.frames.t[0])
    out.update(seed=simulation.seed, duration=duration, simulate_seconds=time.perf_counter() - start)
    truth = flight.truth
    methods: dict = {}
    if "ukf" in selected:
        methods["ukf"] = _ukf(name, flight, truth)
    if "fixed-lag" in selected:
        methods["fixed-lag"] = _fixed_lag(flight, truth, duration, lag)
    for kind in (VisionFactor.POSITION, VisionFactor.CONIC):
        if f"batch-{kind.value}" in selected:
            methods[f"batch-{kind.value}"] = _batch(name, flight, truth, kind)
    out["methods"] = methods
    if do_outliers and "batch-position" in methods:
        dirty = inject_outliers(flight, 0.05, 1234)
        outliers = {"clean": methods["batch-position"]["rmse"]}
        for kernel in RobustKernel:
            result = run_smoother(dirty, SmootherMethod.BATCH, SmootherOptions(robust=kernel))
            outliers[kernel.value] = axis_rmse(result.trajectory, truth)
        out["outliers_5pct"] = outliers
        # The fixes' ring gating already drops most moved conics; the direct conic factor sees every
        # one, so the kernels are tested there too (on the scenario's first 60 s: conic batches are slow).
        short = simulate(load_scenario(name), seed=seed, duration=60.0).flight
        conic = {"clean": axis_rmse(run_smoother(short, SmootherMethod.BATCH, SmootherOptions(measurement=VisionFactor.CONIC, marginals=False)).trajectory, short.truth)}
        dirty_short = inject_outliers(short, 0.05, 1234)
        for kernel in RobustKernel:
            options = SmootherOptions(measurement=VisionFactor.CONIC, robust=kernel, marginals=False)
            conic[kernel.value] = axis_rmse(run_smoother(dirty_short, SmootherMethod.BATCH, options).trajectory, short.truth)
        out["outliers_5pct_conic_60s"] = conic
    return out


def print_tables(results: list[dict]) -> None:
    print("\nRMSE per axis (m): east / north / up")
    print(f"{'scenario':10s} {'method':16s} {'east':>8s} {'north':>8s} {'up':>8s} {'wall s':>8s} {'cpu s':>8s}")
    for r in results:
        for method, entry in r["methods"].items():
            if "error" in entry:
                print(f"{r['scenario']:10s} {method:16s} failed: {entry['error']}")
                continue
            e = entry["rmse"]
            cpu = entry.get("cpu_seconds", float("nan"))
            print(f"{r['scenario']:10s} {method:16s} {e[0]:8.4f} {e[1]:8.4f} {e[2]:8.4f} {entry['runtime']:8.1f} {cpu:8.1f}")
            if method == "fixed-lag":
                h = entry["head_rmse"]
                print(f"{'':10s} {'  (head)':16s} {h[0]:8.4f} {h[1]:8.4f} {h[2]:8.4f}   x{entry['realtime_factor']:.2f} real time (wall)"
                      + (f", x{entry['realtime_factor_cpu']:.2f} (cpu)" if "realtime_factor_cpu" in entry else ""))
    print("\nBatch RMSE / sqrt(Cramer-Rao bound) per axis")
    for r in results:
        for method in ("batch-position", "batch-conic"):
            if method not in r["methods"]:
                continue
            entry = r["methods"][method]
            q, b = entry["rmse_over_bound"], entry["bound_sigma"]
            print(f"{r['scenario']:10s} {method:16s} {q[0]:6.2f} {q[1]:6.2f} {q[2]:6.2f}   (bound sigma {b[0]:.4f} {b[1]:.4f} {b[2]:.4f} m)")
    for r in results:
        for key, label in (("outliers_5pct", "batch position, whole flight"), ("outliers_5pct_conic_60s", "batch conic, first 60 s")):
            if key in r:
                print(f"\nOutliers ({r['scenario']}, 5 % of conics moved 8-40 px), {label}, RMSE (m):")
                for name, e in r[key].items():
                    print(f"  {name:12s} {e[0]:8.4f} {e[1]:8.4f} {e[2]:8.4f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", default="flight1,flight2,flight3")
    parser.add_argument("--seed", type=int, default=None, help="Seed for every scenario (default: each scenario's own).")
    parser.add_argument("--methods", default=",".join(ALL_METHODS), help="Comma-separated subset of " + ", ".join(ALL_METHODS) + ".")
    parser.add_argument("--skip-outliers", action="store_true")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "smoothing.json"))
    parser.add_argument("--append", action="store_true", help="Merge into OUT's results (by scenario) instead of replacing it.")
    args = parser.parse_args()
    results = []
    for name in [s.strip() for s in args.scenarios.split(",") if s.strip()]:
        selected = tuple(m.strip() for m in args.methods.split(",") if m.strip())
        unknown = set(selected) - set(ALL_METHODS)
        if unknown:
            parser.error(f"unknown methods: {', '.join(sorted(unknown))}")
        results.append(run_scenario(name, args.seed, do_outliers=(name == "flight2" and not args.skip_outliers), selected=selected))
        print(json.dumps(results[-1]), flush=True)
    from fgloc.base.atomic import atomic_write_text

    earlier = None
    if args.append and Path(args.out).is_file():
        earlier = json.loads(Path(args.out).read_text())
        previous = earlier.get("results", [])
        names = {r["scenario"] for r in results}
        results = [r for r in previous if r["scenario"] not in names] + results
    payload = {"machine": platform.platform(), "python": platform.python_version(), "note": "wall clock on a shared 2-core machine", "results": results,
               "provenance": provenance(earlier.get("provenance") if earlier else None)}
    atomic_write_text(args.out, json.dumps(payload, indent=2))
    print_tables(results)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
