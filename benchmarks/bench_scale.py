"""Scale benchmark: CPU time and peak memory of every stage against the flight's length.

    .venv/bin/python benchmarks/bench_scale.py [--scenario survey30] [--durations 60,180,600,1800]
        [--stages simulate,ukf,batch,fixed-lag,compare] [--compare-methods ukf,batch]
        [--cache /tmp/fgloc_scale] [--out benchmarks/results/scale.json]

Each stage is one ``fgloc`` command in its own process (simulate at conic level, filter, smooth
--method batch, smooth --method fixed-lag, compare), waited for with ``os.wait4``: its CPU time is
user + sys of that process and its peak memory the kernel's ``ru_maxrss``, so nothing of one
stage (imported libraries, caches, garbage) counts toward another. The simulated flights are
cached under ``--cache`` (one folder per scenario, duration and seed) and reused: a 30-minute
simulation takes minutes. Per stage, a least-squares line through the durations gives CPU seconds
and MB per flight-minute and the constant; "x real time" is flight seconds per CPU second. The
accuracy (RMSE per E/N/U axis against truth.csv) of each estimate is recorded beside its cost, so
that a faster stage can be seen to estimate the same. CPU times on the shared 2-core machine grow
with its load (caches, memory bandwidth); the JSON records the load average before each stage.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evaluation.metrics import rmse  # noqa: E402
from provenance import git_commit, provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)
from fgloc.base.flight import ESTIMATE_CSV, TRUTH_CSV, read_trajectory  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "scale.json"
FGLOC = Path(sys.executable).with_name("fgloc")
STAGES = ("simulate", "ukf", "batch", "fixed-lag", "compare")
MEMORY_TARGET_MB = 1024.0


@dataclass
class StageRun:
    """One stage's process: CPU seconds (user + sys, its child processes included), peak RSS (MB) of
    its largest process, wall seconds, exit code; sampled: the peak sum of RSS over its process tree
    (MB), the peak sum of PSS over it (MB: shared pages split among the processes that map them, so
    the libraries every process loads count once) and each process's peak RSS (``processes``: label
    and MB, largest first)."""

    cpu_s: float
    peak_rss_mb: float
    wall_s: float
    returncode: int
    load_before: float
    peak_tree_rss_mb: float | None = None
    processes: list | None = None
    peak_tree_pss_mb: float | None = None


TREE_SAMPLE_S = 0.2  # s between samples of the process tree's memory


def _kb_field(text: str, name: str) -> float:
    """The MB of a ``name: <kB> kB`` line of a /proc file."""
    return next(int(line.split()[1]) for line in text.splitlines() if line.startswith(name)) / 1024.0


def _tree_rss(pid: int, labels: dict[int, str], pss: dict[int, float] | None = None) -> dict[int, float]:
    """VmRSS (MB) of ``pid`` and each of its descendants (/proc; a process gone between two reads
    is left out); their PSS (MB, smaps_rollup) into ``pss`` when given. ``labels`` collects a short
    name of each process seen (its command's module or subcommand)."""
    found, pending = {}, [pid]
    while pending:
        current = pending.pop()
        try:
            found[current] = _kb_field(Path(f"/proc/{current}/status").read_text(), "VmRSS:")
            if pss is not None:
                pss[current] = _kb_field(Path(f"/proc/{current}/smaps_rollup").read_text(), "Pss:")
            if current not in labels:
                words = Path(f"/proc/{current}/cmdline").read_bytes().split(b"\0")
                job = next((w.decode() for w in words if w.endswith(b".job")), None)
                labels[current] = Path(job).name.split(".")[1] if job else " ".join([Path(words[1].decode()).name, *(w.decode() for w in words[2:3])])
            for task in Path(f"/proc/{current}/task").iterdir():
                pending += [int(child) for child in (task / "children").read_text().split()]
        except (OSError, ValueError, StopIteration):
            continue
    return found


def run_measured(command: list[str], log: Path) -> StageRun:
    """Run ``command`` as a child process and measure it alone (``os.wait4`` of its pid: CPU of it and
    its children, ru_maxrss of its largest process), with a thread sampling the RSS of its process
    tree every :data:`TREE_SAMPLE_S` s: a stage that runs its steps in processes of their own holds
    the parent's memory and a step's at once (the sum counts shared libraries once per process, an
    upper bound)."""
    load = os.getloadavg()[0]
    start = time.perf_counter()
    tree_peak, tree_pss_peak, peaks, labels = [0.0], [0.0], {}, {}
    with open(log, "w") as out:
        process = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "COLUMNS": "120"})
        running = threading.Event()
        running.set()

        def sample() -> None:
            while running.is_set():
                pss: dict[int, float] = {}
                found = _tree_rss(process.pid, labels, pss)
                tree_peak[0] = max(tree_peak[0], sum(found.values()))
                tree_pss_peak[0] = max(tree_pss_peak[0], sum(pss.values()))
                for pid, mb in found.items():
                    peaks[pid] = max(peaks.get(pid, 0.0), mb)
                time.sleep(TREE_SAMPLE_S)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        _, status, usage = os.wait4(process.pid, 0)
        running.clear()
        sampler.join()
    process.returncode = os.waitstatus_to_exitcode(status)
    largest = sorted(((labels.get(pid, str(pid)), round(mb, 1)) for pid, mb in peaks.items()), key=lambda item: -item[1])
    return StageRun(usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0, time.perf_counter() - start, process.returncode, load,
                    tree_peak[0], largest[:8], tree_pss_peak[0])


def stage_command(stage: str, flight: Path, out: Path, compare_methods: str) -> list[str]:
    """The ``fgloc`` command of a stage on a cached flight directory."""
    if stage == "ukf":
        return [str(FGLOC), "filter", str(flight), "--out", str(out), "--force", "--accept-gated"]
    if stage in ("batch", "fixed-lag"):
        return [str(FGLOC), "smooth", str(flight), "--out", str(out), "--method", stage, "--force", "--accept-gated"]
    if stage == "compare":
        return [str(FGLOC), "compare", str(flight), "--out", str(out), "--methods", compare_methods, "--force"]
    raise ValueError(f"unknown stage {stage!r} (stages: {', '.join(STAGES)})")


def accuracy(flight: Path, out: Path) -> dict[str, float] | None:
    """RMSE (m) per axis of OUT/estimate.csv against the flight's truth, when both exist."""
    estimate, truth = out / ESTIMATE_CSV, flight / TRUTH_CSV
    if not (estimate.is_file() and truth.is_file()):
        return None
    values = rmse(read_trajectory(estimate), read_trajectory(truth))
    return {axis: float(v) for axis, v in zip(("east", "north", "up"), values)}


STRETCH_S = 150.0  # s: the stretches of a long flight whose RMSE spread says how much one short flight's RMSE varies


def stretch_accuracy(flight: Path, out: Path, length: float = STRETCH_S) -> dict | None:
    """RMSE (m) per axis over consecutive ``length`` s stretches of OUT/estimate.csv: per axis the
    list, its min, median and max. On a long flight this is the spread one flight of that length
    would show, against which a short flight's single RMSE is compared (like with like)."""
    estimate, truth = out / ESTIMATE_CSV, flight / TRUTH_CSV
    if not (estimate.is_file() and truth.is_file()):
        return None
    e, t = read_trajectory(estimate), read_trajectory(truth)
    edges = np.arange(e.t[0], e.t[-1] + 1e-9, length)
    per_axis: dict[str, list[float]] = {a: [] for a in ("east", "north", "up")}
    for t0 in edges:
        rows = (e.t >= t0) & (e.t < t0 + length)
        if rows.sum() < 2 or e.t[rows][-1] - e.t[rows][0] < 0.9 * length:
            continue  # a short remainder at the end is no stretch of this length
        for axis, v in zip(per_axis, rmse(e.select(rows), t)):
            per_axis[axis].append(float(v))
    if not per_axis["east"]:
        return None
    return {"length_s": length, **{a: {"rmse_m": v, "min": min(v), "median": float(np.median(v)), "max": max(v)} for a, v in per_axis.items()}}


def junctions(out: Path) -> dict[str, float] | None:
    """The windowed batch's junctions (fgloc.estimation.smoothing.windows) from OUT/diagnostics.json:
    how many, the largest position difference between neighbouring windows at a handover (m) and
    its largest ratio to the sigma there; None when the run had one window."""
    path = out / "diagnostics.json"
    if not path.is_file():
        return None
    found = json.loads(path.read_text()).get("junctions")
    if not found:
        return None
    return {"count": len(found), "windows": len(found) + 1,
            "max_difference_3d_m": max(j["difference_3d"] for j in found),
            "max_sigma_ratio": max(j["sigma_ratio"] for j in found)}


def fit_line(minutes: np.ndarray, values: np.ndarray) -> dict[str, float] | None:
    """Least-squares ``values = constant + per_minute * minutes`` (None with fewer than two lengths)."""
    if len(np.unique(minutes)) < 2:
        return None
    per_minute, constant = np.polyfit(minutes, values, 1)
    return {"per_minute": float(per_minute), "constant": float(constant)}


def measure(args: argparse.Namespace, save) -> list[dict]:
    """Every stage at every duration; ``save(rows)`` after each row, so a long run that is stopped
    keeps what it measured."""
    rows = []
    for duration in args.durations:
        folder = args.cache / f"{args.scenario}_{duration:g}s_seed{args.seed}"
        flight = folder / "flight"
        folder.mkdir(parents=True, exist_ok=True)
        if "simulate" in args.stages or not (flight / TRUTH_CSV).is_file():
            command = [str(FGLOC), "simulate", "--scenario", args.scenario, "--duration", f"{duration:g}", "--seed", str(args.seed),
                       "--out", str(flight), "--force"]
            commit = git_commit()  # the code this stage runs (the checkout may move on during a long run)
            run = run_measured(command, folder / "simulate.log")
            if run.returncode != 0:
                raise SystemExit(f"simulate {duration:g} s failed ({run.returncode}): see {folder / 'simulate.log'}")
            if "simulate" in args.stages:
                rows.append({"stage": "simulate", "duration_s": duration, "scenario": args.scenario, "commit": commit, **run.__dict__, "rmse_m": None})
                print_row(rows[-1])
                save(rows)
        for stage in args.stages:
            if stage == "simulate":
                continue
            out = folder / stage
            commit = git_commit()
            run = run_measured(stage_command(stage, flight, out, args.compare_methods), folder / f"{stage}.log")
            row = {"stage": stage, "duration_s": duration, "scenario": args.scenario, "commit": commit, **run.__dict__, "rmse_m": None if stage == "compare" else accuracy(flight, out)}
            if stage != "compare":
                row["stretch_rmse"] = stretch_accuracy(flight, out)
            if stage == "compare":
                row["compare_methods"] = args.compare_methods
            if stage == "batch":
                row["junctions"] = junctions(out)
            rows.append(row)
            print_row(row)
            save(rows)
    return rows


def print_row(row: dict) -> None:
    error = row["rmse_m"]
    accuracy_text = "" if not error else "  RMSE E/N/U " + "/".join(f"{100 * error[a]:.1f}" for a in ("east", "north", "up")) + " cm"
    print(f"{row['stage']:>10} {row['duration_s']:>6.0f} s  CPU {row['cpu_s']:8.1f} s  x{row['duration_s'] / row['cpu_s']:6.1f} real time  "
          f"peak RSS {row['peak_rss_mb']:7.0f} MB  tree {row.get('peak_tree_rss_mb') or float('nan'):7.0f} MB (PSS {row.get('peak_tree_pss_mb') or float('nan'):7.0f})  wall {row['wall_s']:7.1f} s  load {row['load_before']:.1f}  exit {row['returncode']}"
          + accuracy_text, flush=True)
    if row.get("processes") and len(row["processes"]) > 1:
        print("            processes' peak RSS: " + ", ".join(f"{name} {mb:.0f} MB" for name, mb in row["processes"]), flush=True)


def summarize_stages(rows: list[dict]) -> dict[str, dict]:
    """Per stage: the fitted growth of CPU and memory and the x-real-time at the longest flight."""
    summary = {}
    for stage in dict.fromkeys(r["stage"] for r in rows):
        mine = sorted((r for r in rows if r["stage"] == stage), key=lambda r: r["duration_s"])
        minutes = np.array([r["duration_s"] / 60.0 for r in mine])
        longest = mine[-1]
        summary[stage] = {
            "cpu_s_fit": fit_line(minutes, np.array([r["cpu_s"] for r in mine])),
            "peak_rss_mb_fit": fit_line(minutes, np.array([r["peak_rss_mb"] for r in mine])),
            "longest_s": longest["duration_s"],
            "x_real_time_longest": longest["duration_s"] / longest["cpu_s"],
            "peak_rss_mb_longest": longest["peak_rss_mb"],
            "peak_tree_rss_mb_longest": longest.get("peak_tree_rss_mb"),
            "peak_tree_pss_mb_longest": longest.get("peak_tree_pss_mb"),
            "memory_under_target": longest["peak_rss_mb"] < MEMORY_TARGET_MB,
        }
    return summary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="survey30")
    parser.add_argument("--seed", type=int, default=20)
    parser.add_argument("--durations", default="60,180,600,1800", help="Comma-separated flight durations (s).")
    parser.add_argument("--stages", default=",".join(STAGES), help=f"Comma-separated stages of {', '.join(STAGES)}.")
    parser.add_argument("--compare-methods", default="ukf,batch", help="Methods of the compare stage.")
    parser.add_argument("--cache", type=Path, default=Path("/tmp/fgloc_scale"), help="Folder of the cached flights and outputs.")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--append", action="store_true", help="Merge into --out: its rows of other stages and durations are kept.")
    parser.add_argument("--rescore", action="store_true",
                        help="Run nothing: recompute the accuracy (RMSE, stretch RMSE) of --out's rows of --stages/--durations from the "
                             "outputs cached under --cache (after the scoring changed), keeping their costs.")
    args = parser.parse_args()
    args.durations = [float(d) for d in args.durations.split(",") if d.strip()]
    args.stages = [s.strip() for s in args.stages.split(",") if s.strip()]
    unknown = [s for s in args.stages if s not in STAGES]
    if unknown:
        parser.error(f"unknown stages {unknown} (stages: {', '.join(STAGES)})")

    earlier = json.loads(args.out.read_text()) if (args.append or args.rescore) and args.out.is_file() else None
    if args.rescore:
        if earlier is None:
            parser.error(f"--rescore needs an existing {args.out}")
        for row in earlier["rows"]:
            if row["stage"] in args.stages and row["stage"] not in ("simulate", "compare") and row["duration_s"] in args.durations:
                folder = args.cache / f"{row['scenario']}_{row['duration_s']:g}s_seed{args.seed}"
                row["rmse_m"] = accuracy(folder / "flight", folder / row["stage"])
                row["stretch_rmse"] = stretch_accuracy(folder / "flight", folder / row["stage"])
                print_row(row)
        earlier["summary"] = summarize_stages(earlier["rows"])
        args.out.write_text(json.dumps(earlier, indent=1) + "\n")
        print(f"rescored {args.out}")
        return 0

    def save(rows: list[dict]) -> dict:
        measured = {(r["stage"], r["duration_s"]) for r in rows}
        kept = [r for r in (earlier or {}).get("rows", []) if (r["stage"], r["duration_s"]) not in measured]
        rows = kept + rows
        summary = summarize_stages(rows)
        stages = [s for s in STAGES if any(r["stage"] == s for r in rows)]
        result = {
            "scenario": args.scenario, "seed": args.seed, "durations_s": sorted({r["duration_s"] for r in rows}), "stages": stages,
            "memory_target_mb": MEMORY_TARGET_MB, "rows": rows, "summary": summary,
            "measurement": "each stage an fgloc process; CPU = user + sys (its child processes included) and peak RSS = ru_maxrss "
                           "(its largest process) from os.wait4; peak_tree_rss_mb: the sum of VmRSS over its process tree, "
                           "peak_tree_pss_mb: the sum of its PSS (smaps_rollup: shared pages split among the processes that map them) and "
                           f"processes: each one's VmRSS peak, sampled every {TREE_SAMPLE_S} s",
            "provenance": provenance(earlier.get("provenance") if kept else None),
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
        return summary

    summary = save(measure(args, save))
    print(f"\n{'stage':>10} {'CPU s/min':>10} {'CPU const':>10} {'MB/min':>8} {'MB const':>9} {'x real time':>12} {'peak MB':>8}  (longest flight)")
    for stage, s in summary.items():
        cpu, rss = s["cpu_s_fit"] or {}, s["peak_rss_mb_fit"] or {}
        print(f"{stage:>10} {cpu.get('per_minute', float('nan')):10.2f} {cpu.get('constant', float('nan')):10.1f} "
              f"{rss.get('per_minute', float('nan')):8.1f} {rss.get('constant', float('nan')):9.0f} "
              f"{s['x_real_time_longest']:12.1f} {s['peak_rss_mb_longest']:8.0f}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
