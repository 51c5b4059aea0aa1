"""Hostile input through every estimator command: exit code, typed error or traceback, inputs intact,
3D RMSE over the clean run.

    python benchmarks/faults.py [--duration 20] [--seed 5] [--methods ukf,batch,fixed-lag] [--only NAME,...]

Simulates one clean conic-level flight (flight2), applies each fault of :mod:`evaluation.faults`
to a copy, runs ``fgloc filter`` / ``fgloc smooth`` on it as a user would (a subprocess: a
traceback is seen as the user sees it), and adds the output-safety cases (``--out`` equal to the
input, above it, a file, read-only; a ``kill -9`` in the middle of a run). Prints the table and writes
``benchmarks/results/faults.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.provenance import provenance  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from evaluation.faults import FAULTS, Expectation, checksums, inject  # noqa: E402

FGLOC = [str(Path(sys.executable).with_name("fgloc"))]
COMMANDS = {
    "ukf": ["filter", "{flight}", "--out", "{out}"],
    "batch": ["smooth", "{flight}", "--method", "batch", "--out", "{out}"],
    "fixed-lag": ["smooth", "{flight}", "--method", "fixed-lag", "--out", "{out}"],
}


def run(args: list[str], timeout: float = 900) -> dict:
    started = time.perf_counter()
    done = subprocess.run(FGLOC + args, capture_output=True, text=True, timeout=timeout)
    stderr = done.stderr
    lines = " ".join(stderr.split()).replace(" warning:", "\nwarning:").replace(" failed:", "\nfailed:").replace(" error:", "\nerror:")
    message = " | ".join(line for line in lines.splitlines() if line.startswith(("error:", "failed:", "warning:")))
    return {
        "exit": done.returncode,
        "traceback": "Traceback (most recent call last)" in stderr,
        "message": message[:600],
        "message_chars": len(message),
        "wall_s": time.perf_counter() - started,
    }


def rmse_3d(out: Path, truth_dir: Path) -> float | None:
    from evaluation import metrics
    from fgloc.base.flight import read_trajectory

    estimate = out / "estimate.csv"
    if not estimate.is_file():
        return None
    truth = read_trajectory(truth_dir / "truth.csv")
    return float(metrics.rmse_3d(read_trajectory(estimate), truth, t_min=float(truth.t[0]) + 3.0))


def command(method: str, flight: Path, out: Path) -> list[str]:
    return [part.format(flight=flight, out=out) for part in COMMANDS[method]]


def fault_rows(work: Path, clean: Path, methods: list[str], only: set[str] | None) -> list[dict]:
    rows = []
    clean_rmse = {}
    for method in methods:
        result = run(command(method, clean, work / f"clean-{method}"))
        clean_rmse[method] = rmse_3d(work / f"clean-{method}", clean)
        rows.append({"case": "clean", "class": "-", "expect": "survive", "method": method, **result,
                     "intact": True, "rmse_3d": clean_rmse[method], "ratio": 1.0})
    for fault in FAULTS:
        if only and fault.name not in only:
            continue
        flight = inject(fault, clean, work / fault.name)
        before = checksums(flight)
        for method in methods:
            out = work / f"{fault.name}-{method}"
            result = run(command(method, flight, out))
            value = rmse_3d(out, clean) if result["exit"] == 0 else None
            ratio = value / clean_rmse[method] if value is not None and clean_rmse[method] else None
            rows.append({"case": fault.name, "class": fault.fault_class.value, "expect": fault.expectation.value,
                         "method": method, **result, "intact": checksums(flight) == before,
                         "rmse_3d": value, "ratio": ratio, "ok": verdict(fault.expectation, result, ratio, fault.cause)})
    return rows


def tally(rows: list[dict]) -> dict:
    """Tracebacks, changed inputs, failed verdicts and cases over the rows."""
    return {"tracebacks": sum(r["traceback"] for r in rows), "inputs_changed": sum(not r["intact"] for r in rows),
            "failed": sum(not r.get("ok", True) for r in rows), "cases": len(rows)}


def verdict(expectation: Expectation, result: dict, ratio: float | None, cause: str | None) -> bool:
    if result["traceback"]:
        return False
    if expectation is Expectation.SURVIVE:
        return result["exit"] == 0 and ratio is not None and ratio <= 2.0
    named = cause is None or cause.lower() in result["message"].lower()
    if expectation is Expectation.SUSPECT:  # marked failed (exit 3), or written with a warning naming the cause
        return (result["exit"] == 3 or (result["exit"] == 0 and "warning:" in result["message"])) and named
    return result["exit"] == 2 and named and result["message_chars"] <= 420  # 400 of message, its "error: " prefix


def output_rows(work: Path, clean: Path) -> list[dict]:
    """--out that would destroy input, --out that cannot be written, and kill -9 mid-run."""
    rows = []
    flight = work / "safety" / "flight"
    shutil.copytree(clean, flight)
    before = checksums(flight.parent)
    cases = {
        "out-is-input": ["filter", str(flight), "--out", str(flight), "--force"],
        "out-above-input": ["filter", str(flight), "--out", str(flight.parent), "--force"],
        "out-is-a-file": ["filter", str(flight), "--out", str(flight / "flight.yaml")],
        "out-read-only": ["filter", str(flight), "--out", "/proc/fgloc-out"],
    }
    for name, args in cases.items():
        result = run(args)
        intact = checksums(flight.parent) == before
        rows.append({"case": name, "class": "data-loss", "expect": "refuse", "method": "ukf", **result, "intact": intact,
                     "rmse_3d": None, "ratio": None, "ok": result["exit"] == 2 and not result["traceback"] and intact})
    rows.append(kill_row(work, clean))
    return rows


def kill_row(work: Path, clean: Path, tries: int = 10) -> dict:
    """kill -9 at a random moment of `fgloc smooth` over a previous output: it must stay whole, and the
    next run must leave no hidden temporary folder behind."""
    out = work / "kill" / "out"
    subprocess.run(FGLOC + command("batch", clean, out), capture_output=True, check=True)
    previous = checksums(out)
    rng = random.Random(0)
    intact, started = True, time.perf_counter()
    for _ in range(tries):
        process = subprocess.Popen(FGLOC + command("batch", clean, out) + ["--force"],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.5, 12.0))
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        intact &= checksums(out) == previous or (out / "estimate.csv").is_file()
    after = run(command("batch", clean, out) + ["--force"])
    stale = [p.name for p in out.parent.iterdir() if p.name.startswith(".")]
    return {"case": f"kill-9-x{tries}", "class": "data-loss", "expect": "survive", "method": "batch", **after,
            "intact": intact, "rmse_3d": None, "ratio": None, "stale_temporaries": stale,
            "ok": intact and not stale and after["exit"] == 0, "wall_s": time.perf_counter() - started}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--methods", default="ukf,batch,fixed-lag")
    parser.add_argument("--only", default="", help="comma-separated fault names (default: all)")
    parser.add_argument("--no-safety", action="store_true", help="skip the --out and kill -9 cases")
    parser.add_argument("--keep", type=Path, help="work folder to keep (default: a temporary one)")
    parser.add_argument("--update", action="store_true",
                        help="merge into faults.json: keep its rows of the methods not rerun here (and its output-safety rows with --no-safety)")
    args = parser.parse_args()
    methods = args.methods.split(",")
    only = set(filter(None, args.only.split(","))) or None
    work = args.keep or Path(tempfile.mkdtemp(prefix="fgloc-faults-"))
    work.mkdir(parents=True, exist_ok=True)
    clean = work / "clean"
    if not clean.exists():
        subprocess.run(FGLOC + ["simulate", "--scenario", "flight2", "--seed", str(args.seed), "--duration",
                                str(args.duration), "--out", str(clean)], check=True, capture_output=True)
    rows = fault_rows(work, clean, methods, only)
    if not args.no_safety and only is None:
        rows += output_rows(work, clean)
    print(f"{'case':24s} {'method':10s} {'exit':>4s} {'trace':>5s} {'intact':>6s} {'ratio':>7s}  ok  message")
    for row in rows:
        ratio = f"{row['ratio']:.2f}" if row.get("ratio") is not None else "-"
        print(f"{row['case']:24s} {row['method']:10s} {row['exit']:>4d} {str(row['traceback'])[0]:>5s} "
              f"{str(row['intact'])[0]:>6s} {ratio:>7s}  {'y' if row.get('ok', True) else 'N'}   {row['message'][:90]}")
    summary = tally(rows)
    print(summary)
    target = ROOT / "benchmarks" / "results" / ("faults.json" if only is None else "faults_partial.json")
    previous = json.loads(target.read_text()) if args.update and target.is_file() else None
    if previous is not None:
        fault_cases = {"clean"} | {fault.name for fault in FAULTS}
        kept = [r for r in previous["rows"] if (r["method"] not in methods if r["case"] in fault_cases else args.no_safety)]
        order = {(r["case"], r["method"]): i for i, r in enumerate(previous["rows"])}
        rows = sorted(rows + kept, key=lambda r: order.get((r["case"], r["method"]), len(order)))
        summary = tally(rows)
        print("merged with the earlier rows:", summary)
    result = {"benchmark": "faults", "provenance": provenance(previous.get("provenance") if previous else None),
              "flight": {"scenario": "flight2", "seed": args.seed, "duration": args.duration}, "summary": summary, "rows": rows,
              **({"rerun_methods": methods} if previous is not None else {})}
    atomic_write_text(target, json.dumps(result, indent=1, default=str))
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
