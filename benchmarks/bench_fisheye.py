"""Fisheye benchmark: how far a ring's image in a raw fisheye frame is from an ellipse, and the
fisheye flight estimated against the pinhole one.

1. Conics. A flight2 ring (outer diameter 26.84 cm) 7 m and 2 m along rays 0-55 deg off the axis of the
   equidistant fisheye the estimation part uses (2704x1520, the pinhole's focal length, so
   HFOV ~111 deg), its plane tilted 20 deg from the ray; for reference the flight format's
   pinhole with its mild barrel distortion (-0.045). Exact edge points (720) in the raw image;
   an ellipse fitted to them directly (what a raw-image detector would do) leaves the largest
   Sampson distance ``raw fit``; fitted after undistortion (what fgloc does: vision and the
   simulator undistort edge points first) ``undistorted fit``, and the circle-pose fix of that
   conic is compared with the true centre.
2. Estimation. flight2, 10 s, seeds 1-3 (``--seeds``), the camera at nadir and turned 30 deg (the bird
   seen ~30 deg off axis): the same flight (dynamics, sensors) through
   the pinhole camera and through the fisheye with the same ``K``; batch smoother and UKF RMSE
   per axis, the batch's RMS sigma, CPU time (user+sys of this process); and the fixes themselves
   (conic normals, edge bias calibrated) against the fixes of the simulator's exact conics: RMS
   error, mean NEES with the lens's edge-noise stretch (``edge_noise_scale``) and as it would be
   without it.

Run: ``.venv/bin/python benchmarks/bench_fisheye.py [--seeds 1-3 --duration 10]``. Prints the tables
and writes ``benchmarks/results/fisheye.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
from dataclasses import replace
from pathlib import Path

import numpy as np

from evaluation.metrics import rmse
from fgloc.base.geometry.camera import Camera, LensModel, intrinsics_from_fov
from fgloc.base.geometry.conics import circle_poses_from_conic, conic_to_ellipse, fit_ellipse, sampson_distances
from fgloc.estimation.measurements import MeasurementOptions, fiducial_fixes
from fgloc.estimation.measurements.fixes import edge_noise_scale
from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, run_smoother
from fgloc.estimation.ukf import FilterMethod, run_filter
from fgloc.sim import load_scenario, simulate
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = Path(__file__).resolve().parent / "results" / "fisheye.json"
FISHEYE_D = (0.05, -0.02, 0.004, -0.001)
RADIUS, TILT_DEG = 0.5 * 0.2684, 20.0
DEPTHS = (7.0, 2.0)  # m: the rope's length, and a close pass (a ring 3.5 times larger in the image)
CAMERA_TILT_DEG = 30.0  # the tilted-camera flights: the bird seen ~30 deg off the axis, across the image


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def lens_cameras() -> dict[str, Camera]:
    pinhole = load_scenario("flight2").camera
    fisheye = load_scenario("flight2").with_fisheye(FISHEYE_D).camera
    out = {}
    for name, spec in (("pinhole", pinhole), ("fisheye", fisheye)):
        K = intrinsics_from_fov(spec.width, spec.height, math.radians(spec.hfov_deg), spec.lens, np.asarray(spec.distortion, float))
        out[name] = Camera(K, np.asarray(spec.distortion, float), spec.width, spec.height, spec.lens)
    return out


def ring_conic_row(camera: Camera, angle_deg: float, depth: float) -> dict | None:
    """The ring ``depth`` m along a ray ``angle_deg`` off axis (towards the image's right edge)."""
    a = math.radians(angle_deg)
    ray = np.array([math.sin(a), 0.0, math.cos(a)])
    centre = depth * ray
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
        "depth_m": depth,
        "raw_size_px": [float(size[0]), float(size[1])],
        "raw_fit_max_px": float(sampson_distances(raw_fit, raw).max()),
        "raw_fit_rms_px": float(np.sqrt(np.mean(sampson_distances(raw_fit, raw) ** 2))),
        "undistorted_fit_max_px": float(sampson_distances(fit, undistorted).max()),
        "fix_error_m": error,
    }


def conic_table() -> dict:
    out = {}
    print(f"{'lens':>8} {'depth':>5} {'angle':>5} {'size px':>13} {'raw fit max px':>14} {'rms px':>8} {'undist. fit max px':>18} {'fix err m':>9}")
    for name, camera in lens_cameras().items():
        rows = []
        for depth in DEPTHS:
            for angle in (0.0, 10.0, 20.0, 30.0, 40.0, 45.0, 50.0, 55.0):
                row = ring_conic_row(camera, angle, depth)
                if row is None:
                    continue
                rows.append(row)
                print(f"{name:>8} {depth:5.1f} {angle:5.0f} {row['raw_size_px'][0]:6.1f}x{row['raw_size_px'][1]:<6.1f} {row['raw_fit_max_px']:14.4f} "
                      f"{row['raw_fit_rms_px']:8.4f} {row['undistorted_fit_max_px']:18.2e} {row['fix_error_m']:9.1e}")
        out[name] = rows
    return out


def tilted(scenario):
    """The camera turned ``CAMERA_TILT_DEG`` about its y axis (image columns run across it)."""
    a = math.radians(CAMERA_TILT_DEG)
    R_y = np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])
    R_BC = np.asarray(scenario.camera.R_BC, float) @ R_y
    return replace(scenario, camera=replace(scenario.camera, R_BC=tuple(tuple(float(v) for v in row) for row in R_BC)))


def off_axis_deg(flight) -> float:
    """Median angle (deg) between the optical axis and the rays of the conics' centres."""
    K = flight.config.camera.model.K
    centres = np.array([conic_to_ellipse(C).center for C in flight.conics.matrices()])
    rays = np.column_stack([(centres - K[:2, 2]) / np.diag(K)[:2], np.ones(len(centres))])
    return float(np.degrees(np.median(np.arccos(1.0 / np.linalg.norm(rays, axis=1)))))


def estimation_table(seeds: list[int], duration: float) -> list[dict]:
    rows = []
    print(f"\n{'lens':>8} {'camera':>7} {'seed':>4} {'off ax':>6} {'batch RMSE E/N/U m':>24} {'batch RMSE/sigma':>18} {'UKF RMSE E/N/U m':>24} {'batch cpu':>9} {'ukf cpu':>7}")
    for mount in ("nadir", "tilted"):
        for seed in seeds:
            base = load_scenario("flight2").with_duration(duration)
            if mount == "tilted":
                base = tilted(base)
            for name, scenario in (("pinhole", base), ("fisheye", base.with_fisheye(FISHEYE_D))):
                simulation = simulate(scenario, seed=seed)
                row = estimate_flight(name, mount, seed, duration, simulation.flight)
                row.update(fix_errors(simulation))
                print(f"{'':>8} fixes: {row['fixes']}, RMS {' / '.join(f'{1e3 * v:.2f}' for v in row['fix_rms_m'])} mm, NEES {row['fix_nees']:.2f} "
                      f"(without the stretch {row['fix_nees_without_stretch']:.2f}), stretch {row['stretch_median']:.3f}")
                rows.append(row)
    return rows


def fix_errors(simulation) -> dict:
    """The fixes (conic normals, the rings' edge bias calibrated into the covariance as the default
    front end does) of the noisy conics against those of the exact conics, paired by (frame, marker): RMS error (m), mean NEES (3 for honest covariances) with
    the lens's edge-noise stretch and as it would be without it (NEES times the stretch^2, the
    same calibrated edge noise), and the median stretch ``edge_noise_scale``."""
    flight = simulation.flight
    options = MeasurementOptions(edge_bias_px=None)
    noisy = {(f.frame, f.marker): f for f in fiducial_fixes(flight, options)}
    exact = {(f.frame, f.marker): f for f in fiducial_fixes(replace(flight, conics=simulation.truth_conics), options)}
    keys = sorted(set(noisy) & set(exact))
    errors = np.array([noisy[k].position_C - exact[k].position_C for k in keys])
    nees = np.array([e @ np.linalg.solve(noisy[k].covariance_C, e) for k, e in zip(keys, errors)])
    camera = flight.config.camera.model
    centres = camera.project(np.array([exact[k].position_C for k in keys]), distorted=False)
    stretch = edge_noise_scale(camera, centres)
    return {"fixes": len(keys), "fix_rms_m": np.sqrt(np.mean(errors**2, axis=0)).tolist(), "fix_nees": float(np.mean(nees)),
            "fix_nees_without_stretch": float(np.mean(nees * stretch**2)), "stretch_median": float(np.median(stretch))}


def estimate_flight(name: str, mount: str, seed: int, duration: float, flight) -> dict:
    """Batch and UKF on one flight: RMSE, the batch's RMS sigma, CPU time."""
    start = cpu_seconds()
    batch = run_smoother(flight, SmootherMethod.BATCH, SmootherOptions())
    middle = cpu_seconds()
    ukf = run_filter(flight, FilterMethod.UKF)
    end = cpu_seconds()
    b, u = rmse(batch.trajectory, flight.truth), rmse(ukf.trajectory, flight.truth)
    sigma = np.array([np.sqrt(np.mean(batch.trajectory.std[a] ** 2)) for a in ("east", "north", "up")])
    row = {"lens": name, "camera": mount, "seed": seed, "duration_s": duration, "conics": len(flight.conics),
           "off_axis_deg": off_axis_deg(flight), "batch_rmse_m": [float(v) for v in b], "batch_sigma_m": sigma.tolist(),
           "ukf_rmse_m": [float(v) for v in u], "batch_converged": bool(batch.diagnostics["converged"]),
           "batch_cpu_s": middle - start, "ukf_cpu_s": end - middle}
    print(f"{name:>8} {mount:>7} {seed:4d} {row['off_axis_deg']:6.1f} {' / '.join(f'{v:.4f}' for v in b):>24} "
          f"{' / '.join(f'{v:.2f}' for v in b / sigma):>18} {' / '.join(f'{v:.4f}' for v in u):>24} "
          f"{row['batch_cpu_s']:9.1f} {row['ukf_cpu_s']:7.1f}")
    return row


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
    for mount in ("nadir", "tilted"):
        for name in ("pinhole", "fisheye"):
            mine = [r for r in estimation if r["lens"] == name and r["camera"] == mount]
            summary[f"{name}, {mount}"] = {key: np.sqrt(np.mean(np.square([r[key] for r in mine]), axis=0)).tolist()
                                           for key in ("batch_rmse_m", "batch_sigma_m", "ukf_rmse_m", "fix_rms_m")}
            summary[f"{name}, {mount}"]["fix_nees"] = float(np.mean([r["fix_nees"] for r in mine]))
            summary[f"{name}, {mount}"]["fix_nees_without_stretch"] = float(np.mean([r["fix_nees_without_stretch"] for r in mine]))
    print("\nRMS over seeds:", json.dumps(summary))
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({"conics": conics, "estimation": estimation, "summary": summary, "fisheye_distortion": FISHEYE_D,
                                   "camera_tilt_deg": CAMERA_TILT_DEG,
                                   "provenance": provenance()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
