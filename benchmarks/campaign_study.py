"""A campaign's statistics as a benchmark result: run (or resume) the campaign of a spec, then write
its means, paired differences, efficiency and z-scores to a JSON for docs/results.md, with the
checks of the orderings stated in expectation:

- batch minus fixed-lag below zero by more than two standard errors, per axis, over all flights;
- fixed-lag minus UKF not above zero by more than two standard errors, per axis;
- per flight (scenario), the batch's RMSE/sqrt(CRB) averaged over seeds within [0.8, 1.2].

    .venv/bin/python benchmarks/campaign_study.py benchmarks/campaigns/estimators.yaml --campaign DIR [--workers 2]
        [--json benchmarks/results/campaign_estimators.json]

The campaign folder DIR keeps every run (resumable: an interrupted study continues where it stopped).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from evaluation.campaign import efficiency, method_means, paired_differences, z_calibration  # noqa: E402
from fgloc.app.campaign import load_spec, run_campaign  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from provenance import provenance  # noqa: E402

EFFICIENCY_BAND = (0.8, 1.2)


def _records(frame) -> list[dict]:
    return json.loads(frame.to_json(orient="records")) if not frame.empty else []


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", type=Path)
    parser.add_argument("--campaign", type=Path, required=True, help="the campaign folder (created or resumed)")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--json", type=Path, default=None, help="default: benchmarks/results/campaign_<spec name>.json")
    args = parser.parse_args()
    spec = load_spec(args.spec)
    result = run_campaign(spec, args.campaign, workers=args.workers, spec_file=args.spec)
    table = result.table
    methods = [m.name for m in spec.methods]
    pairs = paired_differences(table, methods)
    checks = {}
    for pair in pairs:
        if pair.scenario != "all":
            continue
        if (pair.later, pair.earlier) == ("batch", "fixed-lag"):
            checks["batch_minus_fixed_lag_below_zero_by_2se"] = pair.below_zero().tolist()
        if (pair.later, pair.earlier) == ("fixed-lag", "ukf"):
            checks["fixed_lag_minus_ukf_not_above_zero_by_2se"] = pair.not_above_zero().tolist()
    ratio = efficiency(table)
    if not ratio.empty:
        batch = ratio[ratio["method"] == "batch"]
        values = batch[[f"ratio_{a}" for a in ("east", "north", "up")]].to_numpy(float)
        checks["batch_efficiency_within_band"] = {row.scenario: bool(np.all((v >= EFFICIENCY_BAND[0]) & (v <= EFFICIENCY_BAND[1])))
                                                  for row, v in zip(batch.itertuples(), values)}
    payload = {
        "spec": json.loads(json.dumps({"name": spec.name, "scenarios": [s.label for s in spec.scenarios], "seeds": list(spec.seeds),
                                       "durations": list(spec.durations), "methods": methods, "bound": spec.bound})),
        "runs": len(table), "failed": result.failed,
        "cpu_s": {m: float(table.loc[table["method"] == m, "cpu_s"].sum()) for m in [*methods, "bound"] if m in set(table["method"])},
        "means": _records(method_means(table)),
        "paired": [{"scenario": p.scenario, "later": p.later, "earlier": p.earlier, "mean": p.mean.tolist(),
                    "standard_error": p.standard_error.tolist(), "holds": p.holds.tolist(), "cases": p.cases} for p in pairs],
        "efficiency": _records(ratio),
        "z": _records(z_calibration(table)),
        "checks": checks,
        "provenance": provenance(),
    }
    out = args.json or ROOT / "benchmarks" / "results" / f"campaign_{spec.name.replace('-', '_')}.json"
    atomic_write_text(out, json.dumps(payload, indent=2))
    for pair in payload["paired"]:
        if pair["scenario"] == "all":
            cells = " ".join(f"{1000 * m:+.1f}+-{1000 * s:.1f} ({h}/{pair['cases']})" for m, s, h in
                             zip(pair["mean"], pair["standard_error"], pair["holds"]))
            print(f"{pair['later']} - {pair['earlier']}: {cells}")
    print(json.dumps(checks, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
