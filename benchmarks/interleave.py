"""Old and new code timed and profiled on the same flight in the same minutes, for a fair speed
ratio on a shared machine (``--baseline`` of bench_ukf.py and bench_fixed_lag.py).

:func:`stage_cpu` runs one stage (the UKF or the fixed-lag smoother) on a saved flight in a fresh
process under a given checkout's ``fgloc`` (PYTHONPATH and working directory there; the child
checks which ``fgloc`` it imported): one warm-up run, then a timed one, CPU = user + sys. The
child uses only ``load_flight``, ``run_filter`` and ``run_smoother``, so it runs on older commits
too (``git archive <commit> | tar -x -C DIR`` gives such a checkout). :func:`ukf_profile` is the
cProfile breakdown of one UKF run; :func:`ukf_profile_in` takes it under another checkout. This
module imports no fgloc at its top, so that a child can import it under any checkout.
"""

from __future__ import annotations

import cProfile
import json
import os
import pstats
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

CHILD = """
import json, resource, sys
from pathlib import Path
import fgloc
from fgloc.base.flight import load_flight
flight = load_flight(Path(sys.argv[1]))
if sys.argv[2] == "ukf":
    from fgloc.estimation.ukf import FilterMethod, run_filter
    run = lambda: run_filter(flight, FilterMethod.UKF)
else:
    from fgloc.estimation.smoothing import SmootherMethod, run_smoother
    run = lambda: run_smoother(flight, SmootherMethod.BATCH if sys.argv[2] == "batch" else SmootherMethod.FIXED_LAG)
def cpu():
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime
times = []
for _ in range(2):
    c = cpu()
    run()
    times.append(cpu() - c)
print(json.dumps({"cpu_s": times, "module": fgloc.__file__}))
"""

PROFILE_CHILD = """
import json, sys
from pathlib import Path
sys.path.append(sys.argv[2])
import fgloc
from fgloc.base.flight import load_flight
from fgloc.estimation.ukf import FilterMethod, run_filter
from interleave import ukf_profile
flight = load_flight(Path(sys.argv[1]))
run_filter(flight, FilterMethod.UKF)
print(json.dumps({"profile": ukf_profile(flight), "module": fgloc.__file__}))
"""

# UKF profile categories: (name, predicate on (file, function)); cumulative seconds of the outermost
# matching entries, "other" the rest of run_filter (the run loop, tallies, output).
UKF_CATEGORIES = [
    ("updates", lambda f, fn: f.endswith("ukf/manifold.py") and fn == "update"),
    ("update_setup", lambda f, fn: f.endswith("ukf/updates.py") and fn in ("frame_update", "ahrs_update", "rope_update")),
    ("propagation", lambda f, fn: f.endswith("ukf/manifold.py") and fn == "propagate"),
    ("conic_geometry", lambda f, fn: f.endswith("measurements/fixes.py") and fn in ("conic_observations", "_observations")),
    ("heading_alignment", lambda f, fn: f.endswith("measurements/heading.py") and fn == "align_flight_heading"),
    ("fixes", lambda f, fn: f.endswith("measurements/fixes.py") and fn == "fiducial_fixes"),
    ("schedule", lambda f, fn: f.endswith("ukf/schedule.py") and fn == "build_schedule"),
]


def outermost_seconds(stats: pstats.Stats, predicate) -> float:
    """Cumulative seconds of the entries matching ``predicate`` that no matching entry calls (so
    recursion and nesting are not counted twice)."""
    matching = {key for key in stats.stats if predicate(key[0], key[2])}
    total = 0.0
    for key in matching:
        _, _, _, cumulative, callers = stats.stats[key]
        total += cumulative - sum(callers[c][3] for c in callers if c in matching)
    return total


def _under(stats: pstats.Stats, callee, caller) -> float:
    """Cumulative seconds of ``callee`` entries called directly from ``caller`` entries."""
    return sum(t[3] for key, (_, _, _, _, callers) in stats.stats.items() if callee(key[0], key[2])
               for c, t in callers.items() if caller(c[0], c[2]))


def ukf_profile(flight) -> dict:
    """cProfile breakdown of one UKF run on ``flight`` (:data:`UKF_CATEGORIES`, seconds and shares of
    ``run_filter``). The front end's parts inside the heading alignment count under the alignment;
    the per-conic geometry inside the fixes (code that does not share it) under conic_geometry."""
    from fgloc.estimation.ukf import FilterMethod, run_filter

    profiler = cProfile.Profile()
    profiler.enable()
    run_filter(flight, FilterMethod.UKF)
    profiler.disable()
    stats = pstats.Stats(profiler)
    total = outermost_seconds(stats, lambda f, fn: f.endswith("ukf/filter.py") and fn == "run_filter")
    predicates = dict(UKF_CATEGORIES)
    parts = {name: outermost_seconds(stats, predicate) for name, predicate in UKF_CATEGORIES}
    parts["fixes"] -= _under(stats, predicates["fixes"], predicates["heading_alignment"])
    # Code that computes the geometry inside fiducial_fixes (older commits): pstats aggregates its
    # callers, so it is split between the alignment's fixes and the others by their fixes' time.
    inside = _under(stats, predicates["conic_geometry"], predicates["fixes"])
    if inside:
        fixes_total = outermost_seconds(stats, predicates["fixes"])
        aligned = inside * _under(stats, predicates["fixes"], predicates["heading_alignment"]) / fixes_total
        parts["fixes"] -= inside - aligned
        parts["conic_geometry"] -= aligned
    parts["other"] = total - sum(parts.values())
    return {"profiled_total_seconds": total, "seconds": parts, "shares": {k: v / total for k, v in parts.items()}}


def _child(checkout: Path, code: str, *args: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    out = subprocess.run([sys.executable, "-c", code, *args], cwd=checkout, env=env, capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if not Path(result["module"]).resolve().is_relative_to(Path(checkout).resolve()):
        raise RuntimeError(f"the child ran {result['module']}, not the checkout {checkout}")
    return result


def stage_cpu(checkout: Path, flight_dir: Path, stage: str) -> float:
    """CPU seconds of the timed (second) run of ``stage`` ("ukf", "fixed-lag" or "batch") under ``checkout``."""
    return float(_child(checkout, CHILD, str(flight_dir), stage)["cpu_s"][-1])


def ukf_profile_in(checkout: Path, flight_dir: Path) -> dict:
    """:func:`ukf_profile` of the flight at ``flight_dir`` under ``checkout``'s fgloc."""
    return _child(checkout, PROFILE_CHILD, str(flight_dir), str(HERE))["profile"]


def interleaved(baseline: Path, current: Path, flight_dir: Path, stage: str, repeats: int) -> dict:
    """``repeats`` pairs (baseline, then current) of :func:`stage_cpu`, and the ratio of the best."""
    pairs = []
    for _ in range(repeats):
        old, new = stage_cpu(baseline, flight_dir, stage), stage_cpu(current, flight_dir, stage)
        pairs.append({"baseline_cpu_s": old, "current_cpu_s": new, "ratio": old / new})
        print(f"interleaved {stage}: baseline {old:.2f} s, current {new:.2f} s CPU (x{old / new:.2f})", flush=True)
    best_old, best_new = min(p["baseline_cpu_s"] for p in pairs), min(p["current_cpu_s"] for p in pairs)
    return {"baseline": checkout_label(baseline), "pairs": pairs, "best_baseline_cpu_s": best_old, "best_current_cpu_s": best_new,
            "ratio_of_best": best_old / best_new}


def checkout_label(folder: Path) -> str:
    """The baseline's commit (short hash) when the folder is a git checkout, else its name."""
    try:
        done = subprocess.run(["git", "-C", str(folder), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
        return done.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return Path(folder).name
