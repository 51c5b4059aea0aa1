"""The fixed lag's estimates of this code against an older checkout's on the same saved flight:
the largest difference of the lagged and head trajectories (position, quaternion, velocity, the
parameter columns, every sigma column), so that a speed-up can be seen to estimate the same (to the
solver's tolerance: its relinearization thresholds amplify rounding).

    .venv/bin/python benchmarks/fixed_lag_equality.py --flight FLIGHT_DIR --baseline CHECKOUT
        [--out benchmarks/results/fixed_lag_equality.json]

Each checkout runs ``run_smoother(flight, FIXED_LAG)`` with the default options in its own process
(PYTHONPATH and working directory there; ``git archive <commit> | tar -x -C CHECKOUT`` makes one),
writing its trajectories to an .npz that this script compares.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from interleave import checkout_label  # noqa: E402
from provenance import provenance  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402

CHILD = """
import sys
from pathlib import Path
import numpy as np
import fgloc
from fgloc.base.flight import load_flight
from fgloc.estimation.smoothing import SmootherMethod, run_smoother
r = run_smoother(load_flight(Path(sys.argv[1]), truth=False), SmootherMethod.FIXED_LAG)
arrays = {}
for which, t in (("lagged", r.trajectory), ("head", r.head)):
    arrays.update({f"{which}|position": t.position, f"{which}|quaternion": t.quaternion, f"{which}|velocity": t.velocity})
    arrays.update({f"{which}|column|{name}": v for name, v in t.columns.items()})
    arrays.update({f"{which}|std|{name}": v for name, v in t.std.items()})
np.savez(sys.argv[2], **arrays)
print(fgloc.__file__)
"""

GROUPS = ("position", "quaternion", "velocity", "column", "std")


def run_in(checkout: Path, flight: Path, out: Path) -> dict[str, np.ndarray]:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    done = subprocess.run([sys.executable, "-c", CHILD, str(flight), str(out)], cwd=checkout, env=env, capture_output=True, text=True, check=True)
    module = Path(done.stdout.strip().splitlines()[-1]).resolve()
    if not module.is_relative_to(checkout.resolve()):
        raise RuntimeError(f"the child ran {module}, not the checkout {checkout}")
    with np.load(out) as data:
        return {name: data[name] for name in data.files}


def differences(current: dict[str, np.ndarray], baseline: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Largest absolute difference per (trajectory, group) over the arrays both hold; NaN where
    only one of them has a value counts as a mismatch."""
    out: dict[str, dict[str, float]] = {}
    for name in sorted(set(current) & set(baseline)):
        which, group = name.split("|")[:2]
        a, b = current[name], baseline[name]
        both = np.isfinite(a) & np.isfinite(b)
        entry = out.setdefault(which, {g: 0.0 for g in GROUPS} | {"nan_mismatches": 0})
        entry[group] = max(entry[group], float(np.max(np.abs(a[both] - b[both]), initial=0.0)))
        entry["nan_mismatches"] += int(np.sum(np.isfinite(a) != np.isfinite(b)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--flight", type=Path, required=True)
    parser.add_argument("--baseline", type=Path, required=True, help="checkout of the older code")
    parser.add_argument("--label", default=None, help="the baseline's commit, when the checkout is not a git repository")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "fixed_lag_equality.json")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        current = run_in(ROOT, args.flight.resolve(), Path(scratch) / "current.npz")
        baseline = run_in(args.baseline.resolve(), args.flight.resolve(), Path(scratch) / "baseline.npz")
    result = {"flight": args.flight.name, "keyframes": int(len(current["lagged|position"])), "baseline": args.label or checkout_label(args.baseline),
              "differences": differences(current, baseline), "arrays_in_one_only": sorted(set(baseline) ^ set(current)),
              "provenance": provenance()}
    print(f"fixed lag, this code against {result['baseline']} on {result['flight']} ({result['keyframes']} keyframes): largest |difference|")
    print(f"{'trajectory':10s} " + " ".join(f"{g:>11s}" for g in GROUPS) + "  NaN mismatches")
    for which, d in result["differences"].items():
        print(f"{which:10s} " + " ".join(f"{d[g]:11.2e}" for g in GROUPS) + f"  {d['nan_mismatches']}")
    atomic_write_text(args.out, json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
