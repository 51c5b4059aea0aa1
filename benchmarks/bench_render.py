"""Renderer benchmark: frames/s of fgloc.sim.render at 2704x1520 on one core, with and without
writing the video, grayscale and BGR.

Run: ``.venv/bin/python benchmarks/bench_render.py [--frames 30] [--scenario flight2]``. Renders
``--frames`` consecutive frames of a short simulated flight (after the one-time asset build, timed
separately) with ``cv2.setNumThreads(1)``; per frame it records wall time and process CPU time,
and reports medians (the machine is shared: wall medians are noisy, CPU medians less so). The video
mode includes MPEG-4 ('mp4v') encoding through cv2.VideoWriter. Prints a table and writes
``benchmarks/results/render.json``. Target: at least 15 frames/s (gray) on one core. Also reports
how far independently detected ring edges (the tests' finder) lie from the truth conics.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from fgloc.sim import simulate
from fgloc.sim.render import VIDEO_FOURCC, ColorMode, Scene, render_frame

RESULTS = Path(__file__).resolve().parent / "results" / "render.json"
# The independent sub-pixel edge finder of the tests (tests/test_sim_render.py).
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_sim_render import edge_errors  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)


def _accuracy(world, scene: Scene, stamps: np.ndarray) -> dict:
    """Sampson distances (px) of independently found, undistorted ring edge points to the truth
    conics (rays clear of the rope), over all visible rings of the given frames."""
    camera = world.config.camera.model
    errors, rings = [], 0
    for t in stamps:
        frame = render_frame(world, scene, float(t))
        for truth in frame.rings:
            errors.append(edge_errors(frame, truth, camera))
            rings += 1
    errors = np.concatenate(errors)
    return {
        "rings": rings,
        "edge_points": int(len(errors)),
        "median_px": float(np.median(errors)),
        "p95_px": float(np.percentile(errors, 95)),
        "max_px": float(np.max(errors)),
    }


def _measure(world, scene: Scene, stamps: np.ndarray, video: bool) -> dict:
    """Per-frame wall and CPU times (s) of rendering (and encoding) every stamp."""
    camera = world.config.camera.model
    wall, cpu = [], []
    with tempfile.TemporaryDirectory() as folder:
        writer = None
        if video:
            path = os.path.join(folder, "video.mp4")
            writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*VIDEO_FOURCC), 30.0, (camera.width, camera.height), scene.channels == 3)
            if not writer.isOpened():
                raise RuntimeError("cv2.VideoWriter does not open an mp4v .mp4 in this OpenCV build")
        for t in stamps:
            w0, c0 = time.perf_counter(), time.process_time()
            frame = render_frame(world, scene, float(t))
            if writer is not None:
                writer.write(frame.image)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.process_time() - c0)
        if writer is not None:
            w0, c0 = time.perf_counter(), time.process_time()
            writer.release()
            wall[-1] += time.perf_counter() - w0
            cpu[-1] += time.process_time() - c0
    wall_median, cpu_median = float(np.median(wall)), float(np.median(cpu))
    return {
        "frames": len(stamps),
        "wall_ms_median": 1e3 * wall_median,
        "wall_ms_p90": 1e3 * float(np.percentile(wall, 90)),
        "cpu_ms_median": 1e3 * cpu_median,
        "fps_wall_median": 1.0 / wall_median,
        "fps_cpu_median": 1.0 / cpu_median,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--scenario", default="flight2")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    cv2.setNumThreads(1)

    simulation = simulate(args.scenario, seed=args.seed, duration=6.0 + args.frames / 30.0)
    world = simulation.world
    stamps = simulation.flight.frames.t[90 : 90 + args.frames]  # after the hover, moving
    camera = world.config.camera.model
    rows = []
    for color in (ColorMode.GRAY, ColorMode.BGR):
        scene = Scene.from_seed(args.seed, color=color)
        w0, c0 = time.perf_counter(), time.process_time()
        render_frame(world, scene, float(stamps[0]))  # builds texture pyramid, maps, noise bank
        setup = {"setup_wall_s": time.perf_counter() - w0, "setup_cpu_s": time.process_time() - c0}
        for video in (False, True):
            result = _measure(world, scene, stamps, video)
            rows.append({"color": color.value, "video": video, **result, **(setup if not video else {})})

    print(f"render benchmark: {camera.width}x{camera.height}, {args.scenario} seed {args.seed}, {args.frames} frames, 1 thread")
    print(f"{'mode':<14}{'wall ms':>9}{'p90 ms':>9}{'cpu ms':>9}{'fps wall':>10}{'fps cpu':>9}")
    for row in rows:
        mode = f"{row['color']}{' +video' if row['video'] else ''}"
        print(
            f"{mode:<14}{row['wall_ms_median']:>9.1f}{row['wall_ms_p90']:>9.1f}{row['cpu_ms_median']:>9.1f}"
            f"{row['fps_wall_median']:>10.1f}{row['fps_cpu_median']:>9.1f}"
        )
    accuracy = _accuracy(world, Scene.from_seed(args.seed), stamps[:: max(len(stamps) // 10, 1)])
    print(
        f"ring edges vs truth conics ({accuracy['rings']} rings, {accuracy['edge_points']} points): "
        f"median {accuracy['median_px']:.3f} px, p95 {accuracy['p95_px']:.3f} px, max {accuracy['max_px']:.3f} px"
    )
    for row in rows:
        if "setup_wall_s" in row:
            print(f"one-time assets ({row['color']}): {row['setup_wall_s']:.2f} s wall, {row['setup_cpu_s']:.2f} s cpu")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {
                "benchmark": "render",
                "resolution": [camera.width, camera.height],
                "scenario": args.scenario,
                "seed": args.seed,
                "threads": 1,
                "opencv": cv2.__version__,
                "machine": platform.machine(),
                "load_average": list(os.getloadavg()),
                "note": "shared, noisy machine: medians; cpu = process time (less affected by other load)",
                "results": rows,
                "edge_accuracy": accuracy,
                "provenance": provenance(),
            },
            indent=2,
        )
    )
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
