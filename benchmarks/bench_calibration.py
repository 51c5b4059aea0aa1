"""Camera-calibration benchmark: ``vision.calibration`` on boards rendered by ``fgloc.sim.boards``
with known intrinsics (pinhole and fisheye): chessboards, circle grids (cv2.findCirclesGrid) and
ring grids (fgloc's own ellipse detector), views spread over the image, defocus blur and sensor
noise, one outlier view (taken after a zoom change) among them.

Run: ``.venv/bin/python benchmarks/bench_calibration.py [--width 1280 --height 720 --views 18 --seeds 0-2 --boards chessboard,circles,rings]``.
Prints a table and writes ``benchmarks/results/calibration.json``. Must show: focal length and
principal point within 0.3 % of the focal length, projection within 1 px of the true camera's over
the central 80 % of the image, the outlier view rejected.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

from fgloc.base.geometry.camera import LensModel
from fgloc.sim.boards import BoardRenderer, Chessboard, CircleGrid, TrueCamera, spread_poses
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)
from vision.calibration import calibrate, detect, parse_board

RESULTS = Path(__file__).resolve().parent / "results" / "calibration.json"
BLUR, NOISE = 0.8, 2.0  # px Gaussian sigma, grey levels
BOARDS = {  # the rendered board and the --board text calibrate-camera is given
    "chessboard": (Chessboard(9, 6, 0.03), "chessboard:9x6:0.03"),
    "circles": (CircleGrid(7, 5, 0.04), "circles:7x5:0.04"),
    "rings": (CircleGrid(7, 5, 0.04, diameter=0.7, hole=0.35), "rings:7x5:0.04:0.5"),
}


def true_camera(model: LensModel, width: int, height: int) -> TrueCamera:
    """A GoPro-like camera: 90 deg pinhole with strong barrel distortion, or a 118 deg equidistant fisheye."""
    if model is LensModel.PINHOLE_RADTAN:
        f = 0.5 * width / np.tan(np.radians(45.0))
        D = np.array([-0.25, 0.07, 0.0004, -0.0003, -0.008])
    else:
        f = width / np.radians(118.0)
        D = np.array([0.05, -0.02, 0.004, -0.001])
    K = np.array([[f, 0.0, width / 2 + 0.011 * width], [0.0, f * 1.001, height / 2 - 0.011 * height], [0.0, 0.0, 1.0]])
    return TrueCamera(model, K, D, width, height)


def projection_error(truth: TrueCamera, K: np.ndarray, D: np.ndarray) -> float:
    w, h = truth.width, truth.height
    u, v = np.meshgrid(np.linspace(0.1 * w, 0.9 * w, 61), np.linspace(0.1 * h, 0.9 * h, 61))
    pixels = np.column_stack([u.ravel(), v.ravel()])
    rays = truth.rays(pixels)
    estimate = TrueCamera(truth.model, K, D, w, h).project(np.column_stack([rays, np.ones(len(rays))]))
    return float(np.linalg.norm(estimate - pixels, axis=1).max())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--views", type=int, default=18)
    parser.add_argument("--seeds", default="0-2")
    parser.add_argument("--boards", default="chessboard,circles,rings")
    args = parser.parse_args()
    first, _, last = args.seeds.partition("-")
    rows = []
    print(f"{'board':>10} {'model':>8} {'seed':>4} {'found':>5} {'kept':>4} {'outlier':>8} {'RMS px':>6} {'max |dK| % f':>12} {'proj px':>7} {'s':>5}")
    for board_name, model in itertools.product(args.boards.split(","), LensModel):
        board, text = BOARDS[board_name]
        spec = parse_board(text)
        truth = true_camera(model, args.width, args.height)
        renderer = BoardRenderer(truth)
        for seed in range(int(first), int(last or first) + 1):
            rng = np.random.default_rng(seed)
            detections = []
            for k, (R, t) in enumerate(spread_poses(truth, board, args.views, rng, fill=0.4, max_tilt_deg=50.0)):
                points = detect(renderer.render(board, R, t, BLUR, NOISE, rng), spec)
                if points is not None:
                    detections.append((f"view_{k:02d}", points))
            other = TrueCamera(model, truth.K @ np.diag([1.15, 1.15, 1.0]), truth.distortion * 2.0, truth.width, truth.height)
            R, t = spread_poses(other, board, 1, rng, fill=0.4)[0]
            points = detect(BoardRenderer(other).render(board, R, t, BLUR, NOISE, rng), spec)
            if points is not None:
                detections.append(("zoomed", points))
            start, cpu = time.perf_counter(), time.process_time()
            result = calibrate(detections, spec, (truth.width, truth.height), model)
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu
            f = truth.K[0, 0]
            errors = [result.K[0, 0] - truth.K[0, 0], result.K[1, 1] - truth.K[1, 1], result.K[0, 2] - truth.K[0, 2], result.K[1, 2] - truth.K[1, 2]]
            views = {v.name: v for v in result.views}
            row = {"board": text, "model": model.value, "seed": seed, "views_rendered": args.views + 1, "views_found": len(detections),
                   "views_kept": sum(v.kept for v in result.views), "outlier_rejected": "zoomed" in views and not views["zoomed"].kept,
                   "rms_px": result.rms, "view_rms_px": [v.rms for v in result.views],
                   "error_fx_fy_cx_cy_percent_of_f": [100.0 * e / f for e in errors], "max_error_percent_of_f": 100.0 * max(map(abs, errors)) / f,
                   "projection_error_central80_px": projection_error(truth, result.K, result.distortion), "fit_wall_s": wall, "fit_cpu_s": cpu,
                   "true_K": truth.K.tolist(), "true_distortion": truth.distortion.tolist(), "K": result.K.tolist(), "distortion": list(map(float, result.distortion))}
            rows.append(row)
            print(f"{board_name:>10} {model.value:>8} {seed:>4} {row['views_found']:>5} {row['views_kept']:>4} {str(row['outlier_rejected']):>8} {result.rms:>6.3f} "
                  f"{row['max_error_percent_of_f']:>12.3f} {row['projection_error_central80_px']:>7.3f} {wall:>5.1f}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({"width": args.width, "height": args.height, "views": args.views, "blur_px": BLUR, "noise_grey": NOISE,
                                   "boards": [BOARDS[b][1] for b in args.boards.split(",")], "rows": rows, "provenance": provenance()}, indent=2) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
