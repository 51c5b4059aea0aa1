"""Does the UKF's truth-free fix check flag a miscalibrated fix covariance?

Every fix covariance is scaled by 0.25 (overconfident), 1 and 4 (conservative): the calibrated
front end's edge noise and radial edge bias are found once and then stated times the square root
of the scale (the fix covariance is quadratic in both). Per case and scale, the UKF's fix NIS and
its two-marker fix-difference NIS (``fgloc.estimation.ukf.fix_check``) as median over the
chi-square(3) median and their verdicts (evaluation.health: 0.5-2 consistent). Cases: conic-level
flight2 of ``--duration`` s for ``--seeds``, and (``--video DIR ...``) cached rendered flights with the
edge model for every conic (``conic_covariance`` False; the conics' own covariances do not scale
with the edge model).

    .venv/bin/python benchmarks/fix_check_scaling.py [--seeds 11 12 13 14] [--duration 8]
        [--video CACHE/flight2_seed8888_30s_gopro ...]

Writes ``benchmarks/results/fix_check_scaling.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from fgloc.base.atomic import atomic_write_text  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "fix_check_scaling.json"
SCALES = (0.25, 1.0, 4.0)
EXPECTED = {0.25: "overconfident", 1.0: "consistent", 4.0: "conservative"}


def scaled_checks(flight, base) -> dict:
    """Per scale: the fix NIS and fix-difference NIS ratios and verdicts, and the edge model used."""
    from evaluation.health import InnovationSeries, Statistic, consistency
    from fgloc.estimation.measurements import fiducial_fixes
    from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter
    from fgloc.estimation.ukf.fix_check import FIX_DIFFERENCE

    calibrated = fiducial_fixes(flight, base)
    out = {"edge_noise_px": calibrated[0].edge_noise_px, "edge_bias_px": calibrated[0].edge_bias_px, "scales": {}}
    for scale in SCALES:
        k = float(np.sqrt(scale))
        options = replace(base, edge_noise_px=k * calibrated[0].edge_noise_px, edge_bias_px=k * calibrated[0].edge_bias_px,
                          edge_offset_px=calibrated[0].edge_offset_px, covariance_floor=scale * base.covariance_floor)
        series = InnovationSeries.from_records(run_filter(flight, FilterMethod.UKF, FilterOptions(measurements=options)).updates)
        entry = {}
        for kind in ("fiducial", FIX_DIFFERENCE):
            mask = series.kind == kind
            c = consistency("ukf", kind, Statistic.NIS, series.nis[mask], 3, int(np.sum(~series.accepted[mask])))
            entry[kind] = {"count": c.count, "median_ratio": c.median_ratio, "mean_ratio": c.mean_ratio, "verdict": c.verdict.value, "gated": c.gated}
        out["scales"][str(scale)] = entry
    return out


def main() -> None:
    from fgloc.base.flight import load_flight
    from fgloc.estimation.measurements import CALIBRATED_FIXES
    from fgloc.sim import simulate

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", nargs="+", type=int, default=[11, 12, 13, 14])
    parser.add_argument("--duration", type=float, default=8.0)
    parser.add_argument("--video", nargs="*", type=Path, default=[], help="cached rendered flight directories (conics.csv from the vision)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    started = provenance()
    cases = []
    for seed in args.seeds:
        record = scaled_checks(simulate("flight2", seed=seed, duration=args.duration).flight, CALIBRATED_FIXES)
        cases.append({"case": f"flight2 seed {seed} ({args.duration:g} s, conic level)", "source": "conic", **record})
        print(cases[-1]["case"], {s: round(v["fix_difference"]["median_ratio"], 2) for s, v in record["scales"].items()}, flush=True)
    for directory in args.video:
        record = scaled_checks(load_flight(directory), replace(CALIBRATED_FIXES, conic_covariance=False))
        cases.append({"case": f"{directory.name} (video, edge model)", "source": "video", **record})
        print(cases[-1]["case"], {s: round(v["fix_difference"]["median_ratio"], 2) for s, v in record["scales"].items()}, flush=True)
    summary = {}
    for source in dict.fromkeys(c["source"] for c in cases):
        mine = [c for c in cases if c["source"] == source]
        summary[source] = {str(s): {kind: sum(c["scales"][str(s)][kind]["verdict"] == EXPECTED[s] for c in mine) for kind in ("fiducial", "fix_difference")}
                           | {"cases": len(mine)} for s in SCALES}
    atomic_write_text(args.out, json.dumps({"cases": cases, "summary": summary, "expected": {str(k): v for k, v in EXPECTED.items()},
                                            "provenance": started}, indent=1))
    print("| case | " + " | ".join(f"x{s}: fix NIS / fix difference" for s in SCALES) + " |")
    print("|---|" + "---|" * len(SCALES))
    for c in cases:
        print(f"| {c['case']} | " + " | ".join(f"{c['scales'][str(s)]['fiducial']['median_ratio']:.2f} / {c['scales'][str(s)]['fix_difference']['median_ratio']:.2f} "
                                          f"({c['scales'][str(s)]['fix_difference']['verdict']})" for s in SCALES) + " |")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
