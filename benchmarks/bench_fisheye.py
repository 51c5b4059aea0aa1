"""Fisheye benchmark: how far a ring's image in a raw fisheye frame is from an ellipse, and the
fisheye flight estimated against the pinhole one.

1. Conics. A flight2 ring (outer diameter 26.84 cm) 7 m along rays 0-55 deg off the axis of the
   equidistant fisheye the estimation part uses (2704x1520, the pinhole's focal length, so
   HFOV ~111 deg), its plane tilted 20 deg from the ray; for reference the flight format's
   pinhole with its mild barrel distortion (-0.045). Exact edge points (720) in the raw image;
   an ellipse fitted to them directly (what a raw-image detector would do) leaves the largest
   Sampson distance ``raw fit``; fitted after undistortion (what fgloc does: vision and the
   simulator undistort edge points first) ``undistorted fit``, and the circle-pose fix of that
   conic is compared with the true centre.
2. Estimation. flight2, 10 s, seeds 1-3 (``--seeds``): the same flight (dynamics, sensors) through
   the pinhole camera and through the fisheye with the same ``K``; batch smoother and UKF RMSE
   per axis, CPU time (user+sys of this process).

Run: ``.venv/bin/python benchmarks/bench_fisheye.py [--seeds 1-3 --duration 10]``. Prints the tables
and writes ``benchmarks/results/fisheye.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
from pathlib import Path

import numpy as np

from evaluation.metrics import rmse
from fgloc.base.geometry.camera import Camera, LensModel, intrinsics_from_fov
from fgloc.base.geometry.conics import circle_poses_from_conic, fit_ellipse, sampson_distances
from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, run_smoother
from fgloc.estimation.ukf import FilterMethod, run_filter
from fgloc.sim import load_scenario, simulate
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = Path(__file__).resolve().parent / "results" / "fisheye.json"
FISHEYE_D = (0.05, -0.02, 0.004, -0.001)
RADIUS, DEPTH, TILT_DEG = 0.5 * 0.2684, 7.0, 20.0


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def cameras() -> dict[str, Camera]:
    pinhole = load_scenario("flight2").camera
    fisheye = load_scenario("flight2").with_fisheye(FISHEYE_D).camera
    out = {}
    for name, spec in (("pinhole", pinhole), ("fisheye", fisheye)):
        K = intrinsics_from_fov(spec.width, spec.height, math.radians(spec.hfov_deg), spec.lens, np.asarray(spec.distortion, float))
        out[name] = Camera(K, np.asarray(spec.distortion, float), spec.width, spec.height, spec.lens)
    return out


def ring_row(camera: Camera, angle_deg: float) -> dict | None:
    """The ring 7 m along a ray ``angle_deg`` off axis (towards the image's right edge)."""
    a = math.radians(angle_deg)
    ray = np.array([math.sin(a), 0.0, math.cos(a)])
    centre = DEPTH * ray
    # Plane normal facing the camera, tilted about the image's vertical axis.
    tilt = math.radians(TILT_DEG)
    normal = -np.array([math.sin(a + tilt), 0.0, math.cos(a + tilt)])
    e1 = np.cross(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    phi = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    points = centre + RADIUS * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    raw = camera.project(points)
    if not camera.contains(raw).all():
        return None
    raw_fit = fit_ellipse(raw)
    undistorted = camera.undistort_pixels(raw)
    fit = fit_ellipse(undistorted)
    poses = circle_poses_from_conic(camera.K.T @ fit @ camera.K, RADIUS)
    error = min(float(np.linalg.norm(p.center - centre)) for p in poses)
    size = np.ptp(raw, axis=0)
    return {
        "angle_deg": angle_deg,
        "raw_size_px": [float(size[0]), float(size[1])],
        "raw_fit_max_px": float(sampson_distances(raw_fit, raw).max()),
        "raw_fit_rms_px": float(np.sqrt(np.mean(sampson_distances(raw_fit, raw) ** 2))),
        "undistorted_fit_max_px": float(sampson_distances(fit, undistorted).max()),
        "fix_error_m": error,
    }


def conic_table() -> dict:
    out = {}
    print(f"{'lens':>8} {'angle':>5} {'size px':>13} {'raw fit max px':>14} {'rms px':>8} {'undist. fit max px':>18} {'fix err m':>9}")
    for name, camera in cameras().items():
        rows = []
        for angle in (0.0, 10.0, 20.0, 30.0, 40.0, 45.0, 50.0, 55.0):
            row = ring_row(camera, angle)
            if row is None:
                continue
            rows.append(row)
            print(f"{name:>8} {angle:5.0f} {row['raw_size_px'][0]:6.1f}x{row['raw_size_px'][1]:<6.1f} {row['raw_fit_max_px']:14.4f} "
                  f"{row['raw_fit_rms_px']:8.4f} {row['undistorted_fit_max_px']:18.2e} {row['fix_error_m']:9.1e}")
        out[name] = rows
    return out


def estimation_table(seeds: list[int], duration: float) -> list[dict]:
    rows = []
    print(f"\n{'lens':>8} {'seed':>4} {'batch RMSE E/N/U m':>24} {'UKF RMSE E/N/U m':>24} {'batch cpu s':>11} {'ukf cpu s':>9}")
    for seed in seeds:
        base = load_scenario("flight2").with_duration(duration)
        for name, scenario in (("pinhole", base), ("fisheye", base.with_fisheye(FISHEYE_D))):
            flight = simulate(scenario, seed=seed).flight
            start = cpu_seconds()
            batch = run_smoother(flight, SmootherMethod.BATCH, SmootherOptions())
            middle = cpu_seconds()
            ukf = run_filter(flight, FilterMethod.UKF)
            end = cpu_seconds()
            b, u = rmse(batch.trajectory, flight.truth), rmse(ukf.trajectory, flight.truth)
            row = {"lens": name, "seed": seed, "duration_s": duration, "conics": len(flight.conics),
                   "batch_rmse_m": [float(v) for v in b], "ukf_rmse_m": [float(v) for v in u],
                   "batch_converged": bool(batch.diagnostics["converged"]), "batch_cpu_s": middle - start, "ukf_cpu_s": end - middle}
            rows.append(row)
            print(f"{name:>8} {seed:4d} {' / '.join(f'{v:.4f}' for v in b):>24} {' / '.join(f'{v:.4f}' for v in u):>24} "
                  f"{row['batch_cpu_s']:11.1f} {row['ukf_cpu_s']:9.1f}")
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1-3")
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()
    first, _, last = args.seeds.partition("-")
    seeds = list(range(int(first), int(last or first) + 1))
    conics = conic_table()
    estimation = estimation_table(seeds, args.duration)
    summary = {}
    for name in ("pinhole", "fisheye"):
        mine = [r for r in estimation if r["lens"] == name]
        summary[name] = {key: np.sqrt(np.mean(np.square([r[key] for r in mine]), axis=0)).tolist() for key in ("batch_rmse_m", "ukf_rmse_m")}
    print("\nRMS over seeds:", json.dumps(summary))
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({"conics": conics, "estimation": estimation, "summary": summary, "fisheye_distortion": FISHEYE_D,
                                   "provenance": provenance()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
