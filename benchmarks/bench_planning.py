"""Flight planning (issue 19): the plan's predicted sigmas against the batch's realized errors over
seeds, the calibration manoeuvre on flight2, the windows' rank and condition, and the plan's speed.

    .venv/bin/fgloc campaign benchmarks/campaigns/planning.yaml --out runs/planning --workers 1
    .venv/bin/fgloc campaign benchmarks/campaigns/planning_manoeuvre.yaml --out runs/planning_manoeuvre --workers 1
    .venv/bin/python benchmarks/bench_planning.py --spec benchmarks/campaigns/planning.yaml --campaign runs/planning \
        --spec benchmarks/campaigns/planning_manoeuvre.yaml --campaign runs/planning_manoeuvre
    .venv/bin/python benchmarks/bench_planning.py --speed [--speed-duration 600]

Predictions are made at a seed no campaign run uses (PLAN_SEED): a plan knows the path, the sensors
and the priors, not the flight's draw. Realized: per scenario, the root mean square over seeds of
the batch's final parameter errors and of its per-flight position RMSE. With n seeds a perfectly
predicted sigma gives a realized RMS within sqrt(chi2(n)/n) of it: the JSON records that 95 %
interval beside the 25 % criterion of the issue. Writes benchmarks/results/planning.json.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import chi2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from fgloc.app.campaign import load_spec  # noqa: E402
from fgloc.app.plan import PlanOptions, plan_scenario, plan_summary  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from fgloc.sim.scenarios import load_scenario  # noqa: E402
from provenance import provenance  # noqa: E402

PLAN_SEED = 100
CRITERION = 0.25
LIMIT_M = 0.01  # the "within 1 cm"
QUANTITIES = {"rope_length": "sigma_rope_length", "dt_x": "sigma_dt_x", "dt_y": "sigma_dt_y", "dt_z": "sigma_dt_z"}
AXES = ("east", "north", "up")


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _scenarios(spec_file: Path):
    spec = load_spec(spec_file)
    return spec, [(ref.label, ref.load()) for ref in spec.scenarios]


def run_rows(folder: Path, spec) -> pd.DataFrame:
    """The campaign's finished rows (OUT/runs/*.json, written as each run ends: a campaign stopped
    at a deadline still counts), limited to the spec's seeds."""
    rows = [json.loads(path.read_text()) for path in sorted((folder / "runs").glob("*.json"))]
    table = pd.DataFrame(rows)
    return table[table.seed.isin(list(spec.seeds))] if len(table) else table


def plan_prediction(scenario, duration: float) -> tuple[dict, dict]:
    start = cpu_seconds()
    plan = plan_scenario(scenario, PlanOptions(duration=duration, seed=PLAN_SEED, window=10.0))
    summary = plan_summary(plan)
    summary["plan_cpu_s"] = cpu_seconds() - start
    return summary, plan.final()


def realized(table: pd.DataFrame, folder: Path) -> dict:
    ok = table[(table.method == "batch") & (table.status == "ok")]
    out = {"seeds": int(len(ok))}
    swings = []
    for flight_id in ok.flight_id:  # the simulated truth's rope swing from the vertical, per seed
        truth = folder / "cache" / str(flight_id) / "truth.csv"
        swings.append(float(np.degrees(pd.read_csv(truth, usecols=["swing"]).swing.max())) if truth.is_file() else float("nan"))
    out["max_swing_deg"] = swings
    for name in QUANTITIES:
        errors = ok[f"err_{name}"].to_numpy(float)
        out[name] = float(np.sqrt(np.mean(errors**2)))
    for axis in AXES:
        out[axis] = float(np.sqrt(np.mean(ok[f"rmse_{axis}"].to_numpy(float) ** 2)))
    worst = np.max(np.abs(ok[[f"err_{n}" for n in QUANTITIES]].to_numpy(float)), axis=1)
    out["within_1cm"] = int(np.sum(worst <= LIMIT_M))
    out["worst_parameter_error_m"] = [float(w) for w in worst]
    return out


def seed_draws(scenario, seeds: list[int], duration: float, own_plans: bool) -> dict:
    """What each campaign seed drew, against what the plan assumes (why North looked
    under-predicted): per seed the RMS over the flight of the UAV's GNSS/INS position error (it
    moves the bird one to one; the plan's bound carries it at its stated sigma) and, with
    ``own_plans``, the plan of that seed's own flight (the bound at its truth, not the plan seed's,
    about 10 s CPU per seed)."""
    from fgloc.app.plan import plan_flight, with_manoeuvre
    from fgloc.sim import gnss_position_errors, simulate

    gnss, mean, own = [], [], []
    planned, _ = with_manoeuvre(scenario, scenario.path.manoeuvre, duration)
    for seed in seeds:
        _, error = gnss_position_errors(planned, seed)  # the simulator's own draw for this seed and flight length
        if own_plans:
            own.append(plan_flight(simulate(planned, seed=seed).flight, PlanOptions(window=10.0), seed=seed).final())
        gnss.append(np.sqrt(np.mean(error**2, axis=0)))
        mean.append(np.mean(error, axis=0))
    gnss, mean = np.array(gnss), np.array(mean)
    sigma = scenario.gnss.position_sigma
    out = {"seeds": list(seeds), "gnss_sigma_m": sigma,
           "gnss_rms_m": {axis: [float(x) for x in gnss[:, k]] for k, axis in enumerate(AXES)},
           "gnss_mean_m": {axis: [float(x) for x in mean[:, k]] for k, axis in enumerate(AXES)},
           "gnss_draw_ratio": {axis: float(np.sqrt(np.mean(gnss[:, k] ** 2)) / sigma) for k, axis in enumerate(AXES)}}
    if own:
        out["own_prediction"] = {}
        for key in list(QUANTITIES.values()) + [f"rms_sigma_{axis}" for axis in AXES]:
            values = np.array([row[key] for row in own])
            out["own_prediction"][key] = {"rms_m": float(np.sqrt(np.mean(values**2))), "min_m": float(values.min()),
                                          "max_m": float(values.max())}
    return out


def chance_interval(samples: float) -> list[float]:
    """The 95 % interval of realized RMS / true sigma from ``samples`` independent Gaussian errors."""
    return [math.sqrt(chi2.ppf(0.025, samples) / samples), math.sqrt(chi2.ppf(0.975, samples) / samples)]


def compare_prediction(predicted: dict, outcome: dict, duration: float, gnss_tau: float) -> list[dict]:
    """Realized against predicted per quantity. The chance interval: a parameter's final error is
    one sample per seed; a position axis's RMSE over a flight holds about ``1 + T / (2 tau)``
    independent samples, since the UAV's GNSS/INS error (Gauss-Markov, ``tau`` s), which moves the
    bird one to one, dominates it."""
    n = outcome["seeds"]
    per_flight = 1.0 + duration / (2.0 * gnss_tau)
    rows = []
    for name, column in QUANTITIES.items():
        rows.append({"quantity": name, "predicted_m": predicted[column], "realized_m": outcome[name]})
    for axis in AXES:
        rows.append({"quantity": axis, "predicted_m": predicted[f"rms_sigma_{axis}"], "realized_m": outcome[axis]})
    for row in rows:
        row["ratio"] = row["realized_m"] / row["predicted_m"]
        row["within_25_percent"] = bool(abs(row["ratio"] - 1.0) <= CRITERION)
        row["chance_interval_95"] = chance_interval(n if row["quantity"] in QUANTITIES else n * per_flight)
    return rows


def speed(duration: float, strides: tuple[int, ...]) -> dict:
    """CPU of planning a survey of ``duration`` s (flight1's lawnmower), per keyframe stride, and the
    strided plan's sigmas against the full graph's on the same flight."""
    from fgloc.app.plan import plan_flight
    from fgloc.sim import simulate

    scenario = load_scenario("flight1")
    start = cpu_seconds()
    flight = simulate(scenario, seed=PLAN_SEED, duration=duration).flight
    out = {"duration_s": duration, "simulate_cpu_s": cpu_seconds() - start, "strides": []}
    reference = None
    for stride in strides:
        start = cpu_seconds()
        plan = plan_flight(flight, PlanOptions(keyframe_stride=stride, window=60.0, step=10.0), name="flight1", seed=PLAN_SEED)
        final = plan.final()
        row = {"stride": stride, "plan_cpu_s": cpu_seconds() - start, "final": final}
        if reference is None:
            reference = final
        row["ratio_to_stride_1"] = {k: final[k] / reference[k] for k in final}
        out["strides"].append(row)
        print(f"{duration:.0f} s survey, stride {stride}: plan {row['plan_cpu_s']:.1f} s CPU (simulation {out['simulate_cpu_s']:.1f} s)")
    return out


def wobble_study(duration: float = 30.0) -> dict:
    """Plans of flight2 with wobbles of several banks, sizes and periods (the survey's ``duration``
    s after each), with flight2's marker prior (1 cm) and with the markers measured to 2 mm: what
    limits l and dt after a manoeuvre that barely swings the bird, against the rope-length floor."""
    from fgloc.app.plan import wobble_manoeuvre
    from fgloc.base.flight import Priors

    base = load_scenario("flight2")
    measured = replace(base, priors=Priors(base.priors.rope_length, base.priors.lever_arm, 0.002))
    cases = [(base, bank, 2.0, repeats) for bank in (8.0, 12.0, 16.0) for repeats in (5, 10)]
    cases += [(base, 12.0, period, 10) for period in (1.5, 3.0)] + [(measured, 12.0, 2.0, 10), (measured, 16.0, 2.0, 10)]
    rows = []
    for scenario, bank, period, repeats in cases:
        manoeuvre = wobble_manoeuvre(bank, period, repeats)
        start = cpu_seconds()
        plan = plan_scenario(scenario, PlanOptions(duration=duration, seed=PLAN_SEED, window=10.0, manoeuvre=manoeuvre))
        final = plan.final()
        at_end = plan.table.iloc[int((plan.table.t - plan.manoeuvre_end).abs().argmin())]
        rows.append({"marker_prior_m": scenario.priors.marker_position, "bank_deg": bank, "period_s": period, "repeats": repeats,
                     "radius_m": manoeuvre.radius, "extra_s": manoeuvre.nominal_duration(), "max_swing_deg": plan.max_swing_deg,
                     "spread_deg": plan.spread_deg, "rope_floor_m": plan.rope_floor,
                     "after_manoeuvre": {k: float(at_end[k]) for k in ("sigma_rope_length", "sigma_dt_x", "sigma_dt_y", "sigma_dt_z")},
                     "final": final, "weakest": plan.directions[0].label, "plan_cpu_s": cpu_seconds() - start})
        print(f"marker prior {100 * scenario.priors.marker_position:.1f} cm, bank {bank:.0f} deg, {repeats} x {period:.1f} s "
              f"(radius {manoeuvre.radius:.2f} m): swing {plan.max_swing_deg:.1f} deg, final l {100 * final['sigma_rope_length']:.2f} "
              f"dt_x/y/z {100 * final['sigma_dt_x']:.2f}/{100 * final['sigma_dt_y']:.2f}/{100 * final['sigma_dt_z']:.2f} cm, "
              f"floor {100 * plan.rope_floor:.2f} cm, weakest {plan.directions[0].label}")
    return {"scenario": "flight2", "survey_s": duration, "plan_seed": PLAN_SEED, "cases": rows}


def _survey_duration(spec, scenario) -> float:
    """The survey's seconds in a campaign of ``spec``: its duration, less a manoeuvre flown first."""
    duration = float(spec.durations[0]) if spec.durations and spec.durations[0] is not None else scenario.duration
    if scenario.path.manoeuvre.active:
        from fgloc.app.plan import with_manoeuvre

        _, end = with_manoeuvre(scenario, scenario.path.manoeuvre, 0.0)
        duration -= end
    return duration


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", type=Path, action="append", default=[], help="campaign spec(s) (benchmarks/campaigns/planning*.yaml)")
    parser.add_argument("--campaign", type=Path, action="append", default=[], help="their campaign folders (runs/*.json), in the same order")
    parser.add_argument("--speed", action="store_true", help="only time the plan of a survey (--speed-duration s) per keyframe stride, "
                        "into benchmarks/results/planning_speed.json")
    parser.add_argument("--speed-duration", type=float, default=600.0, help="s of survey the speed is measured on")
    parser.add_argument("--strides", type=int, nargs="+", default=[1, 3], help="keyframe strides of --speed (the first is the reference)")
    parser.add_argument("--wobble-study", action="store_true", help="only plan flight2 with several wobbles, into "
                        "benchmarks/results/planning_wobble_study.json")
    parser.add_argument("--reuse-plans", action="store_true", help="take the plans from an earlier --json (same code)")
    parser.add_argument("--draws", action="store_true", help="only find each seed's GNSS/INS error draw for the specs' "
                        "scenarios (fgloc.sim.gnss_position_errors) and, for --own-plans, plan its flight: into "
                        "benchmarks/results/planning_draws.json, which the comparison then reads")
    parser.add_argument("--own-plans", nargs="*", default=[], help="scenario labels whose seeds are also planned at their own "
                        "truth (about 10 s CPU per seed)")
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "planning.json")
    args = parser.parse_args()
    result = {"plan_seed": PLAN_SEED, "criterion": CRITERION, "scenarios": []}
    draws_path = args.json.with_name("planning_draws.json")
    if args.draws:  # merged into an earlier planning_draws.json: the specs given replace their scenarios' entries
        drawn = json.loads(draws_path.read_text())["scenarios"] if draws_path.is_file() else {}
        for spec_file in args.spec:
            spec, scenarios = _scenarios(spec_file)
            for label, scenario in scenarios:
                duration = _survey_duration(spec, scenario)
                drawn[label] = seed_draws(scenario, [int(x) for x in spec.seeds], duration, label in args.own_plans)
                print(f"{label}: GNSS/INS draw / sigma " + ", ".join(f"{a} {v:.2f}" for a, v in drawn[label]["gnss_draw_ratio"].items()))
        atomic_write_text(draws_path, json.dumps({"scenarios": drawn, "provenance": provenance()}, indent=2) + "\n")
        print(f"wrote {draws_path}")
        return
    drawn = json.loads(draws_path.read_text())["scenarios"] if draws_path.is_file() else {}
    if args.wobble_study:
        study = {**wobble_study(), "provenance": provenance()}
        path = args.json.with_name("planning_wobble_study.json")
        atomic_write_text(path, json.dumps(study, indent=2) + "\n")
        print(f"wrote {path}")
        return
    if args.speed:
        timing = {**speed(args.speed_duration, tuple(args.strides)), "provenance": provenance()}
        path = args.json.with_name("planning_speed.json")
        atomic_write_text(path, json.dumps(timing, indent=2) + "\n")
        print(f"wrote {path}")
        return
    previous = {}
    if args.reuse_plans and args.json.is_file():  # the plans do not depend on the campaign: recompare only
        previous = {entry["scenario"]: entry["plan"] for entry in json.loads(args.json.read_text())["scenarios"]}
    if len(args.spec) != len(args.campaign):
        parser.error("give one --campaign folder per --spec")
    for spec_file, folder in zip(args.spec, args.campaign):
        spec, scenarios = _scenarios(spec_file)
        table = run_rows(folder, spec)
        for label, scenario in scenarios:
            duration = _survey_duration(spec, scenario)
            if label in previous:
                summary, final = previous[label], previous[label]["final"]
            else:
                summary, final = plan_prediction(scenario, duration)
            runs = table[table.scenario == label]
            outcome = realized(runs, folder)
            rows = compare_prediction(final, outcome, duration, scenario.gnss.position_tau)
            entry = {"scenario": label, "spec": spec_file.name, "plan": summary, "realized": outcome, "comparison": rows}
            if label in drawn:
                draws = drawn[label]
                ok = runs[(runs.method == "batch") & (runs.status == "ok")].set_index("seed").reindex(draws["seeds"])
                for row in rows:
                    key = QUANTITIES.get(row["quantity"], f"rms_sigma_{row['quantity']}")
                    if "own_prediction" in draws:
                        row["own_predicted_m"] = draws["own_prediction"][key]["rms_m"]
                        row["ratio_own"] = row["realized_m"] / row["own_predicted_m"]
                    if row["quantity"] in AXES:
                        bird = ok[f"rmse_{row['quantity']}"].to_numpy(float)
                        row["gnss_draw_ratio"] = draws["gnss_draw_ratio"][row["quantity"]]
                        row["bird_gnss_correlation"] = float(np.corrcoef(bird, draws["gnss_rms_m"][row["quantity"]])[0, 1])
                # Which parameter errors follow the seeds' GNSS/INS draw (correlation across seeds with its mean per axis).
                draws["parameter_gnss_correlation"] = {
                    name: {axis: float(np.corrcoef(ok[f"err_{name}"].to_numpy(float), draws["gnss_mean_m"][axis])[0, 1]) for axis in AXES}
                    for name in QUANTITIES}
                entry["draws"] = draws
            result["scenarios"].append(entry)
            print(f"{label}: {outcome['seeds']} seeds, within 1 cm {outcome['within_1cm']}; " +
                  ", ".join(f"{r['quantity']} {100 * r['predicted_m']:.2f}/{100 * r['realized_m']:.2f} cm" for r in rows))
    result["provenance"] = provenance()
    atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
