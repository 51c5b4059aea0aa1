"""Manifold UKF (FilterMethod.UKF) against the additive-quaternion baseline (FilterMethod.UKF_VECTOR)
on the agile flight3, under growing attitude uncertainty.

Conditions (same simulated flights, same schedule, measurements, noise and gating for both filters;
only the attitude parametrization differs):

* ``default``: flight3's sensors (AHRS 0.2 deg tilt, 1 deg heading);
* ``degraded-ahrs``: ``benchmarks/flight3_degraded_ahrs.yaml`` (AHRS 2.5 deg tilt / 5 s, 15 deg
  heading drifting over 60 s, 0.1 deg jitter: a bird AHRS without a usable magnetometer). The
  filter reads the degraded sigmas from flight.yaml, as it would in practice;
* ``initial-error``: flight3's sensors, but the filter starts from the AHRS attitude rotated by
  ``--initial-error-deg`` (default 30 deg) about a seeded random axis, with that value as the
  initial attitude sigma per axis (``FilterOptions.initial_attitude_error`` /
  ``initial_attitude_sigma``); the first AHRS sample (~1 s later, 1 deg) pulls it back in one
  strongly nonlinear update;
* ``degraded+initial``: both.

Per run: ME (mean absolute error) per East/North/Up after ``--settle`` s, position NEES with its
95 % band, attitude error (mean over the run, mean and max after the settle time), max 3D error
after settling, failures (an exception, or a non-finite estimate) and divergences (max 3D error
after settling > ``--diverge`` m), numerical repairs, gated/forced counts, runtime (wall clock,
noisy: 2 shared cores). Seeds are paired: the table also gives the per-seed difference
vector minus manifold.

    .venv/bin/python benchmarks/manifold_vs_vector.py [--seeds 3 11 12 13 21] [--duration S] [--cache DIR]

Writes ``benchmarks/results/manifold_vs_vector.json`` and prints Markdown tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import traceback
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluation import metrics  # noqa: E402
from evaluation.tables import summarize  # noqa: E402
from fgloc.flight import load_flight, save_flight  # noqa: E402
from fgloc.ukf import FilterMethod, FilterOptions, run_filter  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "manifold_vs_vector.json"
DEGRADED = ROOT / "benchmarks" / "flight3_degraded_ahrs.yaml"
METHODS = {"manifold (ukf)": FilterMethod.UKF, "vector (ukf-vector)": FilterMethod.UKF_VECTOR}


def _flight(cache: Path, scenario: str, seed: int, duration: float | None):
    """Simulated conic-level flight, cached on disk (delete the cache after simulator changes)."""
    tag = Path(scenario).stem
    directory = cache / f"{tag}_seed{seed}_{duration or 'full'}"
    if not (directory / "flight.yaml").is_file():
        from fgloc.sim import load_scenario, simulate

        simulation = simulate(load_scenario(scenario), seed=seed, duration=duration)
        save_flight(simulation.flight, directory, force=True)
    return load_flight(directory)


def initial_error(seed: int, degrees: float) -> tuple[float, float, float]:
    """Rotation vector (rad) of ``degrees`` about a random axis drawn from ``seed`` (reproducible)."""
    axis = np.random.default_rng(1000 + seed).normal(size=3)
    return tuple(float(v) for v in np.radians(degrees) * axis / np.linalg.norm(axis))


def score(result, flight, settle: float, diverge: float) -> dict:
    """The run's numbers (see the module docstring)."""
    s = summarize(result.trajectory, flight.truth, result.position_covariance, settle_time=settle)
    t_settle = float(result.trajectory.t[0]) + settle
    att = metrics.rotation_error_deg(result.trajectory, flight.truth)
    att_settled = metrics.rotation_error_deg(result.trajectory, flight.truth, t_min=t_settle)
    e3 = metrics.error_3d(result.trajectory, flight.truth, t_min=t_settle)
    me = metrics.mean_absolute_error(result.trajectory, flight.truth, t_min=t_settle)
    finite = bool(np.all(np.isfinite(result.trajectory.position)))
    d = result.diagnostics
    return {
        "failed": not finite, "diverged": (not finite) or float(np.max(e3)) > diverge,
        "me": me.tolist(), "me_all": s.me.tolist(), "rmse_3d": s.rmse_3d, "max_3d_settled": float(np.max(e3)),
        "att_mean_deg": float(np.mean(att)), "att_settled_mean_deg": float(np.mean(att_settled)),
        "att_settled_max_deg": float(np.max(att_settled)), "att_max_deg": float(np.max(att)),
        "nees": s.nees, "nees_samples": s.nees_samples, "nees_band": list(s.nees_band), "nees_inside": s.nees_consistent,
        "rope_final": s.final.get("rope_length", float("nan")),
        "repairs": d.jitter_repairs + d.eigen_clips + d.nonfinite_rejections,
        "gated": result.gated, "forced": result.forced, "used": result.used, "runtime_s": result.runtime,
    }


def _pooled_nees(runs: list[dict]) -> str:
    ok = [r for r in runs if not r["failed"]]
    if not ok:
        return "-"
    samples = np.array([r["nees_samples"] for r in ok], float)
    pooled = float(np.sum(samples * np.array([r["nees"] for r in ok])) / np.sum(samples))
    low, high = metrics.nees_band(3, float(np.sum(samples)))
    return f"{pooled:.2f} [{low:.2f}, {high:.2f}]"


def summary_markdown(runs: list[dict], conditions: list[str]) -> str:
    """One row per condition and method: means over seeds of the successful runs."""
    lines = ["| Condition | Method | runs | failed / diverged | ME E/N/U (m) | att. mean (deg) | att. after settle mean / max (deg) | "
             "max 3D after settle (m) | pooled NEES [95 % band] | NEES in band | repairs | gated AHRS | runtime (s) |",
             "|---|---|---:|---:|---|---:|---:|---:|---|---:|---:|---:|---:|"]
    for c in conditions:
        for label in METHODS:
            mine = [r for r in runs if r["condition"] == c and r["method"] == label]
            ok = [r for r in mine if not r["failed"]]
            if not ok:
                lines.append(f"| {c} | {label} | {len(mine)} | {len(mine)} / {len(mine)} | - | - | - | - | - | - | - | - | - |")
                continue
            mean = lambda k: float(np.mean([r[k] for r in ok]))  # noqa: E731
            me = np.mean([r["me"] for r in ok], axis=0)
            lines.append(
                f"| {c} | {label} | {len(mine)} | {sum(r['failed'] for r in mine)} / {sum(r['diverged'] for r in mine)} | "
                f"{me[0]:.4f} / {me[1]:.4f} / {me[2]:.4f} | {mean('att_mean_deg'):.3f} | "
                f"{mean('att_settled_mean_deg'):.3f} / {max(r['att_settled_max_deg'] for r in ok):.3f} | "
                f"{max(r['max_3d_settled'] for r in ok):.3f} | {_pooled_nees(ok)} | {sum(r['nees_inside'] for r in ok)}/{len(ok)} | "
                f"{sum(r['repairs'] for r in ok)} | {sum(r['gated'].get('ahrs', 0) for r in ok)} | {mean('runtime_s'):.1f} |")
    return "\n".join(lines)


def paired_markdown(runs: list[dict], conditions: list[str]) -> str:
    """Per seed: ME Up, 3D RMSE and settled attitude error of both, and vector minus manifold."""
    lines = ["| Condition | seed | ME E/N/U manifold (m) | ME E/N/U vector (m) | RMSE 3D manifold / vector (m) | "
             "att. after settle manifold / vector (deg) | NEES manifold / vector | d ME Up (mm) | d RMSE 3D (mm) |",
             "|---|---:|---|---|---|---|---|---:|---:|"]
    labels = list(METHODS)
    for c in conditions:
        for seed in dict.fromkeys(r["seed"] for r in runs if r["condition"] == c):
            pair = {r["method"]: r for r in runs if r["condition"] == c and r["seed"] == seed}
            if len(pair) < 2:
                continue
            a, b = pair[labels[0]], pair[labels[1]]
            if a["failed"] or b["failed"]:
                lines.append(f"| {c} | {seed} | {'failed' if a['failed'] else '-'} | {'failed' if b['failed'] else '-'} | | | | | |")
                continue
            f = lambda me: " / ".join(f"{v:.4f}" for v in me)  # noqa: E731
            lines.append(
                f"| {c} | {seed} | {f(a['me'])} | {f(b['me'])} | {a['rmse_3d']:.4f} / {b['rmse_3d']:.4f} | "
                f"{a['att_settled_mean_deg']:.3f} / {b['att_settled_mean_deg']:.3f} | {a['nees']:.2f} / {b['nees']:.2f} | "
                f"{1000 * (b['me'][2] - a['me'][2]):+.1f} | {1000 * (b['rmse_3d'] - a['rmse_3d']):+.1f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", nargs="+", type=int, default=[3, 11, 12, 13, 21])
    parser.add_argument("--duration", type=float, default=None, help="flight length (s); default: flight3's 103 s")
    parser.add_argument("--settle", type=float, default=10.0, help="scoring starts this long after the first fix (s)")
    parser.add_argument("--diverge", type=float, default=0.5, help="max 3D error after settling that counts as diverged (m)")
    parser.add_argument("--initial-error-deg", type=float, default=30.0)
    parser.add_argument("--conditions", nargs="+", default=["default", "degraded-ahrs", "initial-error", "degraded+initial"])
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_manifold_vs_vector")
    args = parser.parse_args()
    scenario_of = {"default": "flight3", "degraded-ahrs": str(DEGRADED), "initial-error": "flight3", "degraded+initial": str(DEGRADED)}
    runs = []
    for condition in args.conditions:
        for seed in args.seeds:
            flight = _flight(args.cache, scenario_of[condition], seed, args.duration)
            options = FilterOptions()
            if "initial" in condition:
                options = replace(options, initial_attitude_error=initial_error(seed, args.initial_error_deg),
                                  initial_attitude_sigma=float(np.radians(args.initial_error_deg)))
            for label, method in METHODS.items():
                record = {"condition": condition, "seed": seed, "method": label}
                try:
                    record.update(score(run_filter(flight, method, options), flight, args.settle, args.diverge))
                except Exception as error:  # a failure is a result here, not a crash of the benchmark
                    record.update({"failed": True, "diverged": True, "error": f"{type(error).__name__}: {error}",
                                   "traceback": traceback.format_exc(limit=3)})
                runs.append(record)
                r = record
                text = (f"ME {np.round(r['me'], 4)} att {r['att_settled_mean_deg']:.3f}/{r['att_settled_max_deg']:.3f} deg "
                        f"NEES {r['nees']:.2f} max3D {r['max_3d_settled']:.3f} ({r['runtime_s']:.1f} s)") if not r["failed"] else r.get("error", "non-finite")
                print(f"{condition:>17} seed {seed:>3} {label:>19}: {text}", flush=True)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({"settle_s": args.settle, "diverge_m": args.diverge, "duration_s": args.duration,
                                   "initial_error_deg": args.initial_error_deg, "degraded_scenario": DEGRADED.name,
                                   "seeds": args.seeds, "runs": runs}, indent=1, default=float))
    print(f"\nManifold vs vector-space UKF, flight3 (agile), seeds {args.seeds}; scored after {args.settle:g} s\n")
    print(summary_markdown(runs, args.conditions))
    print("\nPer seed (d = vector minus manifold; positive = manifold better)\n")
    print(paired_markdown(runs, args.conditions))
    print(f"\n-> {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
