"""Which term of the estimators' noise model makes the camera offset's dt_x / dt_y sigma wider than
its error: the fixes' stated covariance against their errors, then each noise-model term halved
(its one-sigma times ``--scale``) in the estimator only, on the same simulated flights.

Part 1, the fixes (the estimators' front end, ``CALIBRATED_FIXES``) against the true marker centre
in the true camera frame at the fix's true exposure time: per fix the error's z-score along the
line of sight (range) and its NEES across it (2 dof, lateral, per dof), two-ring and one-ring fixes
apart. A stated covariance wider than the errors gives values below 1.

Part 2, the UKF cut at ``--at`` s after the first fix with one term of its model scaled, the flight
(its data) unchanged; per term the rms error, rms sigma and NEES of dt_x / dt_y over the cases, and
the NEES of l, dt_z and t_F. Terms (one at a time): ``fix-covariance`` (the calibrated edge noise
and radial edge bias), ``edge-bias`` (the bias alone), ``master-position`` and ``master-attitude``
(flight.yaml gnss sigmas and master.csv std columns: the measurement term and the consider term),
``ahrs`` (flight.yaml ahrs sigmas), ``imu-white`` (the densities), ``imu-bias`` (the white
equivalent of the biases: its window times scale^2; the batch: its bias priors), ``rope`` (the
rope constraint's sigma), ``prior-dt`` / ``prior-tf`` (flight.yaml priors), ``vision-floor`` (the
batch only: the white floor it measures on the flight, off). The term whose scaling brings sigma to
the error is the one that is too wide; the others leave sigma where it is. ``--methods batch``
runs the batch smoother on the flight cut there instead (or as well).

    .venv/bin/python benchmarks/consistency_noise_terms.py [--flights flight1 flight2 flight3]
        [--seeds 0 1 2] [--at 30] [--scale 0.5] [--terms ...] [--methods ukf batch] [--rope-sigma M] [--out FILE]

Writes ``benchmarks/results/consistency_noise_terms.json`` and prints Markdown tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from consistency_parameters import SCENARIOS, _sample, parameter_names  # noqa: E402
from fix_consistency import fix_truth  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "consistency_noise_terms.json"
TERMS = ("nominal", "fix-covariance", "edge-bias", "master-position", "master-attitude", "ahrs", "imu-white", "imu-bias", "rope",
         "prior-dt", "prior-tf", "vision-floor")
METHODS = ("ukf", "batch")
GROUPS = (("l", ["rope_length"]), ("dt_x", ["dt_x"]), ("dt_y", ["dt_y"]), ("dt_z", ["dt_z"]), ("t_F", None))


def fix_axes(fixes, truth: np.ndarray) -> dict:
    """Range z^2 and lateral NEES per dof of the fixes against ``truth`` (N, 3), two-ring and
    one-ring apart, with the rms error and rms stated sigma per axis (mm)."""
    p = np.array([f.position_C for f in fixes])
    S = np.array([f.covariance_C for f in fixes])
    e = p - truth
    u = p / np.linalg.norm(p, axis=1, keepdims=True)
    # Two unit vectors across the line of sight, per fix.
    a = np.cross(u, np.array([0.0, 1.0, 0.0]))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(u, a)
    range_var = np.einsum("ni,nij,nj->n", u, S, u)
    range_err = np.einsum("ni,ni->n", u, e)
    A = np.stack([a, b], axis=1)  # (N, 2, 3)
    S_lat = np.einsum("nai,nij,nbj->nab", A, S, A)
    e_lat = np.einsum("nai,ni->na", A, e)
    lateral = np.einsum("na,na->n", e_lat, np.linalg.solve(S_lat, e_lat[..., None])[..., 0]) / 2.0
    two = np.array([len(f.rings) == 2 for f in fixes])
    out = {}
    for label, rows in (("two_ring", two), ("one_ring", ~two)):
        if not rows.any():
            out[label] = {"n": 0}
            continue
        out[label] = {"n": int(rows.sum()),
                      "range_z2": float(np.mean(range_err[rows] ** 2 / range_var[rows])),
                      "lateral_nees_per_dof": float(np.mean(lateral[rows])),
                      "range_rms_error_mm": float(1e3 * np.sqrt(np.mean(range_err[rows] ** 2))),
                      "range_rms_sigma_mm": float(1e3 * np.sqrt(np.mean(range_var[rows]))),
                      "lateral_rms_error_mm": float(1e3 * np.sqrt(np.mean(np.sum(e_lat[rows] ** 2, axis=1) / 2))),
                      "lateral_rms_sigma_mm": float(1e3 * np.sqrt(np.mean(np.trace(S_lat[rows], axis1=1, axis2=2) / 2)))}
    return out


def scaled(flight, term: str, scale: float, fixes, rope_sigma: float | None = None):
    """(flight, UKF options, batch options) with ``term``'s one-sigma times ``scale``; the data
    unchanged. ``rope_sigma``: the estimators' rope constraint in every term (None: the flight's)."""
    from fgloc.base.flight import PoseSeries
    from fgloc.estimation.measurements import CALIBRATED_FIXES
    from fgloc.estimation.smoothing import SmootherOptions
    from fgloc.estimation.ukf import FilterOptions
    from fgloc.estimation.ukf.noise import bias_window

    config, ukf, batch = flight.config, FilterOptions(rope_sigma=rope_sigma), SmootherOptions(rope_sigma=rope_sigma)
    if term in ("fix-covariance", "edge-bias"):
        noise, bias = fixes[0].edge_noise_px, fixes[0].edge_bias_px  # the flight's calibration, then held
        noise = noise * scale if term == "fix-covariance" else noise
        measurements = replace(CALIBRATED_FIXES, edge_noise_px=noise, edge_bias_px=bias * scale)
        return flight, replace(ukf, measurements=measurements), replace(batch, measurements=measurements)
    if term == "master-position":
        m = flight.master
        master = PoseSeries(m.t, m.position, m.quaternion, {k: v * scale for k, v in m.std.items()})
        gnss = replace(config.gnss, position_sigma=config.gnss.position_sigma * scale)
        return replace(flight, master=master, config=replace(config, gnss=gnss)), ukf, batch
    if term == "master-attitude":
        gnss = replace(config.gnss, roll_pitch_sigma=config.gnss.roll_pitch_sigma * scale, heading_sigma=config.gnss.heading_sigma * scale)
        return replace(flight, config=replace(config, gnss=gnss)), ukf, batch
    if term == "ahrs":
        ahrs = replace(config.ahrs, roll_pitch_sigma=config.ahrs.roll_pitch_sigma * scale, heading_sigma=config.ahrs.heading_sigma * scale)
        return replace(flight, config=replace(config, ahrs=ahrs)), ukf, batch
    if term == "imu-white":
        imu = replace(config.imu, gyro_noise_density=config.imu.gyro_noise_density * scale, accel_noise_density=config.imu.accel_noise_density * scale)
        return replace(flight, config=replace(config, imu=imu)), ukf, batch
    if term == "imu-bias":
        # The UKF's white equivalent of the biases (its density ~ sqrt(window)); the batch's bias
        # states' priors.
        return (flight, replace(ukf, bias_window=bias_window(flight, ukf) * scale**2),
                replace(batch, gyro_bias_prior_sigma=batch.gyro_bias_prior_sigma * scale, accel_bias_prior_sigma=batch.accel_bias_prior_sigma * scale))
    if term == "rope":
        from fgloc.estimation.measurements.rope import rope_constraint_sigma

        sigma = rope_constraint_sigma(config, rope_sigma) * scale
        return flight, replace(ukf, rope_sigma=sigma), replace(batch, rope_sigma=sigma)
    if term == "prior-dt":
        return replace(flight, config=replace(config, priors=replace(config.priors, lever_arm=config.priors.lever_arm * scale))), ukf, batch
    if term == "prior-tf":
        return replace(flight, config=replace(config, priors=replace(config.priors, marker_position=config.priors.marker_position * scale))), ukf, batch
    if term == "vision-floor":  # the batch's own: the floor it measures on the flight, or none
        return flight, ukf, replace(batch, vision_floor=(0.0, 0.0, 0.0))
    return flight, ukf, batch  # nominal


def run_case(name: str, seed: int, at: float, terms: list[str], scale: float, methods: list[str], rope_sigma: float | None = None) -> dict:
    from bound_ukf import truncate
    from fgloc.estimation.measurements import CALIBRATED_FIXES, fiducial_fixes
    from fgloc.estimation.smoothing import SmootherMethod, run_smoother
    from fgloc.estimation.ukf import FilterMethod, run_filter
    from fgloc.sim import load_scenario, simulate

    sim = simulate(load_scenario(SCENARIOS[name]), seed=seed, duration=at + 2.0)
    flight = sim.flight
    fixes = fiducial_fixes(flight, CALIBRATED_FIXES)
    t_cut = fixes[0].t + at
    names = parameter_names(flight)
    record = {"flight": name, "seed": seed, "t_cut": t_cut, "edge_noise_px": fixes[0].edge_noise_px, "edge_bias_px": fixes[0].edge_bias_px,
              "fixes": fix_axes(fixes, fix_truth(sim.world, fixes))}
    for method in methods:
        record[method] = {}
        for term in terms:
            if method == "ukf" and term == "vision-floor":
                continue  # the UKF's floor is off by default
            f, ukf, batch = scaled(flight, term, scale, fixes, rope_sigma)
            start = time.process_time()
            if method == "ukf":
                entry = {"sample": _sample(run_filter(f, FilterMethod.UKF, ukf).trajectory, flight.truth, t_cut, names)}
            else:
                result = run_smoother(truncate(f, t_cut), SmootherMethod.BATCH, batch)
                entry = {"sample": _sample(result.trajectory, flight.truth, t_cut, names), "iterations": result.diagnostics.get("iterations")}
            record[method][term] = {**entry, "cpu_s": time.process_time() - start}
    return record


def term_statistics(samples: list[dict]) -> dict:
    out = {"cases": len(samples)}
    for label, keys in GROUPS:
        keys = keys or [k for k in samples[0] if k.startswith("tf")]
        e = np.array([s[k]["error"] for s in samples for k in keys])
        sd = np.array([s[k]["sigma"] for s in samples for k in keys])
        out[label] = {"nees": float(np.mean((e / sd) ** 2)), "rms_error": float(np.sqrt(np.mean(e**2))), "rms_sigma": float(np.sqrt(np.mean(sd**2)))}
    return out


def fix_summary(runs: list[dict]) -> dict:
    """Fix statistics pooled over the cases (weighted by fixes)."""
    out = {}
    for label in ("two_ring", "one_ring"):
        parts = [r["fixes"][label] for r in runs if r["fixes"][label]["n"]]
        n = np.array([p["n"] for p in parts], dtype=float)
        if not len(n):
            out[label] = {"n": 0}
            continue
        mean = lambda key, sq=False: float(np.sqrt(np.sum(n * np.array([p[key] for p in parts]) ** 2) / n.sum())) if sq \
            else float(np.sum(n * np.array([p[key] for p in parts])) / n.sum())  # noqa: E731
        out[label] = {"n": int(n.sum()), "range_z2": mean("range_z2"), "lateral_nees_per_dof": mean("lateral_nees_per_dof"),
                      "range_rms_error_mm": mean("range_rms_error_mm", True), "range_rms_sigma_mm": mean("range_rms_sigma_mm", True),
                      "lateral_rms_error_mm": mean("lateral_rms_error_mm", True), "lateral_rms_sigma_mm": mean("lateral_rms_sigma_mm", True)}
    return out


def summary(runs: list[dict]) -> dict:
    out = {"fixes": {name: fix_summary([r for r in runs if r["flight"] == name]) for name in dict.fromkeys(r["flight"] for r in runs)}}
    out["fixes"]["all"] = fix_summary(runs)
    for method in METHODS:
        mine = [r for r in runs if method in r]
        terms = list(dict.fromkeys(t for r in mine for t in r[method]))
        if terms:
            out[method] = {t: term_statistics([r[method][t]["sample"] for r in mine if t in r[method]]) for t in terms}
    return out


def markdown(result: dict) -> str:
    s = result["summary"]
    lines = ["| flight | fixes | n | range z^2 | lateral NEES / dof | range rms error / sigma (mm) | lateral rms error / sigma (mm) |",
             "|---|---|---:|---:|---:|---|---|"]
    for name, fixes in s["fixes"].items():
        for label, f in fixes.items():
            if f["n"]:
                lines.append(f"| {name} | {label.replace('_', '-')} | {f['n']} | {f['range_z2']:.2f} | {f['lateral_nees_per_dof']:.2f} | "
                             f"{f['range_rms_error_mm']:.2f} / {f['range_rms_sigma_mm']:.2f} | {f['lateral_rms_error_mm']:.3f} / {f['lateral_rms_sigma_mm']:.3f} |")
    lines += ["", f"| method | term x {result['scale']:g} | cases | dt_x rms error / sigma (cm) | dt_y rms error / sigma (cm) | NEES dt_x / dt_y | "
              "NEES l / dt_z / t_F |", "|---|---|---:|---|---|---|---|"]
    for method in ("ukf", "batch"):
        for term, t in s.get(method, {}).items():
            lines.append(f"| {method} | {term} | {t['cases']} | {100 * t['dt_x']['rms_error']:.2f} / {100 * t['dt_x']['rms_sigma']:.2f} | "
                         f"{100 * t['dt_y']['rms_error']:.2f} / {100 * t['dt_y']['rms_sigma']:.2f} | {t['dt_x']['nees']:.2f} / {t['dt_y']['nees']:.2f} | "
                         f"{t['l']['nees']:.2f} / {t['dt_z']['nees']:.2f} / {t['t_F']['nees']:.2f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", nargs="+", default=["flight1", "flight2", "flight3"], choices=list(SCENARIOS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--at", type=float, default=30.0, help="s after the first fix")
    parser.add_argument("--scale", type=float, default=0.5, help="factor on each term's one-sigma")
    parser.add_argument("--terms", nargs="+", default=list(TERMS), choices=list(TERMS))
    parser.add_argument("--methods", nargs="+", default=["ukf"], choices=list(METHODS))
    parser.add_argument("--rope-sigma", type=float, default=None,
                        help="the estimators' rope constraint sigma (m) in every term; default the flight's (0.005 is the model before the ninth session)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    runs = []
    for name in args.flights:
        for seed in args.seeds:
            runs.append(run_case(name, seed, args.at, args.terms, args.scale, args.methods, args.rope_sigma))
            r = runs[-1][args.methods[0]]
            print(f"{name} seed {seed}: " + "; ".join(f"{t} dt_x {100 * r[t]['sample']['dt_x']['error']:+.2f}+-{100 * r[t]['sample']['dt_x']['sigma']:.2f}"
                                                    for t in r), flush=True)
            result = {"at_s": args.at, "scale": args.scale, "rope_sigma": args.rope_sigma, "runs": runs, "summary": summary(runs), "provenance": provenance()}
            atomic_write_text(args.out, json.dumps(result, indent=1))  # after every case: a stopped run keeps what it did
    print(markdown(result))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
