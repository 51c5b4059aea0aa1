"""Accuracy of the UKF on Lie groups (and the additive-quaternion baseline) over flights and seeds.

For each built-in scenario (flight1, flight2, flight3) and seed (the scenario's default and three
others), the conic-level flight is simulated (or taken from ``--cache``), filtered with the paper's
state (``ukf``) and with the IMU-bias extension (``ukf-bias``), and scored
against truth: the paper's ME/SD per East/North/Up, RMSE, 3D error, NEES with its 95 % band,
rope length / dt / t_F errors (final and worst after 30 s), the final rope and dt_z errors in units
of their reported sigmas (the rope / camera-offset degeneracy), gated counts and runtime. The
baseline runs on the flights named by ``--vector`` (default: flight3, the agile one). A last table
counts, per configuration, the runs meeting each target (ME <= the paper's per axis, |rope| <= 2 cm
final, max |dt| and max |t_F| <= 2 cm after 30 s, NEES inside its band, |rope| and |dt_z| within 3
sigma). What is achievable for rope, dt and t_F: benchmarks/bound_ukf.py (Cramer-Rao bound).

    .venv/bin/python benchmarks/accuracy_ukf.py [--seeds default 11 12 13] [--cache DIR] [--vector flight3] [--white]

Writes ``benchmarks/results/ukf_accuracy.json`` and prints the tables (Markdown).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluation.metrics import nees_band  # noqa: E402
from evaluation.tables import AccuracySummary, paper_table_markdown, summarize, summary_markdown  # noqa: E402
from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = ROOT / "benchmarks" / "results" / "ukf_accuracy.json"
PAPER_ME = {"flight1": [0.0332, 0.0510, 0.0732], "flight2": [0.0338, 0.0553, 0.0412], "flight3": [0.0619, 0.0423, 0.0528]}


def _flight(cache: Path, scenario: str, seed: str):
    from flight_cache import cached_flight

    return cached_flight(cache / f"{scenario}_seed{seed}", scenario, None if seed == "default" else int(seed))


def _record(s: AccuracySummary, result) -> dict:
    return {
        "me": s.me.tolist(), "sd": s.sd.tolist(), "rmse": s.rmse.tolist(), "bias": s.bias.tolist(),
        "rmse_3d": s.rmse_3d, "mean_3d": s.mean_3d, "max_3d": s.max_3d, "rotation_deg": s.rotation_deg,
        "nees": s.nees, "nees_samples": s.nees_samples, "nees_band": list(s.nees_band), "nees_inside": s.nees_consistent,
        "final": s.final, "max_after_30s": s.settled_max,
        "rope_final_abs": abs(s.final.get("rope_length", np.nan)),
        "dt_max_after_30s": s.parameter_max("dt_"), "tf_max_after_30s": s.parameter_max("tf"),
        "dt_final_max": s.parameter_max("dt_", final=True), "tf_final_max": s.parameter_max("tf", final=True),
        "rope_final_sigma": float(result.trajectory.std["rope_length"][-1]),
        "dt_z_final_sigma": float(result.trajectory.std["dt_z"][-1]),
        "rope_final_z": float(s.final.get("rope_length", np.nan) / result.trajectory.std["rope_length"][-1]),
        "dt_z_final_z": float(s.final.get("dt_z", np.nan) / result.trajectory.std["dt_z"][-1]),
        "used": result.used, "gated": result.gated, "forced": result.forced, "runtime_s": result.runtime,
        "edge_noise_px": result.edge_noise_px,
    }


def _degeneracy_markdown(runs: list[dict]) -> str:
    """Final rope-length and dt_z errors with their reported sigmas (m) and the ratio."""
    lines = ["| Run | rope err (m) | rope sigma (m) | rope err/sigma | dt_z err (m) | dt_z sigma (m) | dt_z err/sigma |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in runs:
        lines.append(f"| {r['flight']} seed {r['seed']} | {r['final']['rope_length']:+.3f} | {r['rope_final_sigma']:.3f} | "
                     f"{r['rope_final_z']:+.1f} | {r['final']['dt_z']:+.3f} | {r['dt_z_final_sigma']:.3f} | {r['dt_z_final_z']:+.1f} |")
    return "\n".join(lines)


def _pooled_nees(runs: list[dict]) -> str:
    """Mean NEES over runs weighted by their effective sample sizes, with the 95 % band of that many
    samples: the per-run band assumes the NEES series' autocorrelation captures the slow errors (the
    master's 20-30 s drift), which one 100-180 s run barely samples; pooled runs test calibration."""
    samples = np.array([r["nees_samples"] for r in runs], float)
    values = np.array([r["nees"] for r in runs], float)
    pooled = float(np.sum(samples * values) / np.sum(samples))
    low, high = nees_band(3, float(np.sum(samples)))
    return f"{pooled:.2f} [{low:.2f}, {high:.2f}]"


def _counts_markdown(runs: list[dict]) -> str:
    """Per configuration: runs meeting each target (see the module docstring)."""
    lines = ["| Configuration | runs | ME <= paper (all axes) | rope <= 2 cm | dt <= 2 cm after 30 s | t_F <= 2 cm after 30 s | NEES in band | rope, dt_z within 3 sigma | pooled NEES [95 % band] |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for label in dict.fromkeys(r["method"] for r in runs):
        mine = [r for r in runs if r["method"] == label]
        count = lambda test: sum(1 for r in mine if test(r))  # noqa: E731
        lines.append(
            f"| {label} | {len(mine)} | {count(lambda r: all(m <= p for m, p in zip(r['me'], PAPER_ME[r['flight']])))} | "
            f"{count(lambda r: r['rope_final_abs'] <= 0.02)} | {count(lambda r: r['dt_max_after_30s'] <= 0.02)} | "
            f"{count(lambda r: r['tf_max_after_30s'] <= 0.02)} | "
            f"{count(lambda r: r['nees_inside'])} | {count(lambda r: abs(r['rope_final_z']) <= 3 and abs(r['dt_z_final_z']) <= 3)} | "
            f"{_pooled_nees(mine)} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", nargs="+", default=["flight1", "flight2", "flight3"])
    parser.add_argument("--seeds", nargs="+", default=["default", "11", "12", "13"])
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_accuracy_ukf",
                        help="folder of simulated flights (reused when present; delete it after simulator changes)")
    parser.add_argument("--vector", nargs="*", default=["flight3"], help="flights on which to run the baseline too")
    parser.add_argument("--no-bias", action="store_true", help="skip the IMU-bias extension runs")
    parser.add_argument("--white", action="store_true",
                        help="also run 'ukf-white': the paper's state with no bias-equivalent noise and the AHRS fused as "
                             "white (the tuning before the consistency terms; for before/after tables)")
    args = parser.parse_args()
    runs = []
    configurations = {
        "ukf": (FilterMethod.UKF, FilterOptions()),
        "ukf-bias": (FilterMethod.UKF_BIAS, FilterOptions()),
        "ukf-vector": (FilterMethod.UKF_VECTOR, FilterOptions()),
        "ukf-white": (FilterMethod.UKF, FilterOptions(bias_equivalent_noise=False, ahrs_tilt_correlation=0.0,
                                                      ahrs_heading_correlation=0.0)),
    }
    rows: dict[str, dict[str, AccuracySummary]] = {name: {} for name in configurations}
    for scenario in args.flights:
        for seed in args.seeds:
            flight = _flight(args.cache, scenario, seed)
            name = f"{scenario} seed {flight.config.metadata.get('seed', seed)}"
            for label, (method, options) in configurations.items():
                if method is FilterMethod.UKF_VECTOR and scenario not in args.vector:
                    continue
                if (label == "ukf-bias" and args.no_bias) or (label == "ukf-white" and not args.white):
                    continue
                result = run_filter(flight, method, options)
                s = summarize(result.trajectory, flight.truth, result.position_covariance, settle_time=30.0)
                rows[label][name] = s
                runs.append({"flight": scenario, "seed": flight.config.metadata.get("seed", seed), "method": label,
                             "duration_s": s.duration, **_record(s, result)})
                r = runs[-1]
                print(f"{name:>18} {label:>12}: ME {np.round(s.me, 4)} NEES {s.nees:.2f} "
                      f"[{s.nees_band[0]:.2f}, {s.nees_band[1]:.2f}] rope {s.final.get('rope_length', np.nan):+.3f} "
                      f"({r['rope_final_z']:+.1f} sigma) dt_z {s.final.get('dt_z', np.nan):+.3f} ({r['dt_z_final_z']:+.1f} sigma) "
                      f"dt<{s.parameter_max('dt_'):.3f} tf<{s.parameter_max('tf'):.3f} ({result.runtime:.1f} s)", flush=True)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({"paper_me": PAPER_ME, "runs": runs, "provenance": provenance()}, indent=1, default=float))
    titles = {"ukf": "UKF on Lie groups, the paper's state", "ukf-bias": "UKF on Lie groups + IMU bias states (extension)",
              "ukf-vector": "Additive-quaternion baseline (filterpy), the paper's state",
              "ukf-white": "UKF on Lie groups, the paper's state, no bias-equivalent noise, AHRS fused as white (before)"}
    for label, table in rows.items():
        if table:
            print(f"\n{titles[label]} (paper table: ME and SD, m)\n")
            print(paper_table_markdown(table))
            print("\n" + summary_markdown(table))
            print("\n" + _degeneracy_markdown([r for r in runs if r["method"] == label]))
    print("\nTargets met (runs)\n")
    print(_counts_markdown(runs))
    print(f"\n-> {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
