"""Fix consistency on rendered video: is the fixes' stated covariance the error they make?

For each flight and seed the flight is simulated and rendered once (cached under ``--cache``:
rendering is the slow part), then the vision stage extracts conics from the video on every run (it
is the code under test). The conics of two sources are judged side by side: the conic simulator's
own (``conic``: exact conics of the true rings, noisy edge points refitted) and the vision stage's
on the rendered video (``video``). Per source:

* conics against the renderer's truth conics of the same (frame, marker, ring): centre error (px)
  and semi-axis errors (px and relative), per ring;
* fixes (the estimators' front end, ``CALIBRATED_FIXES``) against the true marker centre in the
  true camera frame at the fix's true exposure time: NEES (3 dof) for two-ring and one-ring fixes
  separately, the calibrated edge noise and radial edge bias, and the truth-free check, the median
  ring disagreement over its chi-square(3) median (1 when the covariance holds);
* the UKF and the batch smoother: position RMSE E/N/U after ``--settle`` s and the z-score
  (error / sigma) of every parameter at the end.

    .venv/bin/python benchmarks/fix_consistency.py [--flights flight2] [--seeds 8887 8888]
        [--duration 12] [--methods ukf batch isam2-lag] [--step before] [--video clean|gopro] [--cache DIR]
        [--reuse-conics] [--no-edge-model] [--radius-scale [--radius-scale-sigma S] [--radius-scale-time T]]
        [--out FILE]

``--step`` labels the run (the state of the code it measures, e.g. ``before``, ``edge-bias``);
runs of other steps already in ``--out`` are kept, so the JSON holds the table of each step's
effect. Writes ``benchmarks/results/fix_consistency.json`` and prints Markdown tables.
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
from fgloc.estimation.ukf.fix_check import FIX_DIFFERENCE  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "fix_consistency.json"
SIM_CONICS = "conics.simulated.csv"  # the conic simulator's conics, kept beside the video's
VIDEO_CONICS = "conics.csv"
SOURCES = {"conic": SIM_CONICS, "video": VIDEO_CONICS}


def _simulation(name: str, seed: int, duration: float):
    from fgloc.sim import simulate

    return simulate(name, seed=seed, duration=duration)


def rendered_flight(cache: Path, name: str, seed: int, duration: float, video: str = "clean") -> Path:
    """The cached flight directory with the video (simulated and rendered when absent), rendered
    with the camera realism of ``video`` (a :class:`~fgloc.sim.render_camera.VideoPreset` name)."""
    from fgloc.base.atomic import OutputKind, atomic_directory
    from fgloc.sim import write_simulation_files
    from fgloc.sim.render import Scene, render_flight
    from fgloc.sim.render_camera import VideoPreset, VideoRealism

    preset = VideoPreset(video)
    suffix = "" if preset is VideoPreset.CLEAN else f"_{preset.value}"
    directory = cache / f"{name}_seed{seed}_{duration:g}s{suffix}"
    if (directory / "frames.csv").is_file() and (directory / SIM_CONICS).is_file():
        return directory
    simulation = _simulation(name, seed, duration)
    with atomic_directory(directory, OutputKind.FLIGHT, force=True) as temporary:
        write_simulation_files(simulation, temporary)
        (temporary / "conics.csv").rename(temporary / SIM_CONICS)
        scene = Scene.from_seed(seed, realism=VideoRealism.preset_named(preset))
        render_flight(simulation.world, simulation.flight, temporary, scene=scene)
    return directory


def conic_errors(conics, truth) -> dict:
    """Per ring, centre error (px) and semi-axis errors (px, and relative) of ``conics`` against the
    ``truth`` conics of the same (frame, marker, ring)."""
    from fgloc.base.geometry.conics import conic_to_ellipse

    index = {(int(f), int(m), str(r)): k for k, (f, m, r) in enumerate(zip(truth.frame, truth.marker, truth.ring))}
    measured, true = conics.matrices(), truth.matrices()
    out = {}
    for ring in ("outer", "inner"):
        rows = []
        for k in np.flatnonzero(conics.ring == ring):
            j = index.get((int(conics.frame[k]), int(conics.marker[k]), ring))
            if j is None or truth.score[j] < 0.999:  # the rope covers this ring: judged apart
                continue
            try:
                e, g = conic_to_ellipse(measured[k]), conic_to_ellipse(true[j])
            except Exception:  # noqa: BLE001 (a degenerate conic is not an ellipse: not judged)
                continue
            rows.append((np.hypot(e.center[0] - g.center[0], e.center[1] - g.center[1]), e.major - g.major,
                         e.minor - g.minor, (e.major - g.major) / g.major, (e.minor - g.minor) / g.minor))
        a = np.array(rows).reshape(-1, 5)
        out[ring] = {"n": len(a), "centre_median_px": float(np.median(a[:, 0])) if len(a) else None,
                     "centre_p90_px": float(np.percentile(a[:, 0], 90)) if len(a) else None,
                     "major_mean_px": float(np.mean(a[:, 1])) if len(a) else None,
                     "minor_mean_px": float(np.mean(a[:, 2])) if len(a) else None,
                     "major_rel_mean": float(np.mean(a[:, 3])) if len(a) else None,
                     "minor_rel_mean": float(np.mean(a[:, 4])) if len(a) else None}
    return out


FIX_CORRELATION = {"on": False, "factor": None}  # --fix-correlation [--correlation-factor F]: the fix front end's inflation
METHODS = ("ukf", "batch", "isam2-lag")  # isam2-lag: the fixed-lag smoother (2 s) on ISAM2
RADIUS_SCALE = {"on": False, "sigma": None, "time": None}  # --radius-scale [--radius-scale-sigma S --radius-scale-time T]


def fix_options():
    """The estimators' fix front end, with the error-correlation inflation when asked for."""
    from dataclasses import replace

    from fgloc.estimation.measurements import CALIBRATED_FIXES

    if not FIX_CORRELATION["on"]:
        return CALIBRATED_FIXES
    return replace(CALIBRATED_FIXES, error_correlation=True, correlation_factor=FIX_CORRELATION["factor"])


def fix_truth(world, fixes) -> np.ndarray:
    """True marker centre in the true camera frame at each fix's true exposure time (N, 3)."""
    from fgloc.sim.world import circles_in_camera

    out = np.empty((len(fixes), 3))
    for k, fix in enumerate(fixes):
        circles = circles_in_camera(world, fix.t + world.time_offset)
        out[k] = next(c.center for c in circles if c.marker == fix.marker)
    return out


def fix_statistics(flight, world, conic_covariance: bool = True) -> dict:
    """Fix NEES against truth, two-ring and one-ring fixes apart, and the truth-free ring check;
    ``conic_covariance`` False: with the edge model for every conic, whatever the conics carry."""
    from dataclasses import replace

    from scipy.stats import chi2

    from fgloc.estimation.measurements import fiducial_fixes

    fixes = fiducial_fixes(flight, replace(fix_options(), conic_covariance=conic_covariance))
    truth = fix_truth(world, fixes)
    error = np.array([f.position_C for f in fixes]) - truth
    nees = np.array([e @ np.linalg.solve(f.covariance_C, e) for e, f in zip(error, fixes)])
    two = np.array([len(f.rings) == 2 for f in fixes])
    sigma = np.sqrt(np.array([np.diag(f.covariance_C) for f in fixes]))
    agreement = np.array([f.ring_agreement for f in fixes])
    agreement = agreement[np.isfinite(agreement)]
    out = {"fixes": len(fixes), "edge_noise_px": fixes[0].edge_noise_px if fixes else None,
           "edge_bias_px": fixes[0].edge_bias_px if fixes else None,
           "edge_offset_px": fixes[0].edge_offset_px if fixes else None,
           "ring_agreement_ratio": float(np.median(agreement) / chi2.ppf(0.5, 3)) if len(agreement) else None,
           "correlation_range": fixes[0].correlation_range if fixes else None,
           "correlation_lateral": fixes[0].correlation_lateral if fixes else None,
           "own_covariance_share": float(np.mean([f.own_covariance / max(len(f.conics), 1) for f in fixes])) if fixes else None}
    for label, rows in (("two_ring", two), ("one_ring", ~two)):
        out[label] = {"n": int(rows.sum()),
                      "nees_mean": float(np.mean(nees[rows])) if rows.any() else None,
                      "nees_median": float(np.median(nees[rows])) if rows.any() else None,
                      "error_rms_mm": (1e3 * np.sqrt(np.mean(error[rows] ** 2, axis=0))).tolist() if rows.any() else None,
                      "sigma_rms_mm": (1e3 * np.sqrt(np.mean(sigma[rows] ** 2, axis=0))).tolist() if rows.any() else None}
    return out


def estimator_statistics(flight, method: str, settle: float, conic_covariance: bool = True) -> dict:
    """Position RMSE (E/N/U, m) after ``settle`` s and the parameters' z-scores at the end
    (``conic_covariance`` False: fixes from the edge model whatever the conics carry)."""
    from dataclasses import replace

    from evaluation.metrics import rmse
    from fgloc.estimation.smoothing import FixedLagSolver, SmootherMethod, SmootherOptions, run_smoother
    from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter

    cpu = time.process_time()
    fixes = replace(fix_options(), conic_covariance=conic_covariance)
    innovations = {}
    if method == "ukf":
        result = run_filter(flight, FilterMethod.UKF, FilterOptions(measurements=fixes, **radius_scale_options()))
        trajectory = result.trajectory
        innovations = innovation_statistics(result.updates)
    elif method == "isam2-lag":  # the fixed-lag smoother on gtsam's ISAM2 (the sliding window has no radius scales)
        trajectory = run_smoother(flight, SmootherMethod.FIXED_LAG, SmootherOptions(measurements=fixes, fixed_lag_solver=FixedLagSolver.ISAM2,
                                                                                    **radius_scale_options())).trajectory
    else:
        trajectory = run_smoother(flight, SmootherMethod.BATCH, SmootherOptions(measurements=fixes, **radius_scale_options())).trajectory
    truth = flight.truth
    j = int(np.clip(np.searchsorted(truth.t, trajectory.t[-1]), 0, len(truth.t) - 1))
    z = {n: float((trajectory.columns[n][-1] - truth.columns[n][j]) / trajectory.std[n][-1]) for n in parameter_names(flight)}
    errors = {n: float(trajectory.columns[n][-1] - truth.columns[n][j]) for n in parameter_names(flight)}
    return {"rmse_m": rmse(trajectory, truth, t_min=float(trajectory.t[0]) + settle).tolist(), "z": z, "error_m": errors,
            "innovations": innovations, "cpu_s": time.process_time() - cpu}


def radius_scale_options() -> dict:
    """The estimators' radius-scale options of the run (their defaults unless stated)."""
    out = {"radius_scale_state": RADIUS_SCALE["on"]}
    if RADIUS_SCALE["sigma"] is not None:
        out["radius_scale_sigma"] = RADIUS_SCALE["sigma"]
    if RADIUS_SCALE["time"] is not None:
        out["radius_scale_time"] = RADIUS_SCALE["time"]
    return out


def innovation_statistics(updates: list[tuple]) -> dict:
    """The truth-free check a real flight has: per measurement kind, the filter's normalized
    innovations (NIS) as median over the chi-square median and mean over the dof (1 when the
    covariances hold; evaluation.health, as the report shows them), the share above the 95 %
    quantile and the count gated."""
    from evaluation.health import InnovationSeries, Statistic, consistency

    series = InnovationSeries.from_records(updates)
    out = {}
    for kind in series.kinds():
        mask = series.kind == kind
        c = consistency("ukf", kind, Statistic.NIS, series.nis[mask], int(series.dof[mask][0]), int(np.sum(~series.accepted[mask])))
        out[kind] = {"count": c.count, "dof": c.dof, "median_ratio": c.median_ratio, "mean_ratio": c.mean_ratio,
                     "above_95": c.above_95, "gated": c.gated}
    return out


def run_case(name: str, seed: int, duration: float, cache: Path, methods: list[str], settle: float, reuse_conics: bool = False,
             video: str = "clean", edge_model: bool = True) -> dict:
    from fgloc.base.flight import TRUTH_CONICS_CSV, load_flight, read_conics
    from vision.pipeline import run_vision, write_conics

    cpu = time.process_time()
    directory = rendered_flight(cache, name, seed, duration, video)
    render_cpu = time.process_time() - cpu
    cpu = time.process_time()
    if reuse_conics and (directory / VIDEO_CONICS).is_file():
        frames, vision_cpu = None, None
    else:
        conics, stats = run_vision(directory)
        write_conics(directory, conics)
        frames, vision_cpu = stats.frames, time.process_time() - cpu
    world = _simulation(name, seed, duration).world
    truth_conics = read_conics(directory / TRUTH_CONICS_CSV)
    record = {"flight": name, "seed": seed, "duration_s": duration, "video_preset": video, "render_cpu_s": render_cpu, "vision_cpu_s": vision_cpu,
              "vision_frames": frames, "reused_conics": frames is None}
    for source, file in SOURCES.items():
        flight = load_flight(directory, conics_file=file)
        entry = {"conics": conic_errors(flight.conics, truth_conics), "fixes": fix_statistics(flight, world)}
        for method in methods:
            entry[method] = estimator_statistics(flight, method, settle)
        record[source] = entry
        if edge_model and flight.conics.covariance is not None:
            # The same conics with the edge model for every conic: the effect of their own covariances.
            model = {"conics": entry["conics"], "fixes": fix_statistics(flight, world, conic_covariance=False)}
            for method in methods:
                model[method] = estimator_statistics(flight, method, settle, conic_covariance=False)
            record[f"{source}_edge_model"] = model
    return record


def summary(runs: list[dict]) -> list[dict]:
    """Per step and source: mean fix NEES (two-ring, one-ring, pooled over fixes), the truth-free ring
    ratio, RMSE per method (mean over flights of each axis), the share of |z| <= 2 over (flight,
    seed, parameter), and the video / conic RMSE ratio."""
    rows = []
    for step in dict.fromkeys(r["step"] for r in runs):
        mine = [r for r in runs if r["step"] == step]
        for source in [s for s in (*SOURCES, *(f"{k}_edge_model" for k in SOURCES)) if all(s in r for r in mine)]:
            row = {"step": step, "source": source, "cases": len(mine)}
            for label in ("two_ring", "one_ring"):
                n = [r[source]["fixes"][label]["n"] for r in mine]
                means = [r[source]["fixes"][label]["nees_mean"] for r in mine]
                total = sum(n)
                row[f"{label}_n"] = total
                row[f"{label}_nees"] = (sum(k * m for k, m in zip(n, means) if k) / total) if total else None
            row["edge_bias_px"] = [r[source]["fixes"]["edge_bias_px"] for r in mine]
            row["edge_offset_px"] = [r[source]["fixes"].get("edge_offset_px") for r in mine]
            row["ring_ratio"] = float(np.mean([r[source]["fixes"]["ring_agreement_ratio"] for r in mine]))
            # The UKF's truth-free checks (median ratio, mean over the cases): the fix NIS and the
            # two markers' innovation difference (fgloc.estimation.ukf.fix_check), where recorded.
            for kind in ("fiducial", FIX_DIFFERENCE):
                ratios = [r[source]["ukf"]["innovations"][kind]["median_ratio"] for r in mine
                          if kind in r[source].get("ukf", {}).get("innovations", {})]
                if len(ratios) == len(mine):
                    row[f"ukf_{kind}_nis_ratio"] = float(np.mean(ratios))
            minor = [r[source]["conics"][ring]["minor_rel_mean"] for r in mine for ring in ("outer", "inner")
                     if r[source]["conics"][ring]["minor_rel_mean"] is not None]
            row["minor_rel_mean"] = float(np.mean(minor)) if minor else None
            for method in METHODS:
                if not all(method in r[source] for r in mine):
                    continue
                row[f"{method}_rmse_cm"] = (100 * np.sqrt(np.mean([np.square(r[source][method]["rmse_m"]) for r in mine], axis=0))).tolist()
                z = [abs(v) for r in mine for v in r[source][method]["z"].values()]
                row[f"{method}_within_2sigma"] = float(np.mean(np.array(z) <= 2.0))
                row[f"{method}_z_rms"] = float(np.sqrt(np.mean(np.square(z))))
            rows.append(row)
        for method in METHODS:
            conic = next((r for r in rows if r["step"] == step and r["source"] == "conic" and f"{method}_rmse_cm" in r), None)
            for name in ("video", "video_edge_model"):
                video = next((r for r in rows if r["step"] == step and r["source"] == name and f"{method}_rmse_cm" in r), None)
                if video and conic:
                    video[f"{method}_rmse_ratio"] = float(np.linalg.norm(video[f"{method}_rmse_cm"]) / np.linalg.norm(conic[f"{method}_rmse_cm"]))
    return rows


def _number(value, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def markdown(rows: list[dict]) -> str:
    lines = ["| step | source | cases | fix NEES two-ring (n) | fix NEES one-ring (n) | ring check | "
             "minor axis error | UKF RMSE E/N/U cm | UKF \\|z\\|<=2 | batch RMSE E/N/U cm | batch \\|z\\|<=2 | RMSE video/conic UKF, batch |",
             "|---|---|---:|---:|---:|---:|---:|---|---:|---|---:|---|"]
    for r in rows:
        cells = []
        for method in ("ukf", "batch"):
            rm = r.get(f"{method}_rmse_cm")
            cells += ["-" if rm is None else " / ".join(f"{v:.1f}" for v in rm),
                      "-" if rm is None else f"{100 * r[f'{method}_within_2sigma']:.0f} %"]
        ratio = " / ".join(_number(r.get(f"{m}_rmse_ratio"), ".2f") for m in ("ukf", "batch")) if r["source"].startswith("video") else ""
        minor = "-" if r["minor_rel_mean"] is None else f"{100 * r['minor_rel_mean']:+.2f} %"
        lines.append(f"| {r['step']} | {r['source']} | {r['cases']} | {_number(r['two_ring_nees'], '.1f')} ({r['two_ring_n']}) | "
                     f"{_number(r['one_ring_nees'], '.1f')} ({r['one_ring_n']}) | {r['ring_ratio']:.2f} | {minor} | "
                     + " | ".join(cells) + f" | {ratio} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", nargs="+", default=["flight2"], choices=["flight1", "flight2", "flight3"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[8887, 8888])
    parser.add_argument("--duration", type=float, default=12.0)
    parser.add_argument("--settle", type=float, default=3.0, help="s after the first estimate before the RMSE counts")
    parser.add_argument("--methods", nargs="+", default=["ukf", "batch"], choices=list(METHODS))
    parser.add_argument("--step", default="current", help="label of the code state measured (kept apart in --out)")
    parser.add_argument("--reuse-conics", action="store_true",
                        help="keep the video conics the cache holds (to measure a change of the fix front end alone)")
    parser.add_argument("--video", default="clean", choices=["clean", "gopro"],
                        help="camera realism of the rendered video (fgloc.sim.render_camera.VideoPreset)")
    parser.add_argument("--no-edge-model", action="store_true",
                        help="skip the second pass of every source with the edge model instead of the conics' own covariances")
    parser.add_argument("--fix-correlation", action="store_true",
                        help="fixes with MeasurementOptions.error_correlation (their covariance inflated by their errors' integrated correlation)")
    parser.add_argument("--correlation-factor", type=float, default=None,
                        help="with --fix-correlation: this factor on both axes instead of the flight's estimate (what a correct factor would do)")
    parser.add_argument("--radius-scale", action="store_true",
                        help="the UKF and the smoothers with one radius-scale Gauss-Markov state per marker (radius_scale_state)")
    parser.add_argument("--radius-scale-sigma", type=float, default=None, help="with --radius-scale: its stationary sigma (relative)")
    parser.add_argument("--radius-scale-time", type=float, default=None,
                        help="with --radius-scale: its correlation time (s; e.g. 1e6 for a constant per flight)")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_fix_consistency")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    FIX_CORRELATION["on"] = args.fix_correlation
    FIX_CORRELATION["factor"] = args.correlation_factor
    RADIUS_SCALE.update(on=args.radius_scale, sigma=args.radius_scale_sigma, time=args.radius_scale_time)
    previous = json.loads(args.out.read_text()) if args.out.is_file() else None
    runs = {(r["step"], r["flight"], r["seed"], r["duration_s"], r.get("video_preset", "clean")): r for r in (previous["runs"] if previous else [])}
    # Taken now: the code measured is the code loaded at the start, whatever the checkout becomes.
    started = provenance(previous.get("provenance") if previous else None)
    for name in args.flights:
        for seed in args.seeds:
            start = time.perf_counter()
            record = {"step": args.step, **run_case(name, seed, args.duration, args.cache, args.methods, args.settle, args.reuse_conics, args.video,
                                                     not args.no_edge_model)}
            runs[(args.step, name, seed, args.duration, args.video)] = record
            v = record["video"]["fixes"]
            print(f"{args.step} {name} seed {seed}: video fix NEES two-ring {_number(v['two_ring']['nees_mean'], '.1f')} "
                  f"one-ring {_number(v['one_ring']['nees_mean'], '.1f')} bias {v['edge_bias_px']:.3f} px "
                  f"({time.perf_counter() - start:.0f} s)", flush=True)
            rows = summary(list(runs.values()))
            # After every case, atomically: a run stopped part way keeps the cases done.
            atomic_write_text(args.out, json.dumps({"settle_s": args.settle, "runs": list(runs.values()), "summary": rows,
                              "provenance": started}, indent=1))
    print(markdown(rows))
    for r in rows:
        if "isam2-lag_rmse_cm" in r:
            print(f"{r['step']} {r['source']}: fixed lag (ISAM2) RMSE " + " / ".join(f"{v:.1f}" for v in r["isam2-lag_rmse_cm"])
                  + f" cm, |z|<=2 {100 * r['isam2-lag_within_2sigma']:.0f} %" + (f", video/conic {r['isam2-lag_rmse_ratio']:.2f}" if "isam2-lag_rmse_ratio" in r else ""))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
