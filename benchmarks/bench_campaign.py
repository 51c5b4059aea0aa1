"""Campaign machinery on this machine: a 200-run campaign with 1 and with 2 workers (speed-up), the
same with a worker killed a third of the way through, and a campaign whose client is killed halfway
and resumed; every table must equal the 1-worker one.

The runs are short (flight2, a few seconds, UKF and batch and the bound over many seeds) so that
the campaign's own overhead (scheduling, simulation cache, row files) is visible beside the work.
Wall time depends on what else the machine runs: the JSON records the load average before each step.

    .venv/bin/python benchmarks/bench_campaign.py [--seeds 67] [--duration 4] [--workdir DIR]

Writes ``benchmarks/results/campaign.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pandas as pd
import psutil
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from fgloc.app.campaign import load_spec, run_campaign  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "campaign.json"
NUMBERS = ("rmse_east", "rmse_north", "rmse_up", "err_rope_length", "err_dt_z", "crb_up")


def _numbers(table: pd.DataFrame) -> pd.DataFrame:
    columns = [c for c in NUMBERS if c in table.columns]
    return table.set_index("run_id")[columns].sort_index()


def _same(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    try:
        pd.testing.assert_frame_equal(_numbers(a), _numbers(b), check_exact=True)
    except AssertionError:
        return False
    return True


def _timed(spec, out: Path, workers: int, kill_after: int | None = None) -> dict:
    """Run the campaign; with ``kill_after``, SIGKILL one worker once that many rows exist."""
    load = os.getloadavg()[0]
    killed = {}

    def killer() -> None:
        while len(list((out / "runs").glob("*.json"))) < kill_after:
            time.sleep(0.1)
        children = [p for p in psutil.Process().children(recursive=True) if "spawn_main" in " ".join(p.cmdline())]
        if children:
            os.kill(children[0].pid, signal.SIGKILL)
            killed.update(pid=children[0].pid, rows_before=len(list((out / "runs").glob("*.json"))))

    thread = threading.Thread(target=killer, daemon=True) if kill_after else None
    if thread:
        thread.start()
    start = time.perf_counter()
    result = run_campaign(spec, out, workers=workers, summary=False)
    wall = time.perf_counter() - start
    return {"workers": workers, "wall_s": wall, "runs": len(result.table), "failed": result.failed,
            "cpu_s_of_runs": float(result.table["cpu_s"].sum()), "load_before": load, "killed_worker": killed or None,
            "table": result.table}


def _interrupted(spec_file: Path, out: Path, stop_after: int) -> dict:
    """`fgloc campaign` in a subprocess, killed (SIGKILL, the whole process group) after
    ``stop_after`` rows, then the same command again to completion."""
    command = [str(Path(sys.executable).with_name("fgloc")), "campaign", str(spec_file), "--out", str(out), "--workers", "2"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    while len(list((out / "runs").glob("*.json"))) < stop_after and process.poll() is None:
        time.sleep(0.1)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    rows_at_kill = len(list((out / "runs").glob("*.json")))
    start = time.perf_counter()
    subprocess.run(command, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    table = pd.read_parquet(out / "runs.parquet")
    return {"rows_at_kill": rows_at_kill, "resume_wall_s": time.perf_counter() - start, "runs": len(table), "table": table}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=67, help="flights; 3 runs each (ukf, batch, bound): 67 -> 201 runs")
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    work = args.workdir or Path(tempfile.mkdtemp(prefix="fgloc-bench-campaign-"))
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    spec_file = work / "campaign.yaml"
    spec_file.write_text(yaml.safe_dump({"name": "bench", "scenarios": ["flight2"], "seeds": {"start": 1, "count": args.seeds},
                                         "duration": args.duration, "methods": ["ukf", "batch"], "bound": True}))
    spec = load_spec(spec_file)
    one = _timed(spec, work / "one", 1)
    print(f"1 worker : {one['runs']} runs in {one['wall_s']:.1f} s (load {one['load_before']:.1f})", flush=True)
    two = _timed(spec, work / "two", 2)
    print(f"2 workers: {two['runs']} runs in {two['wall_s']:.1f} s (load {two['load_before']:.1f})", flush=True)
    killed = _timed(spec, work / "killed", 2, kill_after=one["runs"] // 3)
    print(f"2 workers, one killed: {killed['runs']} runs in {killed['wall_s']:.1f} s, worker killed: {killed['killed_worker']}", flush=True)
    resumed = _interrupted(spec_file, work / "resumed", one["runs"] // 2)
    print(f"client killed at {resumed['rows_at_kill']} rows, resumed: {resumed['runs']} runs", flush=True)
    payload = {
        "runs": one["runs"], "spec": yaml.safe_load(spec_file.read_text()),
        "one_worker": {k: v for k, v in one.items() if k != "table"},
        "two_workers": {k: v for k, v in two.items() if k != "table"},
        "speedup": one["wall_s"] / two["wall_s"],
        "two_workers_same_table": _same(one["table"], two["table"]),
        "worker_killed": {k: v for k, v in killed.items() if k != "table"},
        "worker_killed_same_table": _same(one["table"], killed["table"]),
        "resumed": {k: v for k, v in resumed.items() if k != "table"},
        "resumed_same_table": _same(one["table"], resumed["table"]),
        "provenance": provenance(),
    }
    print(f"speed-up {payload['speedup']:.2f}; same table with 2 workers: {payload['two_workers_same_table']}, with a worker killed: "
          f"{payload['worker_killed_same_table']}, "
          f"after the resume: {payload['resumed_same_table']}")
    atomic_write_text(RESULTS, json.dumps(payload, indent=2, default=float))
    print(f"wrote {RESULTS}")
    if not args.workdir:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
