"""Tracker and visual-processing benchmark (paper §IV-A tables) on rendered segments of flight1-3.

    .venv/bin/python benchmarks/bench_tracking.py [--seconds 40] [--start 20] [--flights flight1,flight2,flight3]

For each flight a segment is simulated (the scenario's own seed) and rendered at full resolution
(2704 x 1520) into a cache folder (video.mp4, frames.csv, truth_conics.csv). Then:

1. tracker table: each tracker (ours: mosse, kcf, dsst, kcf-dsst; peers from OpenCV contrib when
   ``.peers/venv`` exists, via benchmarks/peers_tracking.py) is initialized once per marker on the
   first frame's true box on the 676 x 380 downscaled video and never re-detected; first failure
   time (s; the segment length when it never failed, the earlier of the two markers) and mean FPS of
   the updates;
2. success rates VP / VPED of the whole pipeline (vision.pipeline.run_vision) against the truth;
3. pipeline speed on flight2 (decode + proposals/track + ROI detection): frames/s, median of
   ``--repeats`` runs (the machine is shared: medians, not minima).

Writes benchmarks/results/tracking.json and benchmarks/results/vision_pipeline.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from evaluation.tracking import first_failure, read_truth, success_rates, truth_track
from fgloc.base.flight import CONIC_COLUMNS, FRAMES_CSV, read_config, read_frames
from vision.pipeline import PipelineConfig, run_vision
from vision.tracking import TRACKER_NAMES, make_tracker
from vision.video import iterate_frames
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PEERS_PYTHON = ROOT / ".peers" / "venv" / "bin" / "python"
DOWNSCALE = 4.0


def render_segment(scenario: str, start: float, seconds: float, cache: Path) -> Path:
    """Simulate ``scenario`` up to ``start + seconds`` and render the frames of the segment into
    ``cache/<scenario>_<start>_<seconds>`` (reused when complete)."""
    from fgloc.sim import simulate, write_simulation_files
    from fgloc.sim.render import VIDEO_FOURCC, Scene, render_frame

    directory = cache / f"{scenario}_{start:g}_{seconds:g}"
    simulation = simulate(scenario, duration=start + seconds + 1.0)
    if (directory / "done").is_file():
        # Reuse only a rendering of this very simulation (the simulator may have changed since).
        cached = pd.read_csv(directory / "truth.csv")[["east", "north", "up"]].to_numpy(float)
        current = simulation.flight.truth.position
        if cached.shape == current.shape and np.abs(cached - current).max() < 1e-6:
            return directory
        print(f"  {directory} is from another simulation: rendering again", flush=True)
        (directory / "done").unlink()
    directory.mkdir(parents=True, exist_ok=True)
    write_simulation_files(simulation, directory)
    frames = simulation.flight.frames
    rows = np.flatnonzero((frames.t >= start) & (frames.t < start + seconds))
    camera = simulation.flight.config.camera.model
    writer = cv2.VideoWriter(str(directory / "video.mp4"), cv2.VideoWriter_fourcc(*VIDEO_FOURCC), simulation.flight.config.camera.fps, (camera.width, camera.height), False)
    scene = Scene.from_seed(simulation.seed)
    truth = []
    began = time.perf_counter()
    for k, row in enumerate(rows):
        t = float(frames.t[row])
        rendered = render_frame(simulation.world, scene, t)
        image = rendered.image if rendered.image.ndim == 2 else cv2.cvtColor(rendered.image, cv2.COLOR_BGR2GRAY)
        writer.write(image)
        for ring in rendered.rings:
            C = ring.conic / np.linalg.norm(ring.conic)
            truth.append([t, int(frames.frame[row]), ring.marker, ring.ring.value, C[0, 0], C[0, 1], C[1, 1], C[0, 2], C[1, 2], C[2, 2], ring.score])
        if k % 150 == 0:
            print(f"  {scenario}: rendered {k}/{len(rows)} frames ({time.perf_counter() - began:.0f} s)", flush=True)
    writer.release()
    pd.DataFrame({"frame": frames.frame[rows], "t": frames.t[rows]}).to_csv(directory / FRAMES_CSV, index=False, float_format="%.17g")
    pd.DataFrame(truth, columns=["t", "frame", "marker", "ring", *CONIC_COLUMNS, "score"]).to_csv(directory / "truth_conics.csv", index=False, float_format="%.17g")
    # The simulator's conic-level measurements stay beside, for the video-vs-conics comparison.
    if (directory / "conics.csv").is_file():
        os.replace(directory / "conics.csv", directory / "conics.sim.csv")
    (directory / "done").write_text("ok\n")
    return directory


def tracker_table(directory: Path, names: tuple[str, ...]) -> dict:
    """Endurance of each of our trackers on both markers of a segment (see module doc)."""
    config = read_config(directory / "flight.yaml")
    truth = read_truth(directory / "truth_conics.csv", config.camera.model)
    frames = read_frames(directory / FRAMES_CSV)
    smalls = [frame.small for frame in iterate_frames(directory, DOWNSCALE)]
    ids = [int(f) for f in frames.frame[: len(smalls)]]
    times = frames.t[: len(smalls)]
    results = {}
    for name in names:
        per_marker = {}
        for marker in config.marker_ids:
            centers_truth, radii = truth_track(truth, marker, ids)
            start = int(np.flatnonzero(np.isfinite(radii))[0])
            tracker = make_tracker(name)
            tracker.init(smalls[start], tuple(centers_truth[start] / DOWNSCALE), (2 * radii[start] / DOWNSCALE,) * 2)
            centers = np.full((len(smalls), 2), np.nan)
            centers[start] = centers_truth[start]
            began = time.perf_counter()
            for k in range(start + 1, len(smalls)):
                centers[k] = np.asarray(tracker.update(smalls[k]).center) * DOWNSCALE
            seconds = time.perf_counter() - began
            per_marker[marker] = first_failure(times[start:], centers[start:], centers_truth[start:], radii[start:], seconds)
        results[name] = {
            "failure_time": min(r.failure_time for r in per_marker.values()),
            "sequence_time": max(r.sequence_time for r in per_marker.values()),
            "fps": float(np.mean([r.fps for r in per_marker.values()])),
            "per_marker": {str(m): r.__dict__ for m, r in per_marker.items()},
        }
    return results


def tracking_tasks(directory: Path) -> dict:
    """The peers' task: frames to read, the initial truth boxes and the truth per frame."""
    config = read_config(directory / "flight.yaml")
    truth = read_truth(directory / "truth_conics.csv", config.camera.model)
    frames = read_frames(directory / FRAMES_CSV)
    ids = [int(f) for f in frames.frame]
    markers = {}
    for marker in config.marker_ids:
        centers, radii = truth_track(truth, marker, ids)
        markers[str(marker)] = {"centers": np.where(np.isfinite(centers), centers, -1).tolist(), "radii": np.nan_to_num(radii, nan=-1).tolist()}
    return {"directory": str(directory), "times": frames.t.tolist(), "downscale": DOWNSCALE, "markers": markers}


def peers_table(tasks: dict[str, dict]) -> dict | None:
    """Run benchmarks/peers_tracking.py in the peers' venv (OpenCV contrib trackers), if present."""
    if not PEERS_PYTHON.is_file():
        print("  (no .peers/venv: `make peers` runs OpenCV contrib's KCF, CSRT and legacy MOSSE)")
        return None
    with tempfile.TemporaryDirectory() as scratch:
        task_file, out_file = Path(scratch) / "tasks.json", Path(scratch) / "peers.json"
        task_file.write_text(json.dumps(tasks))
        subprocess.run([str(PEERS_PYTHON), str(ROOT / "benchmarks" / "peers_tracking.py"), str(task_file), str(out_file)], check=True)
        return json.loads(out_file.read_text())


def pipeline_runs(directory: Path, repeats: int, settings: PipelineConfig, rows=None) -> dict:
    """Success rates and speed of the pipeline on one segment (median over ``repeats`` runs);
    ``rows`` restricts it to those frames."""
    config = read_config(directory / "flight.yaml")
    truth = read_truth(directory / "truth_conics.csv", config.camera.model)
    runs = []
    for _ in range(repeats):
        conics, stats = run_vision(directory, settings=settings, rows=rows)
        runs.append((stats.fps, conics, stats))
    runs.sort(key=lambda r: r[0])
    fps, conics, stats = runs[len(runs) // 2]
    regions = pd.DataFrame(
        [(r.frame, reg.center[0], reg.center[1], reg.half_size) for r in stats.records for reg in r.regions], columns=["frame", "x", "y", "half"]
    )
    rates = success_rates(truth, regions, conics, [r.frame for r in stats.records])
    per_frame = {k: v / stats.frames * 1e3 for k, v in stats.stage_seconds.items()}
    return {
        "frames": stats.frames,
        "fps_median": fps,
        "fps_all": [r[0] for r in runs],
        "ms_per_frame_by_stage": per_frame,
        "detection_frames": stats.detection_frames,
        "tracked_markers": stats.tracked_markers,
        "detected_markers": stats.detected_markers,
        **rates,
    }


def end_to_end(directory: Path, scenario: str, start: float, seconds: float, methods: tuple[str, ...] = ("ukf", "batch")) -> dict:
    """Per-axis errors of the estimators on the segment twice: from the simulator's conic-level
    measurements (conics.sim.csv, cut to the segment) and from the rendered video through the vision
    pipeline; evaluated after ``start + 5`` s. Returns both and their ratio (video / conics)."""
    import shutil

    from fgloc.base.flight import conics_frame, read_trajectory
    from fgloc.app.pipeline import compare
    from fgloc.sim import simulate

    simulation = simulate(scenario, duration=start + seconds + 1.0)
    cached = pd.read_csv(directory / "truth.csv")[["east", "north", "up"]].to_numpy(float)
    if cached.shape != simulation.flight.truth.position.shape or np.abs(cached - simulation.flight.truth.position).max() > 1e-6:
        raise RuntimeError(f"{directory} was not rendered from the current simulation; render it again")
    if not (directory / "conics.sim.csv").is_file():  # segments cached before it was kept
        conics_frame(simulation.flight.conics).to_csv(directory / "conics.sim.csv", index=False, float_format="%.17g")
    results = {}
    with tempfile.TemporaryDirectory() as scratch:
        for mode in ("conics", "video"):
            flight = Path(scratch) / mode / "flight"
            shutil.copytree(directory, flight, ignore=shutil.ignore_patterns("video.mp4") if mode == "conics" else None)
            if mode == "conics":
                table = pd.read_csv(directory / "conics.sim.csv")
                times = pd.read_csv(directory / FRAMES_CSV)["t"]
                table[(table["t"] >= times.min() - 1e-9) & (table["t"] <= times.max() + 1e-9)].to_csv(flight / "conics.csv", index=False, float_format="%.17g")
            began = time.perf_counter()
            report = Path(scratch) / mode / "report"
            compare(flight, report, methods=list(methods), use_video=(mode == "video"), bound=False)
            truth = read_trajectory(flight / "truth.csv")
            results[mode] = {"seconds": time.perf_counter() - began}
            for name in methods:
                path = report / name / "estimate.csv"
                if not path.is_file():
                    continue
                estimate = read_trajectory(path)
                window = (estimate.t >= start + 5.0) & (estimate.t <= float(pd.read_csv(directory / FRAMES_CSV)["t"].max()))
                true = np.column_stack([np.interp(estimate.t[window], truth.t, truth.position[:, k]) for k in range(3)])
                error = estimate.position[window] - true
                results[mode][name] = {"me": np.mean(np.abs(error), axis=0).tolist(), "sd": np.std(error, axis=0).tolist(), "samples": int(window.sum())}
    results["ratio_me"] = {
        name: (np.asarray(results["video"][name]["me"]) / np.asarray(results["conics"][name]["me"])).tolist()
        for name in methods if name in results["conics"] and name in results["video"]
    }
    return results


def print_tracker_table(tracking: dict, flights: list[str]) -> None:
    """The paper's tracker table from tracking.json content."""
    print("\nTracker endurance: first failure time (s) per flight segment, mean FPS (676x380, update only)")
    rows = [("ours", n) for n in TRACKER_NAMES] + [("peers", n) for n in sorted((tracking["peers"] or {}).get(flights[0], {}))]
    print(f"{'tracker':<16}" + "".join(f"{f:>10}" for f in flights) + f"{'FPS':>10}")
    print(f"{'segment (s)':<16}" + "".join(f"{tracking['ours'][f][TRACKER_NAMES[0]]['sequence_time']:>10.1f}" for f in flights))
    for group, name in rows:
        table = tracking[group]
        cells = "".join(f"{table[f][name]['failure_time']:>10.1f}" for f in flights)
        fps = np.mean([table[f][name]["fps"] for f in flights])
        print(f"{(name if group == 'ours' else 'cv2 ' + name):<16}{cells}{fps:>10.0f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", default="flight1,flight2,flight3")
    parser.add_argument("--start", type=float, default=20.0)
    parser.add_argument("--seconds", type=float, default=40.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc-bench-tracking")
    parser.add_argument("--tracker", default="kcf", help="pipeline tracker")
    parser.add_argument("--e2e", action="store_true", help="also compare filter/smoother errors from video vs conic-level measurements on flight2")
    parser.add_argument("--only-peers", action="store_true", help="run only the OpenCV contrib trackers (make peers) and merge them into tracking.json")
    args = parser.parse_args()
    cv2.setNumThreads(2)
    flights = args.flights.split(",")
    directories = {}
    for name in flights:
        print(f"rendering {name} {args.start:g}-{args.start + args.seconds:g} s", flush=True)
        directories[name] = render_segment(name, args.start, args.seconds, args.cache)

    RESULTS.mkdir(parents=True, exist_ok=True)
    if args.only_peers:
        tracking = json.loads((RESULTS / "tracking.json").read_text())
        tracking["peers"] = peers_table({name: tracking_tasks(d) for name, d in directories.items()})
        tracking["provenance"] = provenance(tracking.get("provenance"))  # "ours" was measured at the earlier write
        (RESULTS / "tracking.json").write_text(json.dumps(tracking, indent=2))
        print_tracker_table(tracking, flights)
        return
    tracking = {"segment": {"start": args.start, "seconds": args.seconds, "downscale": DOWNSCALE}, "ours": {}, "peers": None}
    for name, directory in directories.items():
        tracking["ours"][name] = tracker_table(directory, TRACKER_NAMES)
    tracking["peers"] = peers_table({name: tracking_tasks(d) for name, d in directories.items()})
    tracking["provenance"] = provenance()
    (RESULTS / "tracking.json").write_text(json.dumps(tracking, indent=2))
    print_tracker_table(tracking, flights)

    settings = PipelineConfig(tracker=args.tracker)
    vision = {"segment": {"start": args.start, "seconds": args.seconds}, "settings": {k: str(v) for k, v in settings.__dict__.items()}, "flights": {}, "cpu_count": os.cpu_count()}
    for name, directory in directories.items():
        repeats = args.repeats if name == "flight2" else 1
        vision["flights"][name] = pipeline_runs(directory, repeats, settings)
    # Detection alone (no tracking: proposals + ellipse detection on every 4th frame), which
    # exercises the proposal network on every frame instead of only when a track is lost.
    for name, directory in directories.items():
        frames = len(pd.read_csv(directory / FRAMES_CSV))
        vision["flights"][name]["detection_only"] = pipeline_runs(directory, 1, PipelineConfig(use_tracking=False), rows=range(0, frames, 4))
    if args.e2e and "flight2" in directories:
        vision["end_to_end_flight2"] = end_to_end(directories["flight2"], "flight2", args.start, args.seconds)
    vision["provenance"] = provenance()
    (RESULTS / "vision_pipeline.json").write_text(json.dumps(vision, indent=2))
    print("\nVisual processing success rates and speed (2704x1520 video; machine shared: medians)")
    print(f"{'flight':<10}{'VP':>8}{'VPED':>8}{'wrong':>7}{'err px':>8}{'fps':>8}  ms/frame by stage")
    for name, r in vision["flights"].items():
        stages = " ".join(f"{k} {v:.1f}" for k, v in r["ms_per_frame_by_stage"].items())
        print(f"{name:<10}{100 * r['vp']:>7.1f}%{100 * r['vped']:>7.1f}%{r['wrong_conics']:>7}{r['median_center_error_px']:>8.3f}{r['fps_median']:>8.1f}  {stages}")
    print("\nDetection only (no tracking; every 4th frame): proposals + ellipse detection")
    for name, r in vision["flights"].items():
        d = r["detection_only"]
        print(f"{name:<10}{100 * d['vp']:>7.1f}%{100 * d['vped']:>7.1f}%{d['wrong_conics']:>7}{d['median_center_error_px']:>8.3f}{d['fps_median']:>8.1f}")
    if "end_to_end_flight2" in vision:
        e2e = vision["end_to_end_flight2"]
        print("\nEnd to end on flight2 (per-axis ME E/N/U, m): conic-level measurements vs video -> vision")
        for name in e2e["ratio_me"]:
            conics_me, video_me = e2e["conics"][name]["me"], e2e["video"][name]["me"]
            ratio = e2e["ratio_me"][name]
            print(f"{name:<10} conics {' '.join(f'{v:.3f}' for v in conics_me)}  video {' '.join(f'{v:.3f}' for v in video_me)}  ratio {' '.join(f'{v:.2f}' for v in ratio)}")


if __name__ == "__main__":
    sys.exit(main())
