"""Vision speed and memory against the video's length: ``fgloc vision`` on a rendered 2704 x 1520 flight.

    .venv/bin/python benchmarks/bench_vision.py [--flight DIR | --cache /tmp/fgloc_vision] [--seed 1]
        [--lengths 20,60,120] [--reference 20] [--profile 15] [--out benchmarks/results/vision.json]

The flight is flight2 rendered once (``fgloc simulate --render``, niced) into ``--cache`` and reused,
or any flight directory with a video given by ``--flight``. For each length L the first L seconds of
its frames run through :func:`vision.pipeline.run_vision` and :func:`vision.pipeline.write_conics`
(into a temporary folder: the input is never modified) in a process of their own, waited for with
``os.wait4``: CPU time is user + sys of that process (all its threads: the reader, FFmpeg's
decoding threads, OpenCV's), peak memory the kernel's ``ru_maxrss``. The child reports the wall
time of the run, the CPU and wall time per stage (:class:`vision.types.Stage`) and its resident
memory before the first frame, so the growth over the run is seen apart from the libraries.

Also measured: the reference conversion (whole frames made grey, ``roi_conversion=False``) on the
first ``--reference`` seconds, whose conics must equal the default's; decoding alone (the floor
the video sets); and, with ``--profile S``, a cProfile of the processing thread (CPU time) on the
first S seconds. The machine is shared with other jobs: wall frames/s there are a lower bound of
what an idle 2-core machine gives (CPU frames/s and the cores used say what the run needs), so the
load average is recorded before each run.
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

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = Path(__file__).resolve().parent / "results" / "vision.json"
FGLOC = Path(sys.executable).with_name("fgloc")


def rendered_flight(cache: Path, seed: int, seconds: float) -> Path:
    """flight2 of ``seconds`` rendered into ``cache`` (reused when complete)."""
    directory = cache / f"flight2_seed{seed}_{seconds:g}s"
    if not (directory / "video.mp4").is_file():
        print(f"rendering {directory} (minutes)", flush=True)
        subprocess.run(["nice", "-n", "10", str(FGLOC), "simulate", "--scenario", "flight2", "--seed", str(seed), "--duration", f"{seconds:g}",
                        "--render", "--out", str(directory), "--force"], check=True)
    return directory


def _rows(directory: Path, seconds: float | None) -> list[int] | None:
    from fgloc.base.flight import FRAMES_CSV, read_frames

    if seconds is None:
        return None
    t = read_frames(directory / FRAMES_CSV).t
    return [int(r) for r in np.flatnonzero(t < t[0] + seconds - 1e-9)]


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def child(directory: Path, seconds: float | None, mode: str, conics_out: Path | None) -> dict:
    """One measured run in this process (see module doc); ``mode``: lazy, whole or decode."""
    from vision.pipeline import PipelineConfig, run_vision, write_conics
    from vision.types import Stage
    from vision.video import iterate_frames

    rows = _rows(directory, seconds)
    rss_before = _rss_mb()
    if mode == "decode":
        start, cpu = time.perf_counter(), time.process_time()
        count = sum(1 for _ in iterate_frames(directory, 4.0, rows))
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        return {"frames": count, "wall_s": wall, "cpu_s": cpu, "rss_before_mb": rss_before}
    settings = PipelineConfig(roi_conversion=(mode == "lazy"), keep_records=False)  # as fgloc vision runs it
    start, main_cpu = time.perf_counter(), time.thread_time()
    conics, stats = run_vision(directory, settings=settings, rows=rows)
    main_cpu = time.thread_time() - main_cpu
    with tempfile.TemporaryDirectory() as folder:
        began, began_cpu = time.perf_counter(), time.thread_time()
        write_conics(Path(folder), conics)
        write_wall, write_cpu = time.perf_counter() - began, time.thread_time() - began_cpu
    wall = time.perf_counter() - start
    if conics_out is not None:
        np.savez(conics_out, frame=conics.frame, marker=conics.marker, ring=conics.ring, coefficients=conics.coefficients, score=conics.score)
    n = max(stats.frames, 1)
    return {
        "frames": stats.frames, "conics": len(conics), "wall_s": wall, "run_wall_s": stats.seconds, "run_cpu_s": stats.cpu_seconds,
        "rss_before_mb": rss_before, "main_thread_cpu_s": main_cpu, "other_threads_cpu_s": stats.cpu_seconds - main_cpu,
        "ms_per_frame_cpu": {**{k: 1e3 * v / n for k, v in stats.stage_cpu_seconds.items()}, "write": 1e3 * write_cpu / n},
        "ms_per_frame_wall": {**{k: 1e3 * v / n for k, v in stats.stage_seconds.items()}, "write": 1e3 * write_wall / n},
        "stages": [s.value for s in Stage], "tracked_markers": stats.tracked_markers, "detected_markers": stats.detected_markers,
    }


def measured(directory: Path, seconds: float | None, mode: str, conics_out: Path | None = None) -> dict:
    """:func:`child` in a process of its own, with that process's CPU time and peak memory."""
    load = os.getloadavg()
    command = [sys.executable, __file__, "--child", str(directory), "--mode", mode, "--seconds", "all" if seconds is None else f"{seconds:g}"]
    if conics_out is not None:
        command += ["--conics-out", str(conics_out)]
    start = time.perf_counter()
    process = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    output = process.stdout.read()
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - start
    if status != 0:
        raise RuntimeError(f"{' '.join(command)} failed ({status})")
    result = json.loads(output.strip().splitlines()[-1])
    cpu = usage.ru_utime + usage.ru_stime
    frames = result["frames"]
    result.update({
        "mode": mode, "seconds": seconds, "load_average_before": list(load), "process_wall_s": wall, "process_cpu_s": cpu,
        "peak_rss_mb": usage.ru_maxrss / 1024, "wall_fps": frames / result["wall_s"], "cores_used": (result.get("run_cpu_s") or result["cpu_s"]) / (result.get("run_wall_s") or result["wall_s"]),
        # frames per CPU second of the run itself (the process's CPU also holds imports and the flight's loading)
        "cpu_fps": frames / (result.get("run_cpu_s") or result["cpu_s"]),
        "process_cpu_fps": frames / cpu,
    })
    if "main_thread_cpu_s" in result:
        # Two cores, each thread group on its own: the busier group sets the pace (a bound from
        # this run's CPU times, for a machine without other jobs; not a measured wall time).
        result["idle_two_core_fps_bound"] = frames / max(result["main_thread_cpu_s"], result["other_threads_cpu_s"])
    print(f"  {mode:6s} {seconds if seconds is not None else 'all'} s: {frames} frames, wall {result['wall_fps']:.1f} fps, CPU {result['cpu_fps']:.1f} fps "
          f"(process {result['process_cpu_fps']:.1f}), 2-core bound {result.get('idle_two_core_fps_bound', float('nan')):.1f} fps, cores {result['cores_used']:.2f}, peak RSS {result['peak_rss_mb']:.0f} MB "
          f"(before the frames {result['rss_before_mb']:.0f} MB), load {load[0]:.1f}", flush=True)
    return result


def profile(directory: Path, seconds: float, top: int = 25) -> list[dict]:
    """cProfile (this thread's CPU time) of a run on the first ``seconds``: the top functions by own time."""
    import cProfile
    import pstats

    from vision.pipeline import run_vision

    rows = _rows(directory, seconds)
    run_vision(directory, rows=rows[:3])  # compiled kernels loaded before the profile
    profiler = cProfile.Profile(time.thread_time)
    profiler.enable()
    run_vision(directory, rows=rows)
    profiler.disable()
    stats = pstats.Stats(profiler)
    entries = []
    for (file, line, name), (calls, _, own, cumulative, _) in stats.stats.items():
        entries.append({"function": f"{Path(file).name}:{line}({name})", "calls": calls, "own_s": own, "cumulative_s": cumulative, "per_frame_ms": 1e3 * own / len(rows)})
    return sorted(entries, key=lambda e: -e["own_s"])[:top]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flight", type=Path, default=None, help="A flight directory with video.mp4 (default: flight2 rendered into --cache).")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_vision")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--lengths", default="20,60,120", help="Seconds of video per run (comma-separated).")
    parser.add_argument("--reference", type=float, default=20.0, help="Seconds run with whole-frame conversion too (0: none).")
    parser.add_argument("--profile", type=float, default=15.0, help="Seconds profiled (0: none).")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--mode", default="lazy", help=argparse.SUPPRESS)
    parser.add_argument("--seconds", default="all", help=argparse.SUPPRESS)
    parser.add_argument("--conics-out", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        seconds = None if args.seconds == "all" else float(args.seconds)
        print(json.dumps(child(args.child, seconds, args.mode, args.conics_out)))
        return

    lengths = [float(x) for x in args.lengths.split(",")]
    directory = args.flight or rendered_flight(args.cache, args.seed, max(lengths))
    from fgloc.base.flight import FLIGHT_YAML, FRAMES_CSV, read_config, read_frames

    config = read_config(directory / FLIGHT_YAML)
    frames = read_frames(directory / FRAMES_CSV)
    video = directory / "video.mp4"
    import yaml

    metadata = (yaml.safe_load((directory / FLIGHT_YAML).read_text()) or {}).get("metadata") or {}
    record = {
        "benchmark": "vision", "flight": {"scenario": metadata.get("scenario", directory.name), "seed": metadata.get("seed"),
                                          "frames": len(frames), "seconds": float(frames.t[-1] - frames.t[0]), "fps": config.camera.fps,
                                          "resolution": [config.camera.model.width, config.camera.model.height],
                                          "video_mb": video.stat().st_size / 1e6},
        "note": "machine shared with other jobs: wall frames/s are lower bounds for an idle machine; CPU frames/s = frames / (user + sys) of the run",
        "runs": [], "reference": None, "decode_only": None, "profile": None,
    }
    print(f"flight {directory}: {len(frames)} frames", flush=True)
    with tempfile.TemporaryDirectory() as scratch:
        if args.reference > 0:
            lazy_conics, whole_conics = Path(scratch) / "lazy.npz", Path(scratch) / "whole.npz"
            whole = measured(directory, args.reference, "whole", whole_conics)
            lazy = measured(directory, args.reference, "lazy", lazy_conics)
            a, b = np.load(lazy_conics), np.load(whole_conics)
            same_rows = all(np.array_equal(a[k], b[k]) for k in ("frame", "marker", "ring"))
            record["reference"] = {"whole": whole, "lazy": lazy, "same_rows": bool(same_rows), "conics": int(len(a["frame"])),
                                   "max_coefficient_difference": float(np.abs(a["coefficients"] - b["coefficients"]).max()) if same_rows else None,
                                   "max_score_difference": float(np.abs(a["score"] - b["score"]).max()) if same_rows else None,
                                   "cpu_ratio_whole_over_lazy": whole["run_cpu_s"] / lazy["run_cpu_s"]}
            print(f"  lazy vs whole-frame conversion: same rows {same_rows}, max |coefficient difference| {record['reference']['max_coefficient_difference']}", flush=True)
        record["decode_only"] = measured(directory, min(lengths), "decode")
        for seconds in lengths:
            record["runs"].append(measured(directory, seconds, "lazy"))
    if args.profile > 0:
        record["profile"] = {"seconds": args.profile, "top": profile(directory, args.profile)}
        for e in record["profile"]["top"][:12]:
            print(f"  {e['per_frame_ms']:6.2f} ms/frame  {e['calls']:7d}  {e['function']}")
    runs = record["runs"]
    if len(runs) >= 2:
        x = np.array([r["frames"] for r in runs], float)
        y = np.array([r["peak_rss_mb"] for r in runs])
        slope = float(np.polyfit(x, y, 1)[0])
        record["peak_rss_growth_mb_per_minute"] = slope * 60 * config.camera.fps
    print()
    print("| video s | frames | wall fps | CPU fps | cores used | peak RSS MB | RSS before frames MB |")
    print("|---|---|---|---|---|---|---|")
    for r in runs:
        print(f"| {r['seconds']:g} | {r['frames']} | {r['wall_fps']:.1f} | {r['cpu_fps']:.1f} | {r['cores_used']:.2f} | {r['peak_rss_mb']:.0f} | {r['rss_before_mb']:.0f} |")
    if "peak_rss_growth_mb_per_minute" in record:
        print(f"peak RSS growth: {record['peak_rss_growth_mb_per_minute']:.1f} MB per minute of video")
    record["provenance"] = provenance()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
