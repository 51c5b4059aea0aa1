"""Write docs/results.md from benchmarks/results/*.json (``make results``).

Every figure in the tables is read from a result JSON and formatted here; nothing is typed in by
hand, so the document cannot drift from the measurements (tests/test_results_doc.py regenerates it
and compares). Each section names the command that reproduces its JSON and that JSON's provenance
(commit, date, machine; see benchmarks/provenance.py). The short notes under a table are the
project's reading of those numbers; a note that quotes a figure no JSON holds says so.

    .venv/bin/python benchmarks/make_results.py [--out docs/results.md]

Standard library only (no fgloc import): it runs in a second and does not depend on the code
whose results it prints.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
OUT = ROOT / "docs" / "results.md"
AXES = 3


def load(name: str) -> dict:
    return json.loads((RESULTS / name).read_text())


def f(x: float, digits: int) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def trio(v: list[float], digits: int, scale: float = 1.0, sep: str = " / ") -> str:
    return sep.join(f(scale * x, digits) for x in v)


def short(x: float) -> str:
    """.0245 style (metres, four decimals, no leading zero) as the smoother tables have always used."""
    return f"{x:.4f}".replace("0.", ".", 1)


def span(values: list[float], digits: int, scale: float = 1.0) -> str:
    return f"{f(scale * min(values), digits)}-{f(scale * max(values), digits)}"


def mean(values: list[float]) -> float:
    return sum(values) / len(values)


def paired(diffs: list[float]) -> tuple[float, float]:
    """Mean and standard error of paired differences."""
    n, m = len(diffs), mean(diffs)
    return m, math.sqrt(sum((d - m) ** 2 for d in diffs) / (n - 1) / n)


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def provenance_line(files: dict[str, dict]) -> str:
    """One line per JSON: commit, date, machine, as recorded in the file (or in its entries)."""
    parts = []
    for name, p in files.items():
        m = p.get("machine", {})
        if m.get("recorded") is False:
            machine = "machine not recorded (provenance backfilled from git history: commit and date of the commit that last wrote the file)"
        else:
            machine = f"{m.get('cores')} cores, {m.get('cpu')}, {m.get('platform')}, Python {m.get('python')}"
        parts.append(f"`{name}`: commit `{p.get('commit')}`, {p.get('date')}, {machine}")
    return "Provenance: " + "; ".join(parts) + "."


def section(title: str, command: str, files: dict[str, dict], remark: str = "") -> list[str]:
    return ["", f"## {title}", "", f"Reproduce: `{command}`{remark}", "", provenance_line(files), ""]


# --------------------------------------------------------------------------------------------------


def simulator() -> list[str]:
    sim = load("sim.json")
    files = {f"sim.json[{k}]": v["provenance"] for k, v in sorted(sim.items())}
    out = section("Simulator", ".venv/bin/python benchmarks/bench_sim.py --scenario flight2 --repeat 3", files, " (and `--scenario flight1`, `--scenario flight3`)")
    rows = []
    for name, r in sorted(sim.items()):
        vis = " / ".join(f"{100 * v:.1f}" for _, v in sorted(r["marker_visibility"].items()))
        rows.append([f"{name} ({r['duration_s']:.0f} s)", f"{r['simulate_s_best']:.1f} / {r['simulate_cpu_s_best']:.1f} (target <= {r['target_simulate_s']:.0f})",
                     str(len(r["runs"])), vis, f"{r['swing_deg']['max']:.1f} / {r['swing_deg']['rms']:.1f}", f"{r['uav_speed_max_m_s']:.1f}",
                     f"{r['uav_bank_max_deg']:.1f}", f"{100 * r['outer_circle_centre_error_m']['median']:.1f} / {100 * r['outer_circle_centre_error_m']['p95']:.1f}"])
    out += table(["scenario", "simulate() best wall / CPU (s)", "repeats", "marker visibility 1 / 2 (%)", "swing max / rms (deg)",
                  "UAV speed max (m/s)", "bank max (deg)", "outer-ring circle pose centre error median / p95 (cm)"], rows)
    out += ["", "Wall times on a shared 2-core machine are noisy; the CPU time is the steadier figure."]
    return out


def renderer() -> list[str]:
    r = load("render.json")
    out = section(f"Renderer ({r['resolution'][0]}x{r['resolution'][1]}, {r['threads']} thread, medians)", ".venv/bin/python benchmarks/bench_render.py", {"render.json": r["provenance"]})
    rows = [[r_["color"] + (" + video" if r_["video"] else ""), f(r_["wall_ms_median"], 1), f(r_["cpu_ms_median"], 1), f(r_["fps_cpu_median"], 0)] for r_ in r["results"]]
    out += table(["mode", "wall ms", "CPU ms", "frames/s (CPU)"], rows)
    e = r["edge_accuracy"]
    out += ["", f"Rendered ring edges against the truth conics ({e['rings']} rings, {e['edge_points']} edge points): "
            f"median {e['median_px']:.3f} px, p95 {e['p95_px']:.3f} px, max {e['max_px']:.3f} px."]
    return out


def ukf_accuracy() -> list[str]:
    acc, speed = load("ukf_accuracy.json"), load("ukf.json")
    out = section("UKF on Lie groups: accuracy and speed", ".venv/bin/python benchmarks/accuracy_ukf.py; .venv/bin/python benchmarks/bench_ukf.py",
                  {"ukf_accuracy.json": acc["provenance"], "ukf.json": speed["provenance"]})
    paper = acc["paper_me"]
    out += ["Conic-level flights, each scenario's own seed and seeds 11, 12, 13. `ukf` is the paper's state; `ukf-bias` adds IMU bias "
            "states; `ukf-vector` is the filterpy baseline with an additive quaternion. Paper ME (m): "
            + ", ".join(f"{k} {trio(v, 3, sep='/')}" for k, v in paper.items()) + ".", ""]
    methods = list(dict.fromkeys(r["method"] for r in acc["runs"]))
    runs = sorted(acc["runs"], key=lambda r: (methods.index(r["method"]), r["flight"], r["seed"]))
    rows = []
    for r in runs:
        band = r["nees_band"]
        rows.append([r["flight"], str(r["seed"]), r["method"], trio(r["me"], 3, sep="/"), trio(r["sd"], 3, sep="/"),
                     f"{r['nees']:.2f} [{band[0]:.2f}, {band[1]:.2f}] {'in' if r['nees_inside'] else 'out'}", f"{r['final']['rope_length']:+.3f}",
                     f(r["dt_max_after_30s"], 3), f(r["tf_max_after_30s"], 3), str(r["gated"]["fiducial"])])
    out += table(["flight", "seed", "method", "ME E / N / U (m)", "SD E / N / U (m)", "NEES [95 % band]", "rope final err (m)",
                  "max dt after 30 s (m)", "max t_F after 30 s (m)", "gated fixes"], rows)
    ukf = [r for r in acc["runs"] if r["method"] == "ukf"]
    n = len(ukf)
    me_ok = sum(all(abs(m) <= p for m, p in zip(r["me"], paper[r["flight"]])) for r in ukf)
    worst_rope = max(ukf, key=lambda r: r["rope_final_abs"])
    out += ["", f"Against the targets ({n} runs of `ukf`): ME per axis at or below the paper's in {me_ok}/{n}; "
            f"final rope length within 2 cm in {sum(r['rope_final_abs'] <= 0.02 for r in ukf)}/{n} "
            f"(worst {100 * worst_rope['final']['rope_length']:+.1f} cm, at {abs(worst_rope['rope_final_z']):.1f} sigma); "
            f"average NEES inside its 95 % band in {sum(r['nees_inside'] for r in ukf)}/{n} "
            f"({sum(r['nees'] < r['nees_band'][0] for r in ukf)} below, {sum(r['nees'] > r['nees_band'][1] for r in ukf)} above); "
            f"t_F within 2 cm after 30 s in {sum(r['tf_max_after_30s'] <= 0.02 for r in ukf)}/{n}; "
            f"dt within 2 cm after 30 s in {sum(r['dt_max_after_30s'] <= 0.02 for r in ukf)}/{n} "
            f"(max {span([r['dt_max_after_30s'] for r in ukf], 1, 100)} cm; final {span([r['dt_final_max'] for r in ukf], 1, 100)} cm). "
            "The NEES band uses the effective number of independent samples of each run.", ""]
    fl = speed["flight"]
    out += [f"Speed ({fl['scenario']} seed {fl['seed']}, {speed['flight_duration_s']:.0f} s, {speed['imu_rate_hz']:.0f} Hz IMU, {speed['conics']} conics, "
            f"{speed['fixes_used']} fixes used, best of {len(speed['runs'])}): {speed['best_wall_s']:.2f} s wall "
            f"({speed['realtime_factor_wall']:.1f}x on the wall clock), {speed['best_cpu_s']:.2f} s CPU, "
            f"**{speed['realtime_factor_cpu']:.1f}x real time on CPU** (target {speed['target_realtime_factor']:.0f}x)."]
    out += speed_details(speed, "UKF")
    return out


def speed_details(r: dict, what: str) -> list[str]:
    """The load, the interleaved old/new CPU times and the profile breakdown a speed JSON carries
    (bench_ukf.py, bench_fixed_lag.py), where present."""
    out = []
    if "realtime_factor_cpu" in r and "load_average_1_5_15" in r:
        out += ["", f"The machine was loaded by other jobs (load average {r['load_average_1_5_15'][0]:.1f} on 2 cores): wall times "
                "are inflated, CPU times (user + sys) less so."]
    if "interleaved" in r:
        i = r["interleaved"]
        pairs = "; ".join(f"{p['baseline_cpu_s']:.2f} / {p['current_cpu_s']:.2f}" for p in i["pairs"])
        out += ["", f"{what} old against new on the same flight, run for run in the same minutes (baseline `{i['baseline']}` / this code, "
                f"CPU s of one warm run each, in its own process): {pairs}; best {i['best_baseline_cpu_s']:.2f} / "
                f"{i['best_current_cpu_s']:.2f} s, **x{i['ratio_of_best']:.2f}**."]
    if "profile" in r:
        p, before = r["profile"], r.get("baseline_profile")
        names = sorted(p["shares"], key=lambda name: -p["shares"][name])
        if before is None:
            out += ["", f"Where the time goes (cProfile of one run, {p['profiled_total_seconds']:.1f} s profiled; shares of `run_filter`):", ""]
            out += table(["part", "share (%)", "seconds under cProfile"], [[n, f(100 * p["shares"][n], 1), f(p["seconds"][n], 2)] for n in names])
        else:
            out += ["", f"Where the time goes (cProfile of one run each, seconds under the profiler, which inflates Python-heavy parts; "
                    f"baseline `{r['interleaved']['baseline']}` {before['profiled_total_seconds']:.1f} s, this code "
                    f"{p['profiled_total_seconds']:.1f} s):", ""]
            out += table(["part", "baseline (s)", "baseline share (%)", "this code (s)", "this code share (%)"],
                         [[n, f(before["seconds"].get(n, 0.0), 2), f(100 * before["shares"].get(n, 0.0), 1), f(p["seconds"][n], 2),
                           f(100 * p["shares"][n], 1)] for n in names])
    return out


def ukf_bound() -> list[str]:
    b = load("ukf_bound.json")
    out = section("What the data allow: Cramer-Rao bound against the UKF", ".venv/bin/python benchmarks/bound_ukf.py --seeds default 11 12 13 21 22",
                  {"ukf_bound.json": b["provenance"]})
    seeds = sorted({r["seed"] for r in b["runs"]})
    out += [f"Cramer-Rao bound of the batch graph linearized at the truth, on the flight cut at first fix + {b['at']:.0f} s and on the whole flight, "
            f"beside the UKF's sigma and largest absolute error (cm; ranges over the {len({(r['seed']) for r in b['runs'] if r['flight'] == 'flight1'})} "
            f"seeds of each flight; seeds in the file: {', '.join(map(str, seeds))}).", ""]
    rows = []
    for flight in sorted({r["flight"] for r in b["runs"]}):
        mine = [r for r in b["runs"] if r["flight"] == flight]
        for when, label in (("mid", f"{b['at']:.0f} s"), ("end", "end")):
            def cell(p: str) -> str:
                return (f"{span([r[f'crb_{when}'][p] for r in mine], 2, 100)} / {span([r[f'ukf_{when}_sigma'][p] for r in mine], 2, 100)} / "
                        f"{f(100 * max(abs(r[f'ukf_{when}_error'][p]) for r in mine), 2)}")
            tf_worst = [max(v for k, v in r[f"crb_{when}"].items() if k.startswith("tf")) for r in mine]
            rows.append([flight, label, cell("rope_length"), cell("dt_z"),
                         f"{span([r[f'crb_{when}']['dt_x'] for r in mine], 2, 100)}, {span([r[f'crb_{when}']['dt_y'] for r in mine], 2, 100)}",
                         span(tf_worst, 2, 100)])
    out += table(["flight", "when", "l: CRB / UKF sigma / max err", "dt_z: CRB / UKF sigma / max err", "dt_x, dt_y CRB", "t_F CRB (worst axis)"], rows)
    ratios = []
    for p in ("rope_length", "dt_z"):
        for when, label in (("mid", f"at {b['at']:.0f} s"), ("end", "at the end")):
            ratios.append(f"{'l' if p == 'rope_length' else p} {label} {span([r[f'ukf_{when}_sigma'][p] / r[f'crb_{when}'][p] for r in b['runs']], 2)}")
    out += ["", "UKF sigma over the bound (all runs): " + "; ".join(ratios) + "."]
    out += ["", "Vision, rope and AHRS fix only the sum l + dt_z; only changes of the rope's direction seen from the camera separate "
            "the two, so the bound on dt_z shrinks with that excitation. A dt_z bound near 2 cm or above at 30 s means "
            "\"dt within 2 cm after 30 s\" is not something these flights contain."]
    return out


def peer_ukfm() -> list[str]:
    d = load("peer_ukfm.json")
    out = section("The generic UKF against UKF-M on UKF-M's problem", ".venv/bin/python benchmarks/peer_ukfm.py --data DIR",
                  {"peer_ukfm.json": d["provenance"]})
    out += [f"{d['problem']}, UKF-M's recorded runs (`{d['data']}`, seeds {', '.join(sorted({str(r['seed']) for r in d['runs']}))}). "
            "Modes: `ukfm` = UKF-M's scheme (separate state and noise sigma sets, 1e-9 I); `default` = fgloc's augmented set with the "
            "unscented covariance about the weighted mean; `algorithm-1` = the same about the central point (the paper as written). "
            "Differences: largest over all steps, relative, against UKF-M's estimates and covariances. NEES per axis, averaged over "
            "the steps; RMSE over the steps (attitude angle, 3D position).", ""]
    rows = [[str(r["seed"]), r["mode"], f"{r['max_rel_state_diff']:.1e}", f"{r['max_rel_cov_diff']:.1e}",
             f"{f(r['nees_attitude'], 2)} / {f(r['nees_position'], 2)}", f"{f(r['ukfm_nees_attitude'], 2)} / {f(r['ukfm_nees_position'], 2)}",
             f"{f(r['rmse_attitude_deg'], 2)} / {f(r['rmse_position_m'], 3)}", f"{f(r['ukfm_rmse_attitude_deg'], 2)} / {f(r['ukfm_rmse_position_m'], 3)}",
             f(1e3 * r["seconds_per_step"], 2)] for r in sorted(d["runs"], key=lambda r: (r["seed"], d["modes"].index(r["mode"])))]
    out += table(["seed", "mode", "max rel. state diff", "max rel. cov. diff", "NEES att. / pos.", "UKF-M NEES att. / pos.",
                  "RMSE att. (deg) / pos. (m)", "UKF-M RMSE att. / pos.", "ms per step"], rows)
    means = []
    for mode in d["modes"]:
        mine = [r for r in d["runs"] if r["mode"] == mode]
        means.append(f"{mode} {f(mean([r['nees_attitude'] for r in mine]), 2)} / {f(mean([r['nees_position'] for r in mine]), 2)}")
    peer = [r for r in d["runs"] if r["mode"] == d["modes"][0]]
    means.append(f"UKF-M {f(mean([r['ukfm_nees_attitude'] for r in peer]), 2)} / {f(mean([r['ukfm_nees_position'] for r in peer]), 2)}")
    out += ["", "NEES attitude / position, mean over the seeds: " + "; ".join(means) + "."]
    return out


MV_LABELS = {"paper": "Alg. 1", "reset": "reset", "iterated": "iterated", "vector": "vector"}


def _mv_table(runs: list[dict], conditions: list[str]) -> list[str]:
    rows = []
    keys = list(dict.fromkeys(r["method_key"] for r in runs))
    order = [k for k in MV_LABELS if k in keys] + [k for k in keys if k not in MV_LABELS]
    for c in conditions:
        for key in order:
            mine = [r for r in runs if r["condition"] == c and r["method_key"] == key]
            ok = [r for r in mine if not r["failed"]]
            if not mine:
                continue
            if not ok:
                rows.append([c, MV_LABELS.get(key, key), f"failed {len(mine)}/{len(mine)}"] + ["–"] * 5)
                continue
            rm = [math.sqrt(mean([r["rmse"][i] ** 2 for r in ok])) for i in range(AXES)]  # RMSE over the pooled seeds
            head = [abs(r["heading_final_deg"]) for r in ok]
            pooled = sum(r["nees_samples"] * r["nees"] for r in ok) / sum(r["nees_samples"] for r in ok)
            digits = 2 if max(rm) >= 1.0 else 4
            rows.append([c, MV_LABELS.get(key, key), f"{sum(r['diverged'] for r in mine)}/{len(mine)}", trio(rm, digits),
                         f(mean([r["att_settled_mean_deg"] for r in ok]), 3), f"{f(mean(head), 2)} / {f(max(head), 2)}",
                         f(pooled, 2) if pooled < 1000 else f(pooled, 0), f(mean([r["runtime_s"] for r in ok]), 1)])
    return table(["condition", "method", "diverged", "RMSE E / N / U (m)", "attitude err after settling (deg)", "final heading mean / max (deg)",
                  "pooled NEES", "runtime (s)"], rows)


def manifold_vs_vector_no_heading() -> list[str]:
    mv = load("manifold_vs_vector_no_heading.json")
    out = section("Manifold vs vector-space UKF without AHRS heading, on the current filter",
                  ".venv/bin/python benchmarks/manifold_vs_vector.py --conditions no-heading-ahrs --methods paper vector "
                  "--out benchmarks/results/manifold_vs_vector_no_heading.json", {"manifold_vs_vector_no_heading.json": mv["provenance"]})
    out += [f"flight3 with {mv['no_heading_scenario']} (benchmarks/), seeds {', '.join(map(str, mv['seeds']))}; scored after "
            f"{mv['settle_s']:.0f} s; diverged = max 3D error > {mv['diverge_m']} m. The unscented covariance of issue 14; both "
            "filters keep the paper's state (no time-offset state).", ""]
    out += _mv_table(mv["runs"], mv["conditions"])
    out += ["", "Per seed: initial heading error and 3D RMSE (m; * = diverged):", ""]
    return out + _mv_per_seed(mv["runs"]) + [""]


def _mv_per_seed(runs: list[dict]) -> list[str]:
    """Per seed: the initial heading error and each method's 3D RMSE (* = diverged)."""
    keys = [k for k in MV_LABELS if any(r["method_key"] == k for r in runs)]
    rows = []
    for seed in sorted({r["seed"] for r in runs}):
        mine = {r["method_key"]: r for r in runs if r["seed"] == seed}
        first = next(iter(mine.values()))
        rows.append([str(seed), f(first["heading_initial_deg"], 0)] + [
            (f(mine[k]["rmse_3d"], 3) + ("*" if mine[k]["diverged"] else "")) if k in mine and not mine[k]["failed"] else "–" for k in keys])
    return table(["seed", "initial heading err (deg)"] + [MV_LABELS[k] for k in keys], rows)


def manifold_vs_vector() -> list[str]:
    mv = load("manifold_vs_vector.json")
    out = section("Manifold vs vector-space UKF", ".venv/bin/python benchmarks/manifold_vs_vector.py", {"manifold_vs_vector.json": mv["provenance"]})
    out += [f"flight3, seeds {', '.join(map(str, mv['seeds']))}; means over seeds, scored after {mv['settle_s']:.0f} s; diverged = max 3D error "
            f"> {mv['diverge_m']} m. The file's own `commit` field records the code measured: `{mv.get('commit')}`. "
            f"Conditions: `degraded-ahrs` = {mv['degraded_scenario']}, `no-heading-ahrs` = {mv['no_heading_scenario']} (benchmarks/), "
            f"`initial-error` = {mv['initial_error_deg']:.0f} deg initial attitude error. "
            "`Alg. 1` is the paper's filter as written; `reset` adds the error-state covariance reset after each correction; "
            "`iterated` re-linearizes each update about its own result; `vector` is the filterpy additive-quaternion UKF on the same "
            "fixes, schedule, noise, gating and prior.", ""]
    out += _mv_table(mv["runs"], mv["conditions"])
    nh = [r for r in mv["runs"] if r["condition"] == "no-heading-ahrs"]
    if nh:
        out += ["", "Per seed without AHRS heading: initial heading error and 3D RMSE (m; * = diverged):", ""]
        out += _mv_per_seed(nh)
    alpha = load("manifold_vs_vector_alpha.json")
    out += ["", f"Sigma-point spread (`manifold_vs_vector_alpha.json`, {len(alpha['runs'])} runs merged from {len(alpha['parts'])} parts; "
            f"{provenance_line({'manifold_vs_vector_alpha.json': alpha['provenance']})[len('Provenance: '):]} Note in the file: {alpha.get('note', '')}"]
    spreads = sorted(dict.fromkeys(r["method"].partition(" [")[2].rstrip("]") or "alpha 0.1" for r in alpha["runs"]), key=lambda x: float(x.split()[-1]))
    out += ["", "Diverged runs per UT spread: Alg. 1, vector (beta 2, kappa 0; alpha 0.1 is the default):", ""]
    rows = []
    for c in alpha["conditions"]:
        cells = []
        for sp in spreads:
            def count(key: str) -> str:
                mine = [r for r in alpha["runs"] if r["condition"] == c and r["method_key"] == key
                        and (r["method"].partition(" [")[2].rstrip("]") or "alpha 0.1") == sp]
                return f"{sum(r['diverged'] for r in mine)}/{len(mine)}" if mine else "–"
            cells.append(f"{count('paper')}, {count('vector')}")
        rows.append([c] + cells)
    out += table(["condition"] + spreads, rows)
    out += ["", "Read with the table: the manifold filter does not beat the vector-space baseline in general. Runtimes were taken "
            "on a loaded machine."]
    return out


def manifold_vs_vector_peer() -> list[str]:
    d = load("manifold_vs_vector_peer.json")
    out = section("Manifold vs vector-space UKF on the peer's problem", ".venv/bin/python benchmarks/manifold_vs_vector.py --peer DIR",
                  {"manifold_vs_vector_peer.json": d["provenance"]})
    out += [f"{d['problem']} (`{d['data']}`, seeds {', '.join(sorted({str(r['seed']) for r in d['runs']}))}), each started from "
            f"{' and '.join(f'{x:g}' for x in d['initial_errors_deg'])} deg initial attitude error about {d['draws']} random axes per seed "
            "(attitude sigma per axis = error / sqrt(3)); UKF-M's spread (alpha 1e-3). Means over the runs; NEES per axis over all steps; "
            "RMSE over all steps and over the last third; final errors at the last step.", ""]
    rows = []
    for deg in d["initial_errors_deg"]:
        for key in dict.fromkeys(r["method_key"] for r in d["runs"]):
            mine = [r for r in d["runs"] if r["initial_error_deg"] == deg and r["method_key"] == key]
            ok = [r for r in mine if not r["failed"]]
            if not mine:
                continue
            if not ok:
                rows.append([f"{deg:g}", mine[0]["method"], str(len(mine)), str(len(mine))] + ["–"] * 4)
                continue
            m = lambda k: mean([r[k] for r in ok])  # noqa: E731
            rows.append([f"{deg:g}", mine[0]["method"], str(len(mine)), str(len(mine) - len(ok)),
                         f"{f(m('nees_attitude'), 2)} / {f(m('nees_position'), 2)}", f"{f(m('rmse_attitude_deg'), 2)} / {f(m('rmse_position_m'), 3)}",
                         f"{f(m('rmse_attitude_deg_last_third'), 2)} / {f(m('rmse_position_m_last_third'), 3)}",
                         f"{f(m('final_attitude_deg'), 2)} / {f(m('final_position_m'), 3)}"])
    out += table(["initial error (deg)", "method", "runs", "failed", "NEES att. / pos.", "RMSE att. (deg) / pos. (m)",
                  "last third att. / pos.", "final att. (deg) / pos. (m)"], rows)
    return out


def consistency_parameters(name: str = "consistency_parameters.json", title: str = "Per-parameter consistency over seeds: UKF and batch",
                           command: str = ".venv/bin/python benchmarks/consistency_parameters.py") -> list[str]:
    d = load(name)
    out = section(title, command, {name: d["provenance"]})
    priors = d["runs"][0]["priors"]
    out += [f"Conic-level flights; the simulator draws l, dt and t_F from the priors it writes (rope {100 * priors['rope_length']:.0f} cm, "
            f"lever arm {100 * priors['lever_arm']:.0f} cm, markers {100 * priors['marker_position']:.0f} cm per axis), which both "
            f"estimators take as theirs. `mid` = first fix + {d['at_s']:.0f} s (the batch on the flight cut there), `end` = the whole "
            "flight. NEES = mean of (error / sigma)^2 over the seeds (t_F pooled over markers and axes); the band is the chi-square 95 % "
            "band of one parameter over that many seeds. `flight3-excited` = benchmarks/flight3_excited.yaml (40 m legs)."
            + (f" This file: {d['provenance']['note']}." if d["provenance"].get("note") else "") + _merged_runs(d["provenance"]), ""]
    rows = [[r["flight"], r["method"], r["when"], str(r["seeds"]), f(r["nees_l"], 2),
             f"{f(r['nees_dt_x'], 2)} / {f(r['nees_dt_y'], 2)} / {f(r['nees_dt_z'], 2)}", f(r["nees_t_F"], 2),
             f"[{f(r['band_l'][0], 2)}, {f(r['band_l'][1], 2)}]", f"{r['l_within_2cm']}/{r['seeds']}", f"{r['dt_within_2cm']}/{r['seeds']}"]
            for r in d["summary"]]
    out += table(["flight", "method", "when", "seeds", "NEES l", "NEES dt_x / dt_y / dt_z", "NEES t_F", "95 % band",
                  "l within 2 cm", "max dt within 2 cm"], rows)
    return out


def consistency_parameters_true_rope() -> list[str]:
    return consistency_parameters("consistency_parameters_true_rope.json", "Per-parameter consistency: the UKF with the flight's (true) rope",
                                  ".venv/bin/python benchmarks/consistency_parameters.py --methods ukf --flights flight1 flight2 --ukf-rope flight "
                                  "--out benchmarks/results/consistency_parameters_true_rope.json")


def consistency_noise_terms() -> list[str]:
    out = []
    for name, title, command, what in (
            ("consistency_noise_terms.json", "Which noise-model term makes dt_x / dt_y's sigma too wide (the study)",
             ".venv/bin/python benchmarks/consistency_noise_terms.py --rope-sigma 0.005 --methods ukf batch",
             "the model before the ninth session (the rope constraint at 5 mm, `--rope-sigma 0.005`)"),
            ("consistency_noise_terms_fixed.json", "The same with the flight's rope, on seeds not in the study",
             ".venv/bin/python benchmarks/consistency_noise_terms.py --seeds 3 4 5 --methods ukf batch "
             "--out benchmarks/results/consistency_noise_terms_fixed.json",
             "the flight's rope (flight.yaml `rope.stretch_sigma`; the simulator's is 0, so the 0.5 mm floor)")):
        d = load(name)
        s = d["summary"]
        out += section(title, command, {name: d["provenance"]})
        out += [f"Conic-level flights (simulated to first fix + {d['at_s']:.0f} s + 2 s), {what}. First the fixes (the estimators' front "
                "end) against the true marker centre in the true camera frame: the range error's z^2 along the line of sight and the "
                "NEES per dof across it (1 when the stated covariance is the error's). Then the estimators cut at first fix + "
                f"{d['at_s']:.0f} s with one term of their noise model times {d['scale']:g} (one sigma; the flight's data unchanged), over the "
                "cases: rms error and rms sigma of dt_x / dt_y, their NEES, and the NEES of l, dt_z and t_F (pooled over markers and "
                "axes). The term that is too wide is the one whose scaling brings sigma to the error.", ""]
        rows = [[flight, label.replace("_", "-"), str(x["n"]), f(x["range_z2"], 2), f(x["lateral_nees_per_dof"], 2),
                 f"{f(x['range_rms_error_mm'], 1)} / {f(x['range_rms_sigma_mm'], 1)}",
                 f"{f(x['lateral_rms_error_mm'], 3)} / {f(x['lateral_rms_sigma_mm'], 3)}"]
                for flight, fixes in s["fixes"].items() for label, x in fixes.items() if x["n"]]
        out += table(["flight", "fixes", "n", "range z^2", "lateral NEES / dof", "range rms error / sigma (mm)",
                      "lateral rms error / sigma (mm)"], rows)
        out += [""]
        rows = [[method, term, str(t["cases"]), f"{f(100 * t['dt_x']['rms_error'], 2)} / {f(100 * t['dt_x']['rms_sigma'], 2)}",
                 f"{f(100 * t['dt_y']['rms_error'], 2)} / {f(100 * t['dt_y']['rms_sigma'], 2)}", f"{f(t['dt_x']['nees'], 2)} / {f(t['dt_y']['nees'], 2)}",
                 f"{f(t['l']['nees'], 2)} / {f(t['dt_z']['nees'], 2)} / {f(t['t_F']['nees'], 2)}"]
                for method in ("ukf", "batch") for term, t in s.get(method, {}).items()]
        out += table(["method", f"term x {d['scale']:g}", "cases", "dt_x rms error / sigma (cm)", "dt_y rms error / sigma (cm)",
                      "NEES dt_x / dt_y", "NEES l / dt_z / t_F"], rows)
    return out


def consistency_densities() -> list[str]:
    d = load("consistency_densities.json")
    out = section("The UKF's parameters with and without a rig drift", ".venv/bin/python benchmarks/consistency_densities.py",
                  {"consistency_densities.json": d["provenance"]})
    out += [f"The UKF with the random-walk density of the rope length, camera offset and marker centres set alike (m/sqrt(s); "
            f"0 is the default, a rig constant within the flight, as the simulator draws it; 1e-4 was the default before), beside the batch "
            f"on the same flights (its entries in {d['batch_source']}, walks of its own options). `mid` = first fix + {d['at_s']:.0f} s, "
            "`end` = the whole flight. Per parameter: NEES over the seeds, rms error / rms reported sigma (cm); the chi-square 95 % "
            f"band of one parameter's NEES over {d['summary'][0]['seeds']} seeds is {_nees_band(d['summary'][0]['seeds'])}.", ""]
    names = ("rope_length", "dt_x", "dt_y", "dt_z")
    rows = [[r["flight"], r["estimator"], r["when"], str(r["seeds"])]
            + [f"{f(r[f'nees_{k}'], 2)}, {f(100 * r[f'rms_error_{k}'], 2)} / {f(100 * r[f'rms_sigma_{k}'], 2)}" for k in names]
            for r in d["summary"]]
    out += table(["flight", "estimator (density)", "when", "seeds", "l", "dt_x", "dt_y", "dt_z"], rows)
    return out


def batch_walks() -> list[str]:
    return _batch_walks("batch_walks.json", "The batch's parameters with and without its walks", ".venv/bin/python benchmarks/batch_walks.py")


def batch_walks_12() -> list[str]:
    return _batch_walks("batch_walks_12.json", "The batch's parameters with and without its walks, 12 seeds",
                        ".venv/bin/python benchmarks/batch_walks.py --seeds 0 1 2 3 4 5 6 7 8 9 10 11 --floors 1e-5 "
                        "--out benchmarks/results/batch_walks_12.json")


def _batch_walks(name: str, title: str, command: str) -> list[str]:
    d = load(name)
    out = section(title, command, {name: d["provenance"]})
    out += [f"The batch on the flights of consistency_parameters cut at first fix + {d['at_s']:.0f} s, with the random walks of the "
            "rope length, camera offset, marker centres and time offset it had before session 8 (`drifting`) and with all four at a "
            "floor (m/sqrt(s)). Converged: Levenberg-Marquardt stopped on its tolerance (not on max_iterations); marginals: every sigma "
            "finite and positive. Per parameter (t_F pooled over markers and axes): NEES over the seeds, rms error / rms reported "
            f"sigma (cm); the chi-square 95 % band of one parameter's NEES over {d['summary'][0]['seeds']} seeds is "
            f"{_nees_band(d['summary'][0]['seeds'])}.", ""]
    groups = ("l", "dt_x", "dt_y", "dt_z", "t_F")
    rows = [[r["flight"], r["walks"], str(r["seeds"]), f"{r['converged']} / {r['sigmas_positive']}"]
            + [f"{f(r[f'nees_{g}'], 2)}, {f(100 * r[f'rms_error_{g}'], 2)} / {f(100 * r[f'rms_sigma_{g}'], 2)}" for g in groups]
            for r in d["summary"]]
    out += table(["flight", "walks", "seeds", "converged / marginals", *groups], rows)
    return out


def _nees_band(seeds: int) -> str:
    """The chi-square 95 % band of the mean of ``seeds`` squared unit normals."""
    from scipy.stats import chi2

    return f"[{chi2.ppf(0.025, seeds) / seeds:.2f}, {chi2.ppf(0.975, seeds) / seeds:.2f}]"


def _merged_runs(provenance: dict) -> str:
    """The earlier runs a JSON merged with ``--update`` (its ``previous`` chain): commit, date, note."""
    runs, p = [], provenance.get("previous")
    while p:
        runs.append(f"`{p.get('commit')}` ({p.get('date')}{'; ' + p['note'] if p.get('note') else ''})")
        p = p.get("previous")
    return f" Rows merged from earlier runs (`--update`) were measured at: {', '.join(runs)}." if runs else ""


def consistency_sources() -> list[str]:
    return _consistency_sources("consistency_sources.json", "Per-parameter NEES by error source (UKF)",
                                ".venv/bin/python benchmarks/consistency_sources.py [--paper-state]")


def consistency_sources_flight3() -> list[str]:
    return _consistency_sources("consistency_sources_flight3.json", "Per-parameter NEES by error source, flight3 (UKF, constant rig)",
                                ".venv/bin/python benchmarks/consistency_sources.py --flight flight3 --seeds 0 1 2 --configs all-on "
                                "all-but-gnss-ins all-but-ahrs all-but-imu-bias all-but-conic-noise all-but-edge-bias "
                                "--out benchmarks/results/consistency_sources_flight3.json")


def _consistency_sources(name: str, title: str, command: str) -> list[str]:
    d = load(name)
    out = section(title, command, {name: d["provenance"]})
    out += [f"{d['flight']}, the UKF at first fix + {d['at_s']:.0f} s over the seeds of each row, on the same simulated flights with the "
            "simulator's error sources switched off (`simulate(errors_off=...)`: the other sources' draws unchanged, flight.yaml's noise "
            "levels unchanged, so the filter's tuning is the same in every row). `all-off`: what remains is model error; "
            "`only-X`: source X alone; `all-but-X`: every source but X. UKF model `paper`: the paper's state (the camera time offset "
            "as white time-sync noise); `time-offset-state`: the offset as a state (the default). NEES = mean (error / sigma)^2 "
            "(t_F pooled over markers and axes); rms error and mean reported sigma in cm."
            + _merged_runs(d["provenance"]), ""]
    rows = []
    for model, configs in d["models"].items():
        for name, entry in configs.items():
            for method, s in entry["stats"].items():
                rows.append([model, name, method, str(s["seeds"]), f(s["l"]["nees"], 2),
                             f"{f(s['dt_x']['nees'], 2)} / {f(s['dt_y']['nees'], 2)} / {f(s['dt_z']['nees'], 2)}", f(s["t_F"]["nees"], 2),
                             f"{f(100 * s['l']['rms_error'], 2)} / {f(100 * s['l']['mean_sigma'], 2)}",
                             f"{f(100 * s['t_F']['rms_error'], 2)} / {f(100 * s['t_F']['mean_sigma'], 2)}"])
    out += table(["UKF model", "configuration", "method", "seeds", "NEES l", "NEES dt_x / dt_y / dt_z", "NEES t_F",
                  "l rms / sigma (cm)", "t_F rms / sigma (cm)"], rows)
    return out


SMOOTHING_METHODS = (("ukf", "UKF"), ("fixed-lag", "fixed-lag 2 s"), ("batch-position", "batch, position factor"), ("batch-conic", "batch, conic factor"))


def smoothers() -> list[str]:
    s = load("smoothing.json")
    out = section("Smoothers (default seeds)", ".venv/bin/python benchmarks/bench_smoothing.py", {"smoothing.json": s["provenance"]})
    out += ["RMSE per axis E / N / U (m), conic-level, each scenario's own seed; all methods on the same calibrated fixes; fixed lag: "
            "2 s window, every camera frame a keyframe.", ""]
    rows = [[f"{r['scenario']} (seed {r['seed']})"] + [" ".join(short(v) for v in r["methods"][m]["rmse"]) if m in r["methods"] else "–" for m, _ in SMOOTHING_METHODS]
            for r in s["results"]]
    out += table(["flight"] + [label for _, label in SMOOTHING_METHODS], rows)
    out += ["", "Batch RMSE / sqrt(Cramer-Rao bound), E / N / U (a ratio below 1 means the bound as modelled is not a lower bound "
            "there: part of the simulated errors' time correlation is modelled as white):", ""]
    rows = [[r["scenario"]] + [trio(r["methods"][m]["rmse_over_bound"], 2) for m in ("batch-position", "batch-conic")] for r in s["results"]]
    out += table(["flight", "position factor", "conic factor"], rows)
    rows = []
    for r in s["results"]:
        m = r["methods"]
        rows.append([r["scenario"], f"{r['duration']:.0f}", f(m["ukf"]["runtime"], 1), f"{f(m['fixed-lag']['runtime'], 1)} ({f(m['fixed-lag']['realtime_factor_cpu'], 1)}x real time, CPU)",
                     f"{f(m['batch-position']['runtime'], 1)} ({m['batch-position']['iterations']} it.)", f"{f(m['batch-conic']['runtime'], 1)} ({m['batch-conic']['iterations']} it.)"])
    out += ["", "Runtime, wall seconds (the batch iterations in brackets; the conic-factor batch includes its position warm start):", ""]
    out += table(["flight", "flight s", "UKF", "fixed-lag", "batch, position", "batch, conic"], rows)
    for r in s["results"]:
        for key, title in (("outliers_5pct", "whole flight, position factor"), ("outliers_5pct_conic_60s", "conic factor, first 60 s")):
            if key in r:
                o = r[key]
                out += ["", f"5 % outlier conics, {r['scenario']}, {title}: " + "; ".join(f"{k} {' '.join(short(v) for v in o[k])}" for k in ("clean", "huber", "cauchy", "none")) + " (RMSE E N U, m; `none` = no robust kernel)."]
    return out


ORDER_LABELS = {"batch-position <= fixed-lag": "batch - fixed-lag", "fixed-lag <= ukf": "fixed-lag - UKF", "batch-position <= ukf": "batch - UKF"}


def _ordering_cell(o: dict, i: int) -> str:
    m, se = 1000 * o["mean"][i], 1000 * o["standard_error"][i]
    text = f"{m:+.1f} +- {se:.1f}"
    return (f"**{text}**" if abs(m) > 2 * se else text) + f" ({o['holds'][i]}/{o['cases']})"


def seeds() -> list[str]:
    s = load("smoothing_seeds.json")
    out = section("Filter against smoothers over seeds (whole flights)", "fgloc campaign benchmarks/campaigns/estimators.yaml --out runs/whole "
                  "with the spec's `duration` removed", {"smoothing_seeds.json": s["provenance"]},
                  " (this JSON was written by the serial script `benchmarks/seeds_smoothing.py` that the campaign replaced; its cases "
                  "are each scenario's own seed and seeds 11-13, 21-23)")
    seeds_ = sorted({c["seed"] for c in s["cases"]})
    out += [f"{len(s['cases'])} cases ({', '.join(sorted({c['scenario'] for c in s['cases']}))} x seeds {', '.join(map(str, seeds_))}, each scenario's "
            "own seed included); mean RMSE in mm; paired difference mean +- standard error (bold beyond two standard errors) and the cases "
            "where the ordering holds.", ""]
    a = s["summary"]["all"]
    labels = {"ukf": "UKF", "fixed-lag": "fixed-lag 2 s", "batch-position": "batch (position)"}
    rows = [[labels.get(m, m)] + [f"{1000 * v:.1f}" for v in a["mean_rmse"][m]] for m in a["mean_rmse"]]
    rows += [[ORDER_LABELS.get(k, k)] + [_ordering_cell(o, i) for i in range(AXES)] for k, o in a["orderings"].items()]
    out += table(["", "East", "North", "Up"], rows)
    return out


def lag_study() -> list[str]:
    base, lags = load("smoothing_seeds.json"), [load("smoothing_lag5.json"), load("smoothing_lag10.json")]
    out = section("Fixed-lag window (lag study)", "fgloc campaign benchmarks/campaigns/lag_study.yaml --out runs/lag_study",
                  {"smoothing_seeds.json (2 s)": base["provenance"], "smoothing_lag5.json": lags[0]["provenance"], "smoothing_lag10.json": lags[1]["provenance"]},
                  " (these JSONs were written by the serial script `benchmarks/seeds_smoothing.py --lag 5` and `--lag 10` that the campaign "
                  "replaced, on whole flights)")
    keys = {(c["scenario"], c["seed"]) for c in lags[0]["cases"]}
    two = [c for c in base["cases"] if (c["scenario"], c["seed"]) in keys]  # the 2 s lag on the same cases
    rows = []
    for lag, cases in [(2.0, two)] + [(d["lag"], d["cases"]) for d in lags]:
        cells = []
        for i in range(AXES):
            m, se = paired([c["methods"]["fixed-lag"]["rmse"][i] - c["methods"]["ukf"]["rmse"][i] for c in cases])
            cells.append(f"{1000 * m:+.1f} +- {1000 * se:.1f}")
        rows.append([f"{lag:g} s", str(len(cases))] + cells)
    out += [f"Fixed lag minus UKF, RMSE per axis (mm, mean +- standard error over the same {len(keys)} cases; the 2 s row is taken "
            "from the seed study's cases).", ""]
    out += table(["lag", "cases", "East", "North", "Up"], rows)
    out += ["", "The real-time factors of the 5 s and 10 s lags were not recorded in these JSONs (measured before the seed study kept them)."]
    return out


def fixed_lag_solvers() -> list[str]:
    if not (RESULTS / "fixed_lag.json").is_file():
        return []
    r = load("fixed_lag.json")
    out = section(f"Fixed-lag solvers ({r['scenario']}, {r['level']} level, {r['lag']:g} s lag)",
                  ".venv/bin/python benchmarks/bench_fixed_lag.py --durations 60,180", {"fixed_lag.json": r["provenance"]})
    rows = [[r_["solver"], f"{r_['duration']:.0f}", str(r_["keyframes"]), f(r_["cpu_seconds"], 1), f(r_["realtime_factor_cpu"], 1),
             trio(r_["rmse"], 2, 100.0), trio(r_["head_rmse"], 2, 100.0)] for r_ in r["runs"]]
    out += table(["solver", "flight (s)", "keyframes", "CPU (s)", "x real time (CPU)", "lagged RMSE E / N / U (cm)", "head RMSE E / N / U (cm)"], rows)
    out += ["", "CPU = user + sys of `run_smoother` (heading alignment, fixes, keyframes, graph, solver, outputs; not the simulation), "
            "on a 2-core machine shared with other jobs."]
    if "interleaved" in r:
        out += speed_details({"interleaved": r["interleaved"]}, f"Fixed lag ({r['interleaved']['solver']}, {r['interleaved']['duration']:g} s flight):")
    for p in r["profiles"]:
        shares = sorted(p["shares"].items(), key=lambda item: -item[1])
        out += ["", f"Where the time goes, {p['solver']} on {p['duration']:g} s (cProfile, {p['profiled_total_seconds']:.1f} s profiled; "
                "shares of run_smoother):", ""]
        out += table(["part", "share (%)", "seconds under cProfile"], [[name, f(100 * share, 1), f(p["seconds"][name], 2)] for name, share in shares])
    return out


def compare() -> list[str]:
    c = load("compare.json")
    out = []
    for scenario, entry in c.items():
        s = entry["summary"]
        out += section(f"Filter vs smoothers ({scenario}, seed {entry['seed']}, {entry['duration']:.0f} s, conic level)",
                       f".venv/bin/python benchmarks/bench_compare.py --scenario {scenario} --seed {entry['seed']}",
                       {f"compare.json[{scenario}]": entry["provenance"]}, " (the job `make demo` runs)")
        out += ["Bird position error over the whole flight (cm). RMSE/sqrt(CRB) is the ratio to the Cramer-Rao bound of the batch "
                f"graph linearized at the truth. Whole job (simulation included) {entry['total_wall_seconds']:.0f} s wall.", ""]
        runs = {r["name"]: r for r in s["runs"]}
        rows = []
        for name, e in s["evaluations"].items():
            r = runs[name]
            rt = entry["duration"] / r["runtime"]
            label = name + (" (2 s)" if name == "fixed-lag" else "")
            rows.append([label, trio(e["me"], 2, 100), trio(e["sd"], 2, 100), trio(e["rmse"], 2, 100), trio(e["efficiency"], 2),
                         f(100 * e["rmse_3d"], 2), f"{e['nees_mean']:.2f} [{e['nees_band'][0]:.2f}, {e['nees_band'][1]:.2f}]",
                         f"{r['runtime']:.1f} / {r['cpu_time']:.1f}", f(rt, 0 if rt >= 10 else 1)])
        out += table(["method", "ME E / N / U", "SD E / N / U", "RMSE E / N / U", "RMSE/sqrt(CRB) E / N / U", "3D RMSE", "NEES [95 % band]",
                      "runtime wall / CPU (s)", "x real time"], rows)
    return out


ELLIPSE_SETS = {"rendered_patches": "rendered marker patches 200x200", "synthetic_patches": "synthetic patches 200x200 (marker and empty; rope, tilt, blur)",
                "full_synthetic": "synthetic full 676x380", "rendered_full": "rendered full frames shrunk to 676x380",
                "rendered_roi_camera": "rendered crops with the camera model (undistorted output)",
                "real_photographs": "real photographs 1024x768 (calibration discs and rings, published truth)"}
ELLIPSE_DETECTORS = {"fgloc": "fgloc (marker preset)", "fgloc_upsample2": "fgloc marker, LSD on the 2x image", "fgloc_general": "fgloc general preset",
                     "fgloc_frame": "fgloc frame preset", "edge_drawing": "EdgeDrawing", "find_ellipses": "findEllipses"}


def ellipse() -> list[str]:
    e = load("ellipse.json")
    out = section("Ellipse detector", ".venv/bin/python benchmarks/bench_ellipse.py --stages --data DIR",
                  {"ellipse.json": e["provenance"]}, ", then `make peers ELSDC_DATA=DIR` for the OpenCV contrib rows (DIR: the real photographs with ground truth)")
    out += [f"A target ring must be >= {100 * e['min_visible']:.0f} % unoccluded, semi-minor axis >= {e['min_semi_minor']:g} px, >= "
            f"{100 * e['min_inside']:.0f} % inside the image; a match needs area IoU >= {e['overlap_threshold']:g}. CPU ms per image, one thread. "
            "Peers: OpenCV contrib's `ximgproc.EdgeDrawing` ellipses and `ximgproc.findEllipses` on the same images.", ""]
    rows = []
    for key, sets in e["sets"].items():
        for i, (det, s) in enumerate(sets.items()):
            rows.append([ELLIPSE_SETS.get(key, key) if i == 0 else "", ELLIPSE_DETECTORS.get(det, det), str(s["images"]), f(s["precision"], 3),
                         f(s["recall"], 3), f(s["f_measure"], 3), f(s["center_error_median"], 3), f(s["center_error_p90"], 3), f(s["cpu_median_ms"], 1)])
    out += table(["set", "detector", "images", "P", "R", "F", "median centre err (px)", "p90 (px)", "CPU ms/image"], rows)
    out += ["", "Presets (`DetectorConfig.preset`, `fgloc detect-ellipses --preset`): marker, the vision pipeline's default for regions of "
            "interest around the markers (fixed caps, LSD); general, any image (Canny chains, caps per megapixel, a 4-gray-level contrast floor); frame, general for whole coarse "
            "flight frames (weak curved edges dropped as ground texture, the marker's 12-level floor). On the real photographs every truth ellipse is a target and the "
            "truth's centres are shifted by -0.5 px to pixel centres, as their README says."]
    rp = e.get("ring_pairing")
    if rp:
        out += ["", f"Ring pairing on the {rp['images']} real ring photographs: truth rings (concentric outer and inner truth ellipses) found as one "
                "detected outer/inner pair, and the pairs' centre agreement (outer to inner centre of each detected pair):", ""]
        rows = [[ELLIPSE_DETECTORS.get(det, det), f"{r['found_as_pairs']} / {r['truth_rings']}", f"{100 * r['share']:.1f} %", str(r["pairs_detected"]),
                 f(r["center_agreement_median"], 3), f(r["center_agreement_p90"], 3), f(r["pair_center_error_median"], 3)]
                for det, r in rp.items() if isinstance(r, dict)]
        out += table(["detector", "rings found as pairs", "share", "pairs detected", "outer-inner centre median (px)", "p90 (px)",
                      "pair centre vs truth median (px)"], rows)
    stages = e.get("stages_cpu_ms")
    if stages:
        names = list(next(iter(stages.values())))
        busy = e.get("load_average")
        shared = (f"; load average {busy['start'][0]:.1f} at the start and {busy['end'][0]:.1f} at the end on {busy['cores']} cores" if busy else "")
        out += ["", f"CPU ms per image by stage (mean over images of each one's fastest of 3 runs; the machine was shared{shared}, so these are upper bounds):", ""]
        out += table(["set / preset"] + names, [[key] + [f(v, 1) for v in profile.values()] for key, profile in stages.items()])
    return out


def ellipse_interleaved() -> list[str]:
    e = load("ellipse_interleaved.json")
    out = section("Ellipse detector: old against new code in the same minutes",
                  f".venv/bin/python benchmarks/ellipse_interleaved.py --data DIR --old {e['old_commit']} --rounds {e['rounds']}",
                  {"ellipse_interleaved.json": e["provenance"]})
    loads = e["load_average_at_each_run"]
    out += [f"The tree at {e['old_commit']} and this one, run in turns ({e['rounds']} rounds, the order alternating; load average "
            f"{min(loads):.1f}-{max(loads):.1f} on {e['cores']} cores, so every time is an upper bound and only the ratios are fair). "
            "CPU ms per image: the median over images of single runs after a warm-up (numba's compilation excluded), per round; "
            "stage totals: the mean over images of each one's fastest of 3. Identical: images whose detections (conics) are the same "
            "to the bit in both trees.", ""]
    rows = []
    for name, s in e["sets"].items():
        rows.append([ELLIPSE_SETS.get(name, name), s["preset"], str(s["images"]), " / ".join(f(v, 1) for v in s["old"]["cpu_median_ms"]),
                     " / ".join(f(v, 1) for v in s["new"]["cpu_median_ms"]), f(s["ratio_cpu_median"], 2),
                     f"{f(s['old']['stages_cpu_ms']['total'], 1)} -> {f(s['new']['stages_cpu_ms']['total'], 1)}",
                     f"{f(mean(s['old']['minor_faults_per_image']), 0)} -> {f(mean(s['new']['minor_faults_per_image']), 0)}",
                     f"{s['identical_images']} / {s['images']}", f"{f(s['score']['old']['f_measure'], 3)} / {f(s['score']['new']['f_measure'], 3)}"])
    out += table(["set", "preset", "images", "old CPU ms (rounds)", "new CPU ms (rounds)", "new / old", "stage total old -> new (ms)",
                  "minor page faults per image", "identical", "F old / new"], rows)
    for name, s in e["sets"].items():
        if s["preset"] != "general":
            continue
        stages = [k for k in s["new"]["stages_cpu_ms"]]
        out += ["", f"By stage, {ELLIPSE_SETS.get(name, name)}, {s['preset']} preset (CPU ms per image):", ""]
        out += table(["tree"] + stages, [[tree] + [f(s[tree]["stages_cpu_ms"][k], 1) for k in stages] for tree in ("old", "new")])
    return out


def ellipse_robustness() -> list[str]:
    e = load("ellipse_robustness.json")
    out = section("Ellipse detector on degraded photographs (general preset, untuned)", ".venv/bin/python benchmarks/ellipse_robustness.py --data DIR",
                  {"ellipse_robustness.json": e["provenance"]})
    busy = e["load_average"]
    out += [f"The {e['rows'][0]['images']} real photographs, each degraded one way at a time (Gaussian blur sigma, additive Gaussian noise, "
            "contrast scaled about the mean gray, JPEG quality, halved with the truth mapped), detected with the general preset as it is. "
            f"Scored as above (IoU >= 0.8, every truth ellipse a target). CPU ms: median per image, load average {busy['start'][0]:.1f} "
            f"at the start on {busy['cores']} cores.", ""]
    rows = [[r["degradation"], f(r["all"]["precision"], 3), f(r["all"]["recall"], 3), f(r["all"]["f_measure"], 3), f(r["circle"]["f_measure"], 3),
             f(r["ring"]["f_measure"], 3), f(r["all"]["center_error_median"], 3), f(r["cpu_median_ms"], 1)] for r in e["rows"]]
    out += table(["photographs", "P", "R", "F", "F discs", "F rings", "median centre err (px)", "CPU ms/image"], rows)
    return out


def tracking() -> list[str]:
    t, v = load("tracking.json"), load("vision_pipeline.json")
    out = section("Trackers and the video pipeline", ".venv/bin/python benchmarks/bench_tracking.py --e2e",
                  {"tracking.json": t["provenance"], "vision_pipeline.json": v["provenance"]}, " (the OpenCV contrib rows: `make peers`)")
    flights = list(t["ours"])
    seg = t["segment"]
    out += [f"Trackers initialised once on the truth box at {seg['start']:g} s of each flight and never re-detected, {seg['seconds']:g} s "
            f"rendered segments (frames downscaled {seg['downscale']:g}x): first failure time (s) and FPS of the update alone (mean over flights).", ""]
    any_ = next(iter(t["ours"].values()))
    rows = [["segment length"] + [f(t["ours"][fl][next(iter(any_))]["sequence_time"], 1) for fl in flights] + [""]]
    for group, prefix in (("ours", "fgloc "), ("peers", "cv2 ")):
        table_ = t.get(group) or {}
        names = list(dict.fromkeys(n for fl in flights for n in table_.get(fl, {})))
        for n in names:
            rows.append([prefix + n.upper()] + [f(table_[fl][n]["failure_time"], 1) for fl in flights] + [f(mean([table_[fl][n]["fps"] for fl in flights]), 0)])
    out += table(["tracker"] + flights + ["FPS"], rows)
    out += ["", "The cv2 MOSSE (legacy) tracker reports itself lost at once, so its FPS measures no tracking work.", ""]
    out += ["Whole pipeline on the 2704x1520 video (decode + proposals/tracking + ROI ellipse detection), success rates against the "
            "renderer's truth conics (VP: marker found, VP+ED: its ellipses too):", ""]
    rows = []
    for fl, r in v["flights"].items():
        st = r["ms_per_frame_by_stage"]
        fps = f(r["fps_median"], 0) + (f" (median of {', '.join(f(x, 0) for x in r['fps_all'])})" if len(r["fps_all"]) > 1 else "")
        d = r["detection_only"]
        rows.append([fl, f"{100 * r['vp']:.1f} %", f"{100 * r['vped']:.1f} %", str(r["wrong_conics"]), fps, f"{st['decode']:.1f} / {st['track']:.1f} / {st['detect']:.1f}",
                     f"{100 * d['vped']:.1f} % at {f(d['fps_median'], 0)} frames/s"])
    out += table(["flight", "VP", "VP+ED", "wrong conics", "frames/s", "ms/frame decode / track / detect", "detection only (no tracking): VP+ED"], rows)
    e2e = v.get("end_to_end_flight2")
    if e2e:
        out += ["", "End to end on flight2: mean absolute error E / N / U (m) from conic-level measurements and from video through the vision "
                "pipeline, and their ratio (video / conic level):", ""]
        rows = [[est.upper() if est == "ukf" else est, trio(e2e["conics"][est]["me"], 3), trio(e2e["video"][est]["me"], 3), trio(e2e["ratio_me"][est], 2)]
                for est in e2e["ratio_me"]]
        out += table(["estimator", "conic-level", "video -> vision", "ratio"], rows)
    return out


SUMMARY_BEGIN, SUMMARY_END = "<!-- summary: generated by benchmarks/make_results.py -->", "<!-- end of summary -->"
SUMMARY_LABELS = {"ukf": "UKF on Lie groups", "fixed-lag": "fixed-lag smoother (2 s)", "batch": "batch smoother"}


def vision_speed() -> list[str]:
    v = load("vision.json")
    fl = v["flight"]
    out = section("Vision speed and memory against the video's length", ".venv/bin/python benchmarks/bench_vision.py", {"vision.json": v["provenance"]})
    out += [f"`fgloc vision`'s work (run_vision and write_conics) on the first 20 s to {fl['seconds']:.0f} s of a rendered {fl['scenario']} video "
            f"({fl['resolution'][0]}x{fl['resolution'][1]} at {fl['fps']:g} frames/s, {fl['video_mb'] / max(fl['seconds'], 1e-9) * 60:.0f} MB per minute), "
            "each length in a process of its own. CPU = user + sys of the run (all threads); cores used = CPU / wall; the 2-core bound is "
            "frames / max(CPU of the processing thread, CPU of all other threads): the pace of a machine without other jobs, a bound from "
            "CPU times, not a measured wall time. The machine was shared (load average before each run in the table): wall frames/s "
            "there are a lower bound of an idle machine's.", ""]
    rows = [[f(r["seconds"], 0), str(r["frames"]), f(r["wall_fps"], 1), f(r["cpu_fps"], 1), f(r["idle_two_core_fps_bound"], 1), f(r["cores_used"], 2),
             f(r["peak_rss_mb"], 0), f(r["rss_before_mb"], 0), f(r["load_average_before"][0], 1)] for r in v["runs"]]
    out += table(["video s", "frames", "wall frames/s", "CPU frames/s", "2-core bound frames/s", "cores used", "peak RSS MB", "RSS before the frames MB", "load"], rows)
    if "peak_rss_growth_mb_per_minute" in v:
        out += ["", f"Peak memory grows by {f(v['peak_rss_growth_mb_per_minute'], 1)} MB per minute of video (least squares over the lengths)."]
    last = v["runs"][-1]
    stages = list(last["ms_per_frame_cpu"])
    out += ["", "CPU ms per frame by stage (each the CPU time of the thread that ran it; decode is the reader thread's share, FFmpeg's decoding "
            "threads are in the total only):", ""]
    lines = []
    ref = v.get("reference")
    if ref:
        lines.append([f"whole-frame conversion, {f(ref['whole']['seconds'], 0)} s"] + [f(ref["whole"]["ms_per_frame_cpu"].get(k, 0.0), 2) for k in stages]
                     + [f(1e3 * ref["whole"]["run_cpu_s"] / ref["whole"]["frames"], 1)])
        lines.append([f"grey where read, {f(ref['lazy']['seconds'], 0)} s"] + [f(ref["lazy"]["ms_per_frame_cpu"].get(k, 0.0), 2) for k in stages]
                     + [f(1e3 * ref["lazy"]["run_cpu_s"] / ref["lazy"]["frames"], 1)])
    for r in v["runs"]:
        lines.append([f"grey where read, {f(r['seconds'], 0)} s"] + [f(r["ms_per_frame_cpu"].get(k, 0.0), 2) for k in stages] + [f(1e3 * r["run_cpu_s"] / r["frames"], 1)])
    out += table(["run"] + stages + ["total (all threads)"], lines)
    d = v.get("decode_only")
    if d:
        out += ["", f"Decoding alone (reader thread and FFmpeg, no processing), {f(d['seconds'], 0)} s: {f(d['cpu_fps'], 1)} frames per CPU second, "
                f"{f(d['wall_fps'], 1)} frames/s of wall time at load {f(d['load_average_before'][0], 1)}."]
    if ref:
        same = "the same rows" if ref["same_rows"] else "DIFFERENT rows"
        out += ["", f"Grey conversion only where read against whole frames, first {f(ref['whole']['seconds'], 0)} s: {same} ({ref['conics']} conics), "
                f"largest coefficient difference {ref['max_coefficient_difference']:.1e}, score difference {ref['max_score_difference']:.1e}; "
                f"CPU whole / where read {f(ref['cpu_ratio_whole_over_lazy'], 2)}."]
    prof = v.get("profile")
    if prof:
        out += ["", f"Processing thread, cProfile on CPU time, first {f(prof['seconds'], 0)} s, the functions with the most own time:", ""]
        out += table(["function", "calls", "own ms per frame"], [[f"`{e['function']}`", str(e["calls"]), f(e["per_frame_ms"], 2)] for e in prof["top"][:12]])
    return out


def readme_summary() -> str:
    """The README's one summary table: the flight2 comparison of docs/results.md, fewer columns."""
    entry = load("compare.json")["flight2"]
    s = entry["summary"]
    runs = {r["name"]: r for r in s["runs"]}
    lines = [f"Simulated flight2 (seed {entry['seed']}, {entry['duration']:.0f} s, conic level), bird position error over the whole flight; "
             "the figures are those of [docs/results.md](docs/results.md) (\"Filter vs smoothers\", from `benchmarks/results/compare.json`, "
             f"measured at commit `{entry['provenance']['commit']}`; rerun with "
             f"`.venv/bin/python benchmarks/bench_compare.py --scenario flight2 --seed {entry['seed']}`):", ""]
    rows = []
    for name, e in s["evaluations"].items():
        rt = entry["duration"] / runs[name]["runtime"]
        rows.append([SUMMARY_LABELS.get(name, name), trio(e["rmse"], 2, 100), trio(e["efficiency"], 2), f(100 * e["rmse_3d"], 2),
                     f(runs[name]["runtime"], 1), f(rt, 0 if rt >= 10 else 1)])
    lines += table(["method", "RMSE E / N / U (cm)", "RMSE / sqrt(Cramer-Rao bound) E / N / U", "3D RMSE (cm)", "runtime wall (s)", "x real time"], rows)
    return "\n".join([SUMMARY_BEGIN] + lines + [SUMMARY_END])


def with_summary(readme: str) -> str:
    """``readme`` with its summary block (between the markers) regenerated."""
    start, end = readme.index(SUMMARY_BEGIN), readme.index(SUMMARY_END) + len(SUMMARY_END)
    return readme[:start] + readme_summary() + readme[end:]


def faults() -> list[str]:
    if not (RESULTS / "faults.json").is_file():
        return []
    r = load("faults.json")
    flight = r["flight"]
    out = section("Hostile input", ".venv/bin/python benchmarks/faults.py", {"faults.json": r["provenance"]})
    out += [f"Each fault of `evaluation/faults.py` applied to a copy of {flight['scenario']} seed {flight['seed']} "
            f"({flight['duration']:g} s, conic level) and run through the CLI as a user would (a subprocess); the output-safety "
            "cases (`--out` equal to or above the input, a file, read-only; `kill -9` of `fgloc smooth`) on the same flight. "
            "Expected: *survive* = exit 0 and 3D RMSE at most 2x the clean run's; *refuse* = a typed error (exit 2, no traceback) "
            "naming its cause; *suspect* = the estimate written but marked failed (exit 3) or written with a warning naming the "
            "cause. Ratio: 3D RMSE over the same method's clean run.", ""]
    s = r["summary"]
    out += [f"{s['cases']} runs: {s['tracebacks']} tracebacks, {s['inputs_changed']} with an input changed, "
            f"{s['failed']} not as expected.", ""]
    rows = []
    for row in r["rows"]:
        ratio = "–" if row.get("ratio") is None else f"{row['ratio']:.2f}"
        # The message names the file where the benchmark ran (a temporary folder): show it relative.
        message = re.sub(r"(?<![\w.])" + re.escape(tempfile.gettempdir()) + r"/[^/\s]+/", "", row.get("message") or "").replace("|", "/")
        rows.append([row["case"], row["class"], row["expect"], row["method"], str(row["exit"]), "yes" if row["traceback"] else "no",
                     "yes" if row["intact"] else "**no**", ratio, "yes" if row.get("ok", True) else "**no**",
                     message[:110] + ("..." if len(message) > 110 else "")])
    out += table(["case", "class", "expected", "method", "exit", "traceback", "inputs intact", "RMSE / clean", "as expected", "message"], rows)
    return out


def _campaign_section(name: str, title: str) -> list[str]:
    """A campaign's statistics (benchmarks/campaign_study.py on benchmarks/campaigns/<name>.yaml)."""
    file = f"campaign_{name}.json"
    if not (RESULTS / file).is_file():
        return []
    r = load(file)
    spec = r["spec"]
    durations = ", ".join("whole flight" if d is None else f"{d:g} s" for d in spec["durations"])
    out = section(title, f".venv/bin/python benchmarks/campaign_study.py benchmarks/campaigns/{name}.yaml "
                  f"--campaign runs/{name} --workers 2", {file: r["provenance"]})
    out += [f"`fgloc campaign` over {', '.join(spec['scenarios'])} x seeds {spec['seeds'][0]}-{spec['seeds'][-1]} ({len(spec['seeds'])} per "
            f"scenario), {durations}, conic level: {r['runs']} runs, {r['failed']} failed. Mean RMSE in mm +- its standard error over "
            "the flights; paired difference of the later method minus the earlier on the same flights, mean +- standard error (bold "
            "beyond two standard errors), and the flights on which it is <= 0.", ""]
    rows = []
    for m in r["means"]:
        if m["scenario"] == "all":
            rows.append([m["method"]] + [f"{1000 * m[f'rmse_{a}']:.1f} +- {1000 * m[f'se_{a}']:.1f}" for a in ("east", "north", "up")]
                        + [f(m["nees"], 2), f(m["cpu_s"], 1)])
    for p in r["paired"]:
        if p["scenario"] == "all":
            rows.append([f"{p['later']} - {p['earlier']}"] + [_ordering_cell(p, i) for i in range(AXES)] + ["", ""])
    out += table(["", "East", "North", "Up", "NEES", "CPU s per run"], rows)
    if r["efficiency"]:
        out += ["", "RMSE / sqrt(CRB) per flight, averaged over the seeds (+- standard error):", ""]
        out += table(["scenario", "method", "East", "North", "Up"],
                     [[e["scenario"], e["method"]] + [f"{e[f'ratio_{a}']:.2f} +- {e[f'se_{a}']:.2f}" for a in ("east", "north", "up")]
                      for e in r["efficiency"]])
    if r["z"]:
        out += ["", "Final parameter z-scores (error / reported sigma; RMS 1 and 95 % within 2 for an honest sigma):", ""]
        out += table(["method", "parameter", "n", "mean z", "RMS z", "share within 2"],
                     [[z["method"], z["parameter"], str(z["n"]), f"{z['mean_z']:+.2f}", f"{z['rms_z']:.2f}", f"{z['within_2']:.2f}"] for z in r["z"]])
    checks = r["checks"]
    out += ["", "Checks: " + "; ".join(f"{k.replace('_', ' ')}: {v}" for k, v in checks.items()) + "."]
    return out


def campaign_study() -> list[str]:
    return _campaign_section("estimators", "Estimators in expectation (campaign)")


def campaign_efficiency() -> list[str]:
    return _campaign_section("efficiency", "The batch against its bound (campaign)")


def campaign_machinery() -> list[str]:
    if not (RESULTS / "campaign.json").is_file():
        return []
    r = load("campaign.json")
    one, two, killed, resumed = r["one_worker"], r["two_workers"], r["worker_killed"], r["resumed"]
    out = section("Campaign machinery (Dask)", f".venv/bin/python benchmarks/bench_campaign.py --seeds {r['spec']['seeds']['count']} --duration {r['spec']['duration']:g}",
                  {"campaign.json": r["provenance"]})
    out += [f"A {r['runs']}-run campaign ({r['spec']['scenarios'][0]}, {r['spec']['duration']:g} s flights, seeds 1-{r['spec']['seeds']['count']}, "
            f"{', '.join(r['spec']['methods'])} and the bound) on a LocalCluster of worker processes; the load average before each step "
            "says how busy the shared machine was.", ""]
    rows = [["1 worker", f(one["wall_s"], 1), f(one["cpu_s_of_runs"], 1), f(one["load_before"], 1), "–", "reference"],
            ["2 workers", f(two["wall_s"], 1), f(two["cpu_s_of_runs"], 1), f(two["load_before"], 1), "–",
             "yes" if r["two_workers_same_table"] else "**no**"],
            ["2 workers, one killed", f(killed["wall_s"], 1), f(killed["cpu_s_of_runs"], 1), f(killed["load_before"], 1),
             f"yes, after {killed['killed_worker']['rows_before']} rows" if killed["killed_worker"] else "no (finished first)",
             "yes" if r["worker_killed_same_table"] else "**no**"],
            [f"client killed at {resumed['rows_at_kill']} rows, resumed", f(resumed["resume_wall_s"], 1), "–", "–", "–",
             "yes" if r["resumed_same_table"] else "**no**"]]
    out += table(["run", "wall s", "CPU s of the runs", "load before", "worker killed", "same table"], rows)
    out += ["", f"Speed-up with 2 workers: {r['speedup']:.2f} (wall time of 1 worker over 2, no worker killed)."]
    return out
def clock_alignment() -> list[str]:
    if not (RESULTS / "sync.json").is_file():
        return []
    r = load("sync.json")
    s = r["summary"]
    out = section("Clock alignment", f".venv/bin/python benchmarks/bench_sync.py --scenario {r['scenario']} --duration {r['duration_s']:g}",
                  {"sync.json": r["provenance"]})
    low, high = r["offset_range_s"]
    out += [f"`fgloc sync` (`fgloc.estimation.sync`) on simulated {r['scenario']} flights of {r['duration_s']:g} s (conic level) whose camera "
            f"clock is off by {low:g}-{high:g} s (random sign), unknown to fgloc; search window +-{r['options']['max_offset']:g} s, lag "
            f"{r['options']['lag']:g} s. z: error over the reported standard error.", ""]
    rows = [[str(x["seed"]), f(x["true_offset_s"], 4), f(x["offset_s"], 4), f(1e3 * x["error_s"], 2), f(1e3 * x["std_s"], 2), f(x["z"], 2),
             f(x["contrast"], 3), "yes" if x["within_frame"] else "**no**", "yes" if x["confident"] else "no", f(x["wall_s"], 1)] for x in r["rows"]]
    out += table(["seed", "true offset (s)", "found (s)", "error (ms)", "std (ms)", "z", "contrast", "within a frame", "confident", "wall (s)"], rows)
    out += ["", f"Within one frame period ({1e3 * r['rows'][0]['frame_period_s']:.1f} ms) in {s['within_frame']} of {s['seeds']} seeds; largest "
            f"|error| {1e3 * s['max_abs_error_s']:.2f} ms; RMS z {s['rms_z']:.2f} (1 if the standard error were exact), |z| < 2 in "
            f"{100 * s['share_abs_z_below_2']:.0f} % of the seeds."]
    return out


def calibration() -> list[str]:
    if not (RESULTS / "calibration.json").is_file():
        return []
    r = load("calibration.json")
    boards = r.get("boards", [r.get("board")])
    out = section("Camera calibration", f".venv/bin/python benchmarks/bench_calibration.py --width {r['width']} --height {r['height']} --views {r['views']}"
                  f" --boards {','.join(b.split(':')[0] for b in boards)}", {"calibration.json": r["provenance"]})
    out += [f"`vision.calibration` on boards rendered by `fgloc.sim.boards` with known intrinsics ({r['width']}x{r['height']} px; "
            f"pinhole: 90 deg, k1 = -0.25; fisheye: 118 deg equidistant): {', '.join(f'`{b}`' for b in boards)} (chessboard corners and "
            "circle-grid blobs by OpenCV, ring grids by fgloc's own ellipse detector), "
            f"{r['views']} views spread over the image plus one taken after a "
            f"15 % zoom change (the outlier), Gaussian blur {r['blur_px']:g} px, noise {r['noise_grey']:g} grey levels. Intrinsics error: the "
            "largest of fx, fy, cx, cy against the truth, in % of the focal length; projection: the largest distance between the true and "
            "the calibrated camera's image of the same ray over the central 80 % of the image.", ""]
    rows = [[x.get("board", r.get("board", "")).split(":")[0], x["model"], str(x["seed"]), f"{x['views_found']} / {x['views_rendered']}", str(x["views_kept"]),
             "yes" if x["outlier_rejected"] else "**no**", f(x["rms_px"], 3), f(x["max_error_percent_of_f"], 3),
             f(x["projection_error_central80_px"], 3), f(x["fit_wall_s"], 1)] for x in r["rows"]]
    out += table(["board", "model", "seed", "boards found", "views kept", "outlier rejected", "RMS (px)", "max intrinsics error (% of f)",
                  "projection error (px)", "fit wall (s)"], rows)
    return out


def fisheye() -> list[str]:
    if not (RESULTS / "fisheye.json").is_file():
        return []
    r = load("fisheye.json")
    seeds = sorted({x["seed"] for x in r["estimation"]})
    duration = r["estimation"][0]["duration_s"]
    out = section("Fisheye", f".venv/bin/python benchmarks/bench_fisheye.py --seeds {seeds[0]}-{seeds[-1]} --duration {duration:g}",
                  {"fisheye.json": r["provenance"]})
    out += ["A flight2 ring (26.84 cm) 7 m along rays off the camera axis, its plane tilted 20 deg from the ray, 720 exact edge points "
            "in the raw image. *Raw fit*: the largest and RMS Sampson distance of those points from an ellipse fitted to them in the raw "
            "image; *undistorted fit*: the same after undistorting the points (what vision and the simulator do); *fix error*: the "
            "circle-pose centre of the undistorted fit against the true centre. Fisheye: equidistant, k = "
            f"{', '.join(f'{k:g}' for k in r['fisheye_distortion'])}, the pinhole's focal length; pinhole: the flight format's "
            "mild barrel (k1 = -0.045).", ""]
    rows = [[lens, f(x["angle_deg"], 0), f"{x['raw_size_px'][0]:.0f} x {x['raw_size_px'][1]:.0f}", f(x["raw_fit_max_px"], 4),
             f(x["raw_fit_rms_px"], 4), f"{x['undistorted_fit_max_px']:.1e}", f"{x['fix_error_m']:.1e}"]
            for lens, xs in r["conics"].items() for x in xs]
    out += table(["lens", "off axis (deg)", "raw image (px)", "raw fit max (px)", "raw fit RMS (px)", "undistorted fit max (px)", "fix error (m)"], rows)
    out += ["", f"flight2, {duration:g} s, the same flight (seed: dynamics and sensors) through the pinhole camera and through the fisheye "
            f"with the same K, the camera at nadir and turned {r['camera_tilt_deg']:g} deg (the bird seen off axis: median angle of the "
            "conics' centres). Batch smoother and UKF RMSE E / N / U (m), the batch's RMSE over its RMS sigma, CPU time (s, user+sys, "
            "loaded machine). Fixes: conic normals with the rings' edge bias calibrated, against the fixes of the exact conics: RMS "
            "error along the camera frame's x / y / z (mm; z is the range) and mean NEES (3 if honest), with the lens's edge-noise stretch "
            "(`edge_noise_scale`) and as it would be without it (same calibrated edge noise); the median stretch.", ""]
    rows = [[x["lens"], x["camera"], str(x["seed"]), f(x["off_axis_deg"], 1), trio(x["batch_rmse_m"], 4),
             trio([e / s_ for e, s_ in zip(x["batch_rmse_m"], x["batch_sigma_m"])], 2), trio(x["ukf_rmse_m"], 4),
             trio(x["fix_rms_m"], 1, 1e3), f(x["fix_nees"], 2), f(x["fix_nees_without_stretch"], 2), f(x["stretch_median"], 3),
             f(x["batch_cpu_s"], 1), f(x["ukf_cpu_s"], 1)] for x in r["estimation"]]
    rows += [[f"**{lens}**", "**RMS over seeds**", "", "", trio(v["batch_rmse_m"], 4), "", trio(v["ukf_rmse_m"], 4), trio(v["fix_rms_m"], 1, 1e3),
              f(v["fix_nees"], 2), f(v["fix_nees_without_stretch"], 2), "", "", ""] for lens, v in r["summary"].items()]
    out += table(["lens", "camera", "seed", "off axis (deg)", "batch RMSE (m)", "batch RMSE / sigma", "UKF RMSE (m)", "fix RMS x / y / z (mm)",
                  "fix NEES", "fix NEES without stretch", "stretch", "batch CPU (s)", "UKF CPU (s)"], rows)
    return out


def export() -> list[str]:
    if not (RESULTS / "export.json").is_file():
        return []
    r = load("export.json")
    flight = r["flight"]
    out = section("Positions at the magnetometer's times (`fgloc export --at`)", ".venv/bin/python benchmarks/bench_export.py", {"export.json": r["provenance"]})
    out += [f"{flight['scenario']} seed {flight['seed']}, {flight['duration_s']:g} s, conic level. Speed: `samples_at` (motion interpolation, "
            "variance interpolation, flags; the 1 kHz run with a 10 cm lever arm) best of "
            f"{r['repeats']}; CSV: the text of the 1 kHz samples; command: the whole `fgloc export --at` as a subprocess (start-up, reading, "
            "the flight for the outage flags, writing). z RMS: the position error over the one-sigma per axis against the truth at its "
            "own 200 Hz times (never an estimator's sample), between the estimator's rows and at them.", ""]
    rows = []
    for row in r["rows"]:
        rows.append([row["method"], f"{row['estimate_rows']} ({row['estimate_rate_hz']:.0f} Hz)", f"{row['khz_samples_per_s'] / 1e6:.2f}",
                     f"{row['million_samples_per_s'] / 1e6:.2f}", f"{row['csv_rows_per_s'] / 1e3:.0f}", f"{row['command_seconds']:.1f}",
                     trio(row["z_rms_between_rows"], 2), trio(row["z_rms_at_rows"], 2),
                     trio(row["rmse_motion_m"], 2, 100), trio(row["rmse_linear_m"], 2, 100)])
    out += table(["estimate", "rows", "1 kHz (M samples/s)", "1 M times (M samples/s)", "CSV (k rows/s)", "command (s)",
                  "z RMS between rows E/N/U", "z RMS at rows E/N/U", "RMSE motion interp. (cm)", "RMSE linear interp. (cm)"], rows)
    t = r["truth_thinned_10hz_max_error_m"]
    out += ["", f"The truth thinned to 10 Hz and resampled at 200 Hz: largest position error {1e3 * t['motion']:.4f} mm with the motion "
            f"interpolation, {1e3 * t['linear']:.3f} mm with linear interpolation."]
    return out


def report_health() -> list[str]:
    if not (RESULTS / "report.json").is_file():
        return []
    r = load("report.json")
    flight, browser = r["flight"], r["browser"]
    out = section("The report without a truth, in a browser", ".venv/bin/python benchmarks/bench_report.py", {"report.json": r["provenance"]})
    out += [f"{flight['scenario']} seed {flight['seed']}, {flight['duration_s']:g} s, truth.csv removed. Report {r['html_bytes'] / 1e6:.1f} MB "
            f"(plotly.js inline), compare {r['compare_seconds']:.0f} s. {browser['chromium']} headless, offline: drawn "
            f"{browser['load_to_drawn_s']:.1f} s after navigation, {len(browser['console_errors']) + len(browser['exceptions'])} console errors, "
            f"{len(browser['requests'])} network requests, images {browser['images_rendered']}/{browser['images']}, interactive plots "
            f"{browser['plots_rendered']}/{browser['plots']}. Screenshots of each section: `benchmarks/results/report_screenshots/`.", ""]
    header = r["innovation_header"]
    out += ["Innovation section, nominal run:", ""] + table(header, r["innovations"])
    m = r["miscalibration"]
    out += ["", f"The same flight with every fix sigma x0.3 (edge noise {m['edge_noise_px']:.3f} px and edge bias {m['edge_bias_px']:.3f} px, "
            f"0.3 x the calibrated {m['calibrated_edge_noise_px']:.3f} and {m['calibrated_edge_bias_px']:.3f}), UKF:", ""]
    out += table(header, r["miscalibrated_innovations"])
    return out


def overlay() -> list[str]:
    if not (RESULTS / "overlay.json").is_file():
        return []
    r = load("overlay.json")
    flight = r["flight"]
    out = section("Vision overlay (`fgloc vision --overlay`)", ".venv/bin/python benchmarks/bench_overlay.py", {"overlay.json": r["provenance"]})
    out += [f"{flight['scenario']} seed {flight['seed']}, {flight['duration_s']:g} s rendered ({flight['frames']} frames), every {r['every']}th frame drawn: "
            f"{r['overlay_frames']} overlay frames, video {r['video_bytes'] / 1e6:.2f} MB, contact sheet {r['sheet_bytes'] / 1e6:.2f} MB "
            f"(`benchmarks/results/overlay_contact_sheet.jpg`). Drawing and encoding took {r['overlay_drawing_s']:.1f} s; the vision command "
            f"took {r['vision_s']:.1f} s without the overlay and {r['vision_with_overlay_s']:.1f} s with it (one run each on a shared machine)."]
    return out


def fix_consistency() -> list[str]:
    d = load("fix_consistency.json")
    runs = d["runs"]
    flights = sorted({f"{r['flight']} seed {r['seed']} ({r['duration_s']:g} s)" for r in runs})
    steps = d["provenance"].get("steps", {})
    files = {f"fix_consistency.json[{step}]": p for step, p in steps.items()} or {"fix_consistency.json": d["provenance"]}
    out = section("Fix consistency on rendered video", ".venv/bin/python benchmarks/fix_consistency.py --step STEP "
                  "[--reuse-conics] (flight2, seeds 8887 8888, 12 s; then --flights flight1 flight3 --seeds 8887, and --seeds 8887 --duration 30); "
                  "the gopro steps: nice -n 10 ... --flights F --seeds S --duration 30 --video gopro --step gopro-before|gopro-own, "
                  "one (flight, seed) per run; the curvature step: ... --flights F --seeds S --duration 30 --video gopro --step curvature "
                  "--no-edge-model; the fix-correlation step: ... --flights flight1 flight2 flight3 --seeds 8887 8888 --duration 30 "
                  "--video gopro --step fix-correlation --no-edge-model --reuse-conics --fix-correlation (fix-correlation-x10: --flights flight2 "
                  "flight3 ... --step fix-correlation-x10 ... --correlation-factor 10); the ninth session's steps, nine cases: ... --flights flight1 "
                  "flight2 flight3 --seeds 8887 8888 8889 --duration 30 --video gopro --no-edge-model --reuse-conics --step before-s9 "
                  "(then --step radius-scale --radius-scale, --step radius-constant --radius-scale --radius-scale-time 1e6 "
                  "--radius-scale-sigma 3e-3, and --step radius-scale-sigma-S --radius-scale --radius-scale-sigma S for S = 1e-3, 3e-4; "
                  "--step fix-check --radius-scale, --step fix-check-x4 --radius-scale --fix-correlation --correlation-factor 4)", files)
    notes = [f"{step}: {p['note']}" for step, p in steps.items() if p.get("note")]
    if notes:
        out += ["Notes on provenance: " + "; ".join(notes) + ".", ""]
    out += [f"Flights: {', '.join(flights)}. Per step (the state of the code), the conic simulator's conics (`conic`) and the "
            "vision stage's on the rendered video (`video`) of the same flights through the estimators' fix front end "
            "(`CALIBRATED_FIXES`). Fix NEES against the true marker centre in the true camera frame (3 dof: 3 is consistent), "
            "two-ring and one-ring fixes apart, pooled over fixes; ring check = median two-ring disagreement over its chi-square(3) "
            "median (no truth needed; 1 when the covariance holds); minor axis error = mean relative semi-minor axis error of the "
            "unoccluded conics against the renderer's truth; RMSE after the first 3 s; |z| <= 2 = share of the (flight, seed, "
            "parameter) cases (rope, dt, t_F at the end) within 2 sigma. Steps: `before` = the code of the fifth session; "
            "`edge offset` = the same video conics, fixes with the per-flight radial edge offset removed; `after` = rings "
            "rendered with 0.1 px chords, the vision keeping the better-supported edge of a rope-covered marker, and the edge offset. "
            "`gopro-before` = 30 s flights rendered with the GoPro camera realism (defocus, sensor noise under the sRGB curve, "
            "H.264 at 60 Mbit/s; docs/rendering.md), the vision and fixes of that commit (edge model); `gopro-own` = the same "
            "renders, the vision writing each conic's own covariance and the fixes using it (`video`), and the same conics "
            "through the edge model (`video_edge_model`). `curvature` = the same GoPro renders (and flight3 seed 8888, rendered "
            "this session) with the ring refinement's curvature correction (a blurred curved edge's derivative maximum lies "
            "s^2 / (2R) inside the ring; each edge point is moved out by it, s^2 from the ring's own edge profiles), "
            "`--no-edge-model`. `fix-correlation` = the curvature step's video conics (`--reuse-conics`), every fix's covariance "
            "inflated by its errors' integrated correlation 1 + 2 sum rho_k along and across the line of sight, estimated without "
            "truth from the flight's own series of the two rings' centre difference (`MeasurementOptions.error_correlation`); "
            "its fix NEES is then below 3 by design (each fix's covariance holds the shared error n times). `fix-correlation-x10` = "
            "the same with a stated factor of 10 on both axes (`--correlation-factor 10`, the size the truth's 1 s bins give: "
            "what a correct factor would do). `before-s9` = the ninth session's starting code on all nine (flight, seed) cases "
            "(the curvature step's video conics; seed 8889 rendered and run through the vision this session), `radius-scale` = the same "
            "with one apparent-radius scale per marker as a Gauss-Markov state in the UKF and the batch (`radius_scale_state`; "
            "section \"What the rings share\" below); `radius-constant` = the same state held constant for the flight (correlation "
            "time 1e6 s, sigma 0.3 %: a per-flight radius correction, what a calibration would fix); `radius-scale-sigma-1e-3` / "
            "`-3e-4` = the state with its sigma at 0.1 % / 0.03 % (`--radius-scale-sigma`; the measured slow sigmas of the 18 "
            "flight-markers span 0.03-0.11 %, median 0.062 %, rms 0.070 %): a sensitivity, not a choice of default. A mean fix NEES in [2.1, 4.5] "
            "is the issue's [0.7, 1.5] x 3 dof.", ""]
    rows = []
    for r in d["summary"]:
        cells = []
        for method in ("ukf", "batch"):
            rm = r.get(f"{method}_rmse_cm")
            cells += ["–" if rm is None else trio(rm, 1), "–" if rm is None else f"{100 * r[f'{method}_within_2sigma']:.0f} %"]
        ratio = " / ".join(f(r.get(f"{m}_rmse_ratio"), 2) for m in ("ukf", "batch")) if r["source"].startswith("video") else ""
        offsets = [x for x in r.get("edge_offset_px", []) if x is not None]
        rows.append([r["step"], f"{r['source']} ({r['cases']})", f"{f(r['two_ring_nees'], 2)} ({r['two_ring_n']})", f"{f(r['one_ring_nees'], 1)} ({r['one_ring_n']})",
                     f(r["ring_ratio"], 2), "–" if r["minor_rel_mean"] is None else f"{100 * r['minor_rel_mean']:+.2f} %",
                     ("–" if not offsets else f(offsets[0], 3) if f(min(offsets), 3) == f(max(offsets), 3) else f"{f(min(offsets), 3)} to {f(max(offsets), 3)}"),
                     *cells, ratio])
    out += table(["step", "source (cases)", "fix NEES two-ring (n)", "fix NEES one-ring (n)", "ring check", "minor axis error",
                  "edge offset (px)", "UKF RMSE E/N/U (cm)", "UKF \\|z\\| <= 2", "batch RMSE E/N/U (cm)", "batch \\|z\\| <= 2",
                  "RMSE video / conic (UKF / batch)"], rows)
    checks = [r for r in d["summary"] if "ukf_fix_difference_nis_ratio" in r]
    if checks:
        out += ["", "The UKF's truth-free checks (`fix-check` steps on; median NIS over its chi-square(3) median, mean over the "
                "cases; 0.5-2 reads consistent, evaluation.health): the fix NIS, whose innovation covariance H P H' + R is ~30x the "
                "fix's own covariance (R holds the UAV master-pose term, the same for both markers of a frame), reads ~0.1-0.2 "
                "whatever the fix covariance; the two markers' innovation difference in one frame (`fix_difference`, "
                "fgloc.estimation.ukf.fix_check) cancels the master term and reads the fixes. `fix-check` = the radius-scale "
                "code with the check (`--radius-scale`); `fix-check-x4` = the same with every fix covariance x4 "
                "(`--fix-correlation --correlation-factor 4`): a conservative covariance the check must flag.", ""]
        out += table(["step", "source (cases)", "UKF fix NIS ratio", "UKF fix-difference NIS ratio", "fix NEES two-ring / 3 (truth)"],
                     [[r["step"], f"{r['source']} ({r['cases']})", f(r["ukf_fiducial_nis_ratio"], 2), f(r["ukf_fix_difference_nis_ratio"], 2),
                       f(r["two_ring_nees"] / 3 if r["two_ring_nees"] is not None else None, 2)] for r in checks])
    lag = [r for r in d["summary"] if "isam2-lag_rmse_cm" in r]
    if lag:
        out += ["", "The fixed-lag smoother (2 s window) on ISAM2 (`--methods isam2-lag`; the sliding-window solver has no radius "
                "scales), on the seed-8888 flights only (a fixed-lag run on ISAM2 costs ~1.5 min CPU per 30 s flight on this machine):", ""]
        out += table(["step", "source (cases)", "RMSE E/N/U (cm)", "\\|z\\| <= 2", "RMSE video / conic"],
                     [[r["step"], f"{r['source']} ({r['cases']})", trio(r["isam2-lag_rmse_cm"], 1), f"{100 * r['isam2-lag_within_2sigma']:.0f} %",
                       f(r.get("isam2-lag_rmse_ratio"), 2) if r["source"].startswith("video") else ""] for r in lag])
    gopro = [r for r in runs if r.get("video_preset") == "gopro"]
    if gopro:
        out += ["", "Per flight on the GoPro renders (30 s, one seed each): ratio = position RMSE norm on the video conics over the "
                "conic simulator's of the same flight; worst = the parameter with the largest \\|z\\| at the end; UKF fix NIS = the "
                "truth-free check a real flight has, the filter's normalized fix innovations over the chi-square(3) median and mean "
                "(1 when the covariances hold; recorded from the flight1/flight2 curvature runs on).", ""]
        per = []
        for r in gopro:
            for source in ("video", "video_edge_model"):
                if source not in r:
                    continue
                e = r[source]
                if not all(m in e for m in ("ukf", "batch")):  # a fixed-lag-only step: in its own table above
                    continue
                cells = []
                for method in ("ukf", "batch"):
                    ratio = math.hypot(*e[method]["rmse_m"]) / math.hypot(*r["conic"][method]["rmse_m"])
                    z = e[method]["z"]
                    name = max(z, key=lambda k: abs(z[k]))
                    cells += [f(ratio, 2), f"{100 * sum(abs(v) <= 2 for v in z.values()) / len(z):.0f} %", f"{name} {z[name]:+.1f}"]
                nis = e["ukf"].get("innovations", {}).get("fiducial")
                difference = e["ukf"].get("innovations", {}).get("fix_difference")
                corr = e["fixes"].get("correlation_range")
                corr = "–" if corr is None else f"{f(corr, 2)} / {f(e['fixes']['correlation_lateral'], 2)}"
                per.append([r["step"], f"{r['flight']} seed {r['seed']}", source, corr, f(e["fixes"]["two_ring"]["nees_mean"], 2),
                            f(e["fixes"]["one_ring"]["nees_mean"], 2), f(e["fixes"]["ring_agreement_ratio"], 2),
                            "–" if nis is None else f"{f(nis['median_ratio'], 2)} / {f(nis['mean_ratio'], 2)}",
                            "–" if difference is None else f"{f(difference['median_ratio'], 2)} / {f(difference['mean_ratio'], 2)}", *cells])
        out += table(["step", "flight", "source", "fix correlation range / lateral", "fix NEES two-ring", "fix NEES one-ring", "ring check", "UKF fix NIS median / mean ratio",
                      "UKF fix-difference NIS median / mean ratio",
                      "UKF ratio", "UKF \\|z\\| <= 2", "UKF worst", "batch ratio", "batch \\|z\\| <= 2", "batch worst"], per)
    if (RESULTS / "ring_edge_bias.json").is_file():
        e = load("ring_edge_bias.json")
        out += ["", f"Why rendered rings measured small ({e['scenario']} seed {e['seed']}, frames without motion blur and noise, the "
                "tracker's refinement seeded with the truth conic; `.venv/bin/python benchmarks/ring_edge_bias.py`; "
                + provenance_line({"ring_edge_bias.json": e["provenance"]}) + "). Error x 2R: the radius error times the ring's "
                "diameter, the same for both rings when the cause is the blurred edge's curvature (s^2 / (2R)):", ""]
        out += table(["ring polygon chord (px)", "lens blur (px)", "curvature correction", "outer radius error (px)", "inner radius error (px)",
                      "error x 2R outer / inner (px²)", "render CPU (ms/frame, loaded machine)"],
                     [[f"{x['chord_px']:g}", f"{x.get('defocus_px', 0.0):g}", "on" if x.get("curvature") else "off",
                       f"{x['outer']['radius_error_px']:+.4f} ± {x['outer']['stderr_px']:.4f}",
                       f"{x['inner']['radius_error_px']:+.4f} ± {x['inner']['stderr_px']:.4f}",
                       "–" if "error_times_2r_px2" not in x["outer"] else f"{x['outer']['error_times_2r_px2']:+.2f} / {x['inner']['error_times_2r_px2']:+.2f}",
                       f(x["render_cpu_ms"], 0)] for x in e["rows"]])
    return out


def radius_error() -> list[str]:
    """radius_error.py: the error both rings of a marker share, constant or process, and which part moves the parameters."""
    if not (RESULTS / "radius_error.json").is_file():
        return []
    d = load("radius_error.json")
    cases = " ".join(d["cases"])
    oracle = any("oracle" in c for c in d["cases"].values())
    out = section("What the rings share: the fixes' range scale error on rendered video",
                  f".venv/bin/python benchmarks/radius_error.py --cases {cases}" + (" --oracle" if oracle else ""), {"radius_error.json": d["provenance"]},
                  " (on the 30 s GoPro renders that fix_consistency.py caches)")
    t = d["summary"]
    out += ["Two-ring fixes of each marker against truth: s = range error / range (what one apparent-scale error of both rings "
            "does). Constant = its flight mean; spread = its standard deviation about that; acf = its autocorrelation lags "
            "apart (frames at 30 fps); the slow part is a first-order Gauss-Markov fit rho(lag) = w exp(-lag / tau) to the lags of "
            "3-30 frames (share w of the variance, sigma = sqrt(w) x spread). The estimators' `radius_scale_sigma` / "
            "`radius_scale_time` defaults (0.06 %, 1 s) were set from the first 16 (case, marker) of this table (medians "
            "0.062 %, 1.06 s); the medians over all of them are below." + (f" Note: {d['provenance']['note']}." if d["provenance"].get("note") else ""), ""]
    rows = []
    for case, c in d["cases"].items():
        for marker, m in c["fixes"].items():
            if marker == "marker_correlation_1s":
                continue
            rows.append([case, marker, str(m["n"]), f"{100 * m['constant']:+.3f}", f"{100 * m['spread']:.3f}",
                         " / ".join(f"{m['acf'][k]:+.2f}" for k in ("1", "6", "30", "60")), f(m["slow_share"], 2),
                         f(m["correlation_time_s"], 2), "–" if m["slow_sigma"] is None else f"{100 * m['slow_sigma']:.3f}",
                         f"{100 * m['one_second_rms']:.3f}"])
    out += table(["case", "marker", "fixes", "constant (%)", "spread (%)", "acf 1 / 6 / 30 / 60 frames", "slow share", "corr. time (s)",
                  "slow sigma (%)", "1 s means rms (%)"], rows)
    out += ["", f"Over the {t['markers']} (case, marker): constant {100 * t['constant_mean']:+.3f} % (spread between cases "
            f"{100 * t['constant_spread']:.3f} %), spread about it {100 * t['spread_rms']:.3f} % rms, slow share {f(t['slow_share_median'], 2)}, "
            f"slow sigma {100 * t['slow_sigma_median']:.3f} %, correlation time {f(t['correlation_time_s_median'], 2)} s (medians); the two "
            f"markers' 1 s means correlate {t['marker_correlation_1s_median']:+.2f} (median)."]
    if "oracle_within_2sigma" in t:
        out += ["", "Which part moves the parameters: the batch smoother fed fixes made from the truth plus one part of the measured "
                "error (rope length, dt x/y/z at the end, over the cases with the oracle):", ""]
        out += table(["fixes = truth +", "parameters within 2 sigma", r"mean \|z\| of dt_x"],
                     [[label, f"{100 * share:.0f} %", f(t["oracle_dt_x_abs_z_mean"][label], 1)] for label, share in t["oracle_within_2sigma"].items()])
    return out


def radius_scale_conic() -> list[str]:
    """radius_scale_conic.py: the radius-scale state where there is nothing for it to explain (conic level)."""
    if not (RESULTS / "radius_scale_conic.json").is_file():
        return []
    d = load("radius_scale_conic.json")
    flights = sorted({r["flight"] for r in d["rows"]})
    seeds = sorted({r["seed"] for r in d["rows"]})
    out = section("The radius-scale state at conic level", ".venv/bin/python benchmarks/radius_scale_conic.py", {"radius_scale_conic.json": d["provenance"]})
    out += [f"Conic-level flights ({', '.join(flights)}; seeds {', '.join(seeds)}; each scenario's own duration), the UKF and the batch "
            "with `radius_scale_state` off and on, interleaved in one process after a warm-up (CPU = user + sys of each run, loaded "
            "machine). RMSE after " + f"{d['settle_s']:g} s; \\|z\\| <= 2 over rope, dt and t_F at the end."
            + (f" Note: {d['provenance']['note']}." if d["provenance"].get("note") else ""), ""]
    rows = []
    for r in d["rows"]:
        share = {s_: 100 * sum(abs(v) <= 2 for v in r[s_]["z"].values()) / len(r[s_]["z"]) for s_ in ("off", "on")}
        rows.append([f"{r['flight']} seed {r['seed']}", r["method"], trio([100 * v for v in r["off"]["rmse_m"]], 2), trio([100 * v for v in r["on"]["rmse_m"]], 2),
                     f"{share['off']:.0f} / {share['on']:.0f} %", f"{r['off']['cpu_s']:.1f} / {r['on']['cpu_s']:.1f}"])
    out += table(["flight", "method", "RMSE E/N/U off (cm)", "RMSE E/N/U on (cm)", "\\|z\\| <= 2 off / on", "CPU off / on (s)"], rows)
    out += [""]
    out += table(["method", "runs", "RMSE 3-D off / on (cm)", "ratio on / off (worst flight)", "\\|z\\| <= 2 off / on", "CPU ratio on / off"],
                 [[m, str(t["runs"]), f"{f(t['rmse_3d_cm']['off'], 2)} / {f(t['rmse_3d_cm']['on'], 2)}", f"{f(t['rmse_ratio'], 3)} ({f(t['worst_flight_ratio'], 3)})",
                   f"{100 * t['within_2sigma']['off']:.0f} / {100 * t['within_2sigma']['on']:.0f} %", f(t["cpu_ratio"], 2)] for m, t in d["summary"].items()])
    return out


def fix_check_scaling() -> list[str]:
    """fix_check_scaling.py: does the UKF's truth-free fix check flag a fix covariance scaled by 0.25 / 4?"""
    if not (RESULTS / "fix_check_scaling.json").is_file():
        return []
    d = load("fix_check_scaling.json")
    out = section("The UKF's truth-free fix check against a scaled fix covariance",
                  ".venv/bin/python benchmarks/fix_check_scaling.py --video CACHE/flight1_seed8889_30s_gopro "
                  "CACHE/flight2_seed8888_30s_gopro CACHE/flight3_seed8887_30s_gopro "
                  "(CACHE: fix_consistency.py's --cache, the rendered flights)", {"fix_check_scaling.json": d["provenance"]})
    out += ["Every fix covariance times 0.25 (should read OVERCONFIDENT), 1 (consistent) and 4 (CONSERVATIVE): the UKF's fix NIS "
            "(`fiducial`) and the two markers' fix-difference NIS (`fix_difference`, fgloc.estimation.ukf.fix_check), median over "
            "the chi-square(3) median, with the difference's verdict (0.5-2 consistent). Video: the edge model for every conic "
            "(the conics' own covariances do not scale with it).", ""]
    scales = list(d["expected"])
    out += table(["case", *(f"x{s_}: fix NIS / fix difference" for s_ in scales)],
                 [[c["case"], *(f"{f(c['scales'][s_]['fiducial']['median_ratio'], 2)} / {f(c['scales'][s_]['fix_difference']['median_ratio'], 2)} "
                                f"({c['scales'][s_]['fix_difference']['verdict']})" for s_ in scales)] for c in d["cases"]])
    out += [""]
    out += table(["source", *(f"x{s_} read {d['expected'][s_]}: fix NIS / fix difference" for s_ in scales)],
                 [[source, *(f"{t[s_]['fiducial']} / {t[s_]['fix_difference']} of {t[s_]['cases']}" for s_ in scales)] for source, t in d["summary"].items()])
    return out


def fix_error_correlation() -> list[str]:
    """fix_error_correlation.py: whether the fixes' errors on the GoPro renders are white."""
    if not (RESULTS / "fix_error_correlation.json").is_file():
        return []
    d = load("fix_error_correlation.json")
    cases = " ".join(f"{r['flight']}:{r['seed']}" for r in d["rows"])
    out = section("Fix errors over time on rendered video", f".venv/bin/python benchmarks/fix_error_correlation.py --cases {cases}",
                  {"fix_error_correlation.json": d["provenance"]}, " (after the `curvature` runs of fix_consistency.py, on their cached renders)")
    out += [f"Two-ring fixes of each marker against truth, in the camera frame (x, y across, z along the line of sight). "
            f"Correlation ratio = rms of the {d['bin_s']:g} s bins' mean error over sqrt(mean sigma² / fixes per bin): 1 when the "
            "errors are independent from frame to frame; r when about r² consecutive fixes carry one error, which the estimators "
            "count r² times (their parameter sigmas then are up to r times too small).", ""]
    rows = [[f"{r['flight']} seed {r['seed']}", source, marker, str(c["n"]), trio(c["mean_error_mm"], 2), trio(c["sigma_mm"], 2),
             trio(c["mean_z"], 2), trio(c["correlation_ratio"], 1)]
            for r in d["rows"] for source in ("conic", "video") for marker, c in r[source].items()]
    out += table(["flight", "source", "marker", "fixes", "mean error x/y/z (mm)", "sigma x/y/z (mm)", "mean z x/y/z", "correlation ratio x/y/z"], rows)
    conic_rows = [[f"{r['flight']} seed {r['seed']}", source, key, str(c["n"]), trio(c["rms_px"], 3), trio(c["correlation_ratio"], 1)]
                  for r in d["rows"] for source in ("conic", "video") for key, c in r.get(f"{source}_conics", {}).items()]
    if conic_rows:
        out += ["", "Where it arises: the conics against the renderer's truth conics (unoccluded rings; the ratio with the errors' "
                "own spread standing in for sigma):", ""]
        out += table(["flight", "conics", "ring marker", "conics", "rms error centre u / v, radius (px)", "correlation ratio u / v / radius"], conic_rows)
    return out


def scale() -> list[str]:
    """bench_scale.py: CPU and peak memory per stage against the flight's length (and, when
    scale_before.json exists, the same stages measured on the code before the memory work)."""
    if not (RESULTS / "scale.json").is_file():
        return []
    r = load("scale.json")
    files = {"scale.json": r["provenance"]}
    before = load("scale_before.json") if (RESULTS / "scale_before.json").is_file() else None
    if before:
        files["scale_before.json"] = before["provenance"]
    durations = ",".join(f"{d:g}" for d in r["durations_s"])
    out = section(f"Scale: survey-length flights ({r['scenario']}, seed {r['seed']})",
                  f".venv/bin/python benchmarks/bench_scale.py --scenario {r['scenario']} --seed {r['seed']} --durations {durations} --stages {','.join(r['stages'])}", files,
                  " (each stage one `fgloc` process; CPU = user + sys, peak = ru_maxrss, from `os.wait4`)")

    def rows_of(result: dict) -> list[list[str]]:
        rows = []
        for row in sorted(result["rows"], key=lambda x: (result["stages"].index(x["stage"]) if x["stage"] in result["stages"] else 99, x["duration_s"])):
            error = row.get("rmse_m")
            rows.append([row["stage"], f"{row.get('scenario', result['scenario'])} {row['duration_s']:.0f}", f(row["cpu_s"], 1), f(row["duration_s"] / row["cpu_s"], 1),
                         f(row["peak_rss_mb"], 0), f(row["load_before"], 1),
                         "–" if not error else trio([error["east"], error["north"], error["up"]], 1, 100.0), f"`{row.get('commit', '–')}`"])
        return rows

    header = ["stage", "flight (s)", "CPU (s)", "x real time (CPU)", "peak RSS (MB)", "load before", "RMSE E / N / U (cm)", "commit"]
    if r.get("merged"):
        out += [f"The JSON holds {r['merged']}.", ""]
    out += table(header, rows_of(r))
    windowed = [row for row in r["rows"] if row.get("junctions")]
    if windowed:
        out += [""]
        for row in windowed:
            j = row["junctions"]
            out += [f"- batch on {row['duration_s']:.0f} s: {j['windows']} overlapping windows (`SmootherOptions.batch_window`); at the "
                    f"{j['count']} handovers neighbouring windows' positions differ by at most {100 * j['max_difference_3d_m']:.2f} cm (3D), "
                    f"{j['max_sigma_ratio']:.2f} of the sigma there."]
    split = [row for row in r["rows"] if len(row.get("processes") or []) > 1]
    if split:
        out += [""]
        for row in split:
            out += [f"- {row['stage']} on {row['duration_s']:.0f} s ran in {len(row['processes'])} processes: peak RSS of each "
                    "(sampled every 0.2 s) " + ", ".join(f"{name} {mb:.0f} MB" for name, mb in row["processes"])
                    + f"; the sum over the process tree at most {row['peak_tree_rss_mb']:.0f} MB (shared libraries counted once per process)"
                    + (f", its PSS (shared pages split among the processes that map them) at most {row['peak_tree_pss_mb']:.0f} MB."
                       if row.get("peak_tree_pss_mb") else ".")]
    stretched = [row for row in r["rows"] if row.get("stretch_rmse")]
    if stretched:
        out += ["", "RMSE per stretch of the flight (`stretch_rmse`: consecutive stretches of equal length, a short remainder left out): "
                "the spread a flight of that length shows, against which the short flight's one RMSE is set.", ""]
        stretch_rows = []
        for row in sorted(stretched, key=lambda x: (x["stage"], x["duration_s"])):
            st = row["stretch_rmse"]
            stretch_rows.append([row["stage"], f"{row['duration_s']:.0f}", f"{st['length_s']:.0f} x {len(st['east']['rmse_m'])}",
                                 *(f"{100 * st[a]['min']:.2f}-{100 * st[a]['max']:.2f} ({100 * st[a]['median']:.2f})" for a in ("east", "north", "up"))])
        out += table(["stage", "flight (s)", "stretches (s x n)", "East min-max (median), cm", "North", "Up"], stretch_rows)
    fits = []
    for stage, s in r["summary"].items():
        cpu, rss = s.get("cpu_s_fit") or {}, s.get("peak_rss_mb_fit") or {}
        fits.append([stage, f(cpu.get("per_minute"), 2), f(cpu.get("constant"), 1), f(rss.get("per_minute"), 1), f(rss.get("constant"), 0),
                     f"{s['longest_s']:.0f}", f(s["x_real_time_longest"], 1), f(s["peak_rss_mb_longest"], 0),
                     "yes" if s["memory_under_target"] else "**no**",
                     f(rss["constant"] + 30.0 * rss["per_minute"], 0) if rss else "–", f(cpu["constant"] + 30.0 * cpu["per_minute"], 0) if cpu else "–"])
    commits = {row.get("commit") for row in r["rows"]}
    mixed = (" The rows were measured on different commits (column `commit`): where a stage's rows differ in commit, its fit "
             "joins different code (the batch at 1800 s runs in windows, the shorter ones as one batch) and says little.") if len(commits) > 1 else ""
    out += ["", f"Fitted growth (least squares over the flight lengths) and the longest flight against the {r['memory_target_mb']:.0f} MB target.{mixed}", ""]
    out += table(["stage", "CPU s per flight-minute", "CPU constant (s)", "MB per flight-minute", "MB constant",
                  "longest (s)", "x real time", "peak RSS (MB)", f"< {r['memory_target_mb']:.0f} MB", "fit at 30 min (MB)", "fit at 30 min (CPU s)"], fits)
    if before:
        out += ["", f"Before the memory and speed work (commit `{before['provenance']['commit']}`), same command:", ""]
        out += table(header, rows_of(before))
        if before.get("source"):
            out += ["", f"Source: {before['source']}."]
        for u in before.get("unfinished", []):
            out += ["", f"Unfinished: {u['stage']} of {u['scenario']} {u['duration_s']:.0f} s, stopped at {u['cpu_s_at_stop']:.0f} s of CPU "
                    f"with a peak RSS of {u['peak_rss_mb_at_stop']:.0f} MB so far ({u['note']})."]
    out += ["", "CPU times on the shared 2-core machine grow with its load (the column says the 1-minute load average when "
            "the stage started); peak RSS is steadier. flight2 with seed 20 is survey30 cut to the given duration (the same "
            "scenario but for its name). The imports alone (numpy, pandas, scipy, gtsam, numba) hold about 370 MB of every stage (measured by hand from /proc/self/statm, in no JSON)."]
    return out


def accuracy_scale() -> list[str]:
    """accuracy_scale.py: the 30-minute RMSE per axis against several seeds of the short flight."""
    if not (RESULTS / "accuracy_scale.json").is_file():
        return []
    r = load("accuracy_scale.json")
    seeds = ",".join(str(s) for s in r["seeds"])
    out = section(f"Accuracy at {r['long_duration_s'] / 60:.0f} minutes against {r['short_duration_s']:.0f} s flights over {len(r['seeds'])} seeds",
                  f".venv/bin/python benchmarks/accuracy_scale.py --seeds {seeds} --duration {r['short_duration_s']:g} --scenario {r['scenario']}",
                  {"accuracy_scale.json": r["provenance"]},
                  f" ({r['scenario']} cut to {r['short_duration_s']:g} s per seed; the long flight is scale.json's, seed "
                  f"{next(iter(r['long_rows'].values()), {}).get('seed', '?')}, one flight)")
    rows = []
    for method, per_axis in r["verdicts"].items():
        for axis, v in per_axis.items():
            rows.append([method, axis, f"{100 * v['short_mean_m']:.2f} ± {100 * v['short_sd_m']:.2f}",
                         f"{100 * v['short_min_m']:.2f}-{100 * v['short_max_m']:.2f}", f"{100 * v['prediction_bound_95_m']:.2f}",
                         "–" if v["long_m"] is None else f"{100 * v['long_m']:.2f}",
                         "–" if v["no_worse"] is None else ("yes" if v["no_worse"] else "**no**")])
    out += table(["method", "axis", f"{r['short_duration_s']:g} s: mean ± sd (cm)", "min-max (cm)", "95 % prediction bound (cm)",
                  f"{r['long_duration_s'] / 60:.0f} min (cm)", "no worse"], rows)
    out += ["", f"Rule: {r['rule']} (one-sided, t distribution with n-1 degrees of freedom, sqrt(1 + 1/n) for a new draw)."]
    return out


def scale_fixed_lag() -> list[str]:
    """bench_scale.py's fixed-lag stage alone (scale_fixed_lag.json), beside scale.json's fixed-lag
    rows of the code before (the sliding window's memory and speed work)."""
    if not (RESULTS / "scale_fixed_lag.json").is_file():
        return []
    r = load("scale_fixed_lag.json")
    files = {"scale_fixed_lag.json": r["provenance"]}
    durations = ",".join(f"{d:g}" for d in r["durations_s"])
    out = section(f"Scale: the fixed-lag smoother on survey-length flights ({r['scenario']}, seed {r['seed']})",
                  f".venv/bin/python benchmarks/bench_scale.py --scenario {r['scenario']} --seed {r['seed']} --durations {durations} "
                  "--stages fixed-lag --out benchmarks/results/scale_fixed_lag.json", files,
                  " (`fgloc smooth --method fixed-lag` in its own process; CPU = user + sys, peak = ru_maxrss, from `os.wait4`)")
    rows = []
    before = load("scale.json")["rows"] if (RESULTS / "scale.json").is_file() else []
    for label, source in (("this code", r["rows"]), ("before (scale.json)", [x for x in before if x["stage"] == "fixed-lag" and x.get("scenario") == r["scenario"]])):
        for row in sorted(source, key=lambda x: x["duration_s"]):
            error = row.get("rmse_m")
            rows.append([label, f"{row['duration_s']:.0f}", f(row["cpu_s"], 1), f(row["duration_s"] / row["cpu_s"], 1), f(row["peak_rss_mb"], 0),
                         "yes" if row["peak_rss_mb"] < r["memory_target_mb"] else "**no**", f(row["load_before"], 1),
                         "–" if not error else trio([error["east"], error["north"], error["up"]], 2, 100.0), f"`{row.get('commit', '–')}`"])
    out += table(["code", "flight (s)", "CPU (s)", "x real time (CPU)", "peak RSS (MB)", f"< {r['memory_target_mb']:.0f} MB", "load before",
                  "RMSE E / N / U (cm)", "commit"], rows)
    out += ["", "CPU times are those of a loaded 2-core machine (the load column); peak RSS is steadier. The accuracy target: "
            "the 30-minute flight's RMSE per axis no worse than the 180 s flight's."]
    return out

def fixed_lag_equality() -> list[str]:
    """fixed_lag_equality.py: the fixed lag's estimates against an older checkout's."""
    if not (RESULTS / "fixed_lag_equality.json").is_file():
        return []
    r = load("fixed_lag_equality.json")
    out = section(f"Fixed lag: the same estimates as {r['baseline']} ({r['flight']}, {r['keyframes']} keyframes)",
                  f".venv/bin/python benchmarks/fixed_lag_equality.py --flight FLIGHT_DIR --baseline CHECKOUT --label {r['baseline']}",
                  {"fixed_lag_equality.json": r["provenance"]}, " (each checkout in its own process, default options)")
    groups = ["position", "quaternion", "velocity", "column", "std"]
    out += table(["trajectory", "position (m)", "quaternion", "velocity (m/s)", "parameter columns", "sigma columns", "NaN mismatches"],
                 [[which, *(f"{d[g]:.1e}" for g in groups), str(d["nan_mismatches"])] for which, d in sorted(r["differences"].items())])
    out += ["", "Largest absolute difference over the keyframes; the solver's relinearization thresholds amplify rounding, so "
            "equal to the bit is not expected after a change of the arithmetic's order."]
    return out


def batch_speed() -> list[str]:
    """bench_batch_speed.py: the batch against a baseline checkout, interleaved."""
    if not (RESULTS / "batch_speed.json").is_file():
        return []
    r = load("batch_speed.json")
    out = section(f"Batch speed against {r['baseline']} ({r['flight']}, {r['duration_s']:.0f} s)",
                  ".venv/bin/python benchmarks/bench_batch_speed.py --flight FLIGHT_DIR --baseline CHECKOUT --repeats "
                  f"{len(r['pairs'])}", {"batch_speed.json": r["provenance"]}, " (pairs interleaved, each run in a fresh process after a warm-up)")
    out += table(["pair", "baseline CPU (s)", "current CPU (s)", "ratio"],
                 [[str(i + 1), f(p["baseline_cpu_s"], 2), f(p["current_cpu_s"], 2), f(p["ratio"], 2)] for i, p in enumerate(r["pairs"])])
    out += ["", f"Best of each: {f(r['best_baseline_cpu_s'], 2)} s against {f(r['best_current_cpu_s'], 2)} s, x{f(r['ratio_of_best'], 2)} "
            f"(load average {f(r['load_before'], 1)} before, {f(r['load_after'], 1)} after, on 2 cores)."]
    return out


def planning() -> list[str]:
    if not (RESULTS / "planning.json").is_file():
        return []
    r = load("planning.json")
    specs = sorted({entry["spec"] for entry in r["scenarios"]}, key=lambda name: (name != "planning.yaml", name))
    spec_args = " ".join(f"--spec benchmarks/campaigns/{name}" for name in specs)
    command = ".venv/bin/python benchmarks/bench_planning.py " + " ".join(
        f"--spec benchmarks/campaigns/{name} --campaign DIR{k + 1}" for k, name in enumerate(specs))
    sources = {"planning.json": r["provenance"]}
    if any("draws" in entry for entry in r["scenarios"]) and (RESULTS / "planning_draws.json").is_file():
        own = " ".join(sorted({e["scenario"] for e in r["scenarios"] if "own_prediction" in e.get("draws", {})}))
        command = (f".venv/bin/python benchmarks/bench_planning.py --draws {spec_args}" + (f" --own-plans {own}" if own else "")
                   + "`, then `" + command)
        sources["planning_draws.json"] = load("planning_draws.json")["provenance"]
    out = section("Flight planning: predicted sigmas against the batch's errors (`fgloc plan`)", command, sources)
    out += [f"Each plan simulates its scenario at seed {r['plan_seed']} (a seed no campaign run uses) and evaluates the batch graph's "
            "information at that truth; realized: the root mean square over the campaign's seeds of the batch's final parameter errors "
            "and of its per-flight position RMSE. Ratio realized / predicted; the issue asks for it within "
            f"{100 * r['criterion']:.0f} %. With n seeds a perfect prediction of a parameter's sigma still gives a ratio anywhere in the "
            "95 % interval sqrt(chi2(n)/n) (column `chance`; n = seeds for a parameter, seeds x (1 + T / 2 tau) for a position axis, whose "
            "error is dominated by the UAV's GNSS/INS error correlated over tau = 20 s): where that interval is wider than 25 %, the "
            "criterion is below what the seeds can resolve.", ""]
    rows = []
    for entry in r["scenarios"]:
        realized = entry["realized"]
        for row in entry["comparison"]:
            chance = row.get("chance_interval_95")
            own = f(row["ratio_own"], 2) if "ratio_own" in row else "–"
            gnss = (f"{row['gnss_draw_ratio']:.2f} (r {row['bird_gnss_correlation']:.2f})" if "gnss_draw_ratio" in row else "–")
            rows.append([entry["scenario"], str(realized["seeds"]), row["quantity"], f(100 * row["predicted_m"], 2), f(100 * row["realized_m"], 2),
                         f(row["ratio"], 2), "yes" if row["within_25_percent"] else "no",
                         f"{chance[0]:.2f}-{chance[1]:.2f}", own, gnss])
    out += table(["scenario", "seeds", "quantity", "predicted (cm)", "realized (cm)", "ratio", "within 25 %", "chance (95 %)",
                  "ratio to each seed's own plan", "seeds' GNSS/INS draw / its sigma (correlation with the bird's RMSE)"], rows)
    out += ["", "The last two columns (`--draws`): realized against the root mean square of each seed's own plan (the bound at that "
            "seed's truth instead of the plan seed's), and, for a position axis, the root mean square over the seeds of the UAV's "
            "GNSS/INS position error the simulator drew, over its stated sigma, with the correlation across seeds between that draw's "
            "RMS and the bird's RMSE. The plan's bound carries that error at its stated sigma; a draw ratio above 1 is the seeds' luck, "
            "and it moves the realized position by the same factor in every scenario (the seeds draw the same GNSS/INS error in each)."]
    out += ["", "The plans: excitation, weakest direction at the end of the flight (sigma along it and the prior's), seeds of the campaign "
            "with l and every dt axis within 1 cm, and the observability of 10 s windows (each window's measurements alone; numerical rank "
            "of the 10 metre-unit parameters, directions the window knows better than the prior, condition of the prior-scaled information):", ""]
    rows = []
    for entry in r["scenarios"]:
        plan, realized = entry["plan"], entry["realized"]
        weakest = plan["weakest_directions"][0]
        windows = plan["windows"]
        rank = ", ".join(str(w["rank"]) for w in windows) or "–"
        determined = ", ".join(str(w["determined"]) for w in windows) or "–"
        condition = ", ".join(f"{w['condition']:.1e}" for w in windows) or "–"
        swings = [x for x in realized.get("max_swing_deg", []) if x == x]
        seeds_swing = f"{min(swings):.1f}-{max(swings):.1f}" if swings else "–"
        rows.append([entry["scenario"], f(plan["manoeuvre_extra_s"], 1), f"{f(plan['max_swing_deg'], 1)} ({seeds_swing})", f(plan["rope_direction_spread_deg"], 1),
                     f"{weakest['label']}: {f(100 * weakest['sigma_m'], 2)} / {f(100 * weakest['prior_sigma_m'], 2)} cm",
                     f"{realized['within_1cm']} / {realized['seeds']}", f(100 * plan["rope_length_floor_m"], 2) if "rope_length_floor_m" in plan else "–",
                     rank, determined, condition, f(plan["plan_cpu_s"], 1)])
    out += table(["scenario", "manoeuvre (s)", "max swing (deg): plan (seeds)", "spread (deg)", "weakest direction (sigma / prior)", "within 1 cm",
                  "l floor (cm)", "window rank", "determined", "condition", "plan CPU (s)"], rows)
    if (RESULTS / "planning_wobble_study.json").is_file():
        w = load("planning_wobble_study.json")
        out += ["", f"The wobble (`.venv/bin/python benchmarks/bench_planning.py --wobble-study`; "
                f"{provenance_line({'planning_wobble_study.json': w['provenance']})}): plans of {w['scenario']} at seed {w['plan_seed']} with "
                f"circles flown in the hover before {w['survey_s']:.0f} s of the survey; sigmas at the end of the manoeuvre and of the flight, "
                "against the rope-length floor `1 / sqrt(1 / s_l^2 + sum_i 1 / s_tfi_z^2)` that no manoeuvre beats (the bird hangs along "
                "its rope, so vision and the rope see each marker's `l - tf_z`):", ""]
        rows = []
        for c in w["cases"]:
            a, e = c["after_manoeuvre"], c["final"]
            rows.append([f(100 * c["marker_prior_m"], 1), f(c["bank_deg"], 0), f"{c['repeats']} x {c['period_s']:.1f} s", f(100 * c["radius_m"], 0),
                         f(c["extra_s"], 0), f(c["max_swing_deg"], 1), f(c["spread_deg"], 1),
                         f"{100 * a['sigma_rope_length']:.2f} / {100 * max(a['sigma_dt_x'], a['sigma_dt_y'], a['sigma_dt_z']):.2f}",
                         f"{100 * e['sigma_rope_length']:.2f} / {100 * max(e['sigma_dt_x'], e['sigma_dt_y'], e['sigma_dt_z']):.2f}",
                         f(100 * c["rope_floor_m"], 2), c["weakest"]])
        out += table(["marker prior (cm)", "bank (deg)", "circles", "radius (cm)", "extra (s)", "max swing (deg)", "spread (deg)",
                      "after it: l / worst dt (cm)", "end: l / worst dt (cm)", "l floor (cm)", "weakest at the end"], rows)
    if (RESULTS / "planning_speed.json").is_file():
        sp = load("planning_speed.json")
        out += ["", f"Speed (`.venv/bin/python benchmarks/bench_planning.py --speed --speed-duration {sp['duration_s']:g}`; CPU seconds on "
                f"the loaded machine; {provenance_line({'planning_speed.json': sp['provenance']})}): a {sp['duration_s']:.0f} s flight1 survey, "
                f"simulation {sp['simulate_cpu_s']:.1f} s; "
                + "; ".join(f"keyframe stride {x['stride']}: plan {x['plan_cpu_s']:.1f} s, final sigma l / dt_z / rms up "
                            f"x{x['ratio_to_stride_1']['sigma_rope_length']:.3f} / x{x['ratio_to_stride_1']['sigma_dt_z']:.3f} / "
                            f"x{x['ratio_to_stride_1']['rms_sigma_up']:.3f} of stride 1" for x in sp["strides"]) + "."]
    if (RESULTS / "planning_speed_600.json").is_file():
        ten = load("planning_speed_600.json")
        out += ["", f"A {ten['duration_s']:.0f} s survey (`.venv/bin/python benchmarks/bench_planning.py --speed --speed-duration "
                f"{ten['duration_s']:g} --strides 3`, the JSON copied to `planning_speed_600.json`; "
                f"{provenance_line({'planning_speed_600.json': ten['provenance']})}): simulation {ten['simulate_cpu_s']:.1f} s CPU, "
                + "; ".join(f"plan at keyframe stride {x['stride']} {x['plan_cpu_s']:.1f} s CPU" for x in ten["strides"]) + "."]
    return out


def render_doc() -> str:
    lines = ["# Results", "",
             "<!-- Generated by benchmarks/make_results.py from benchmarks/results/*.json (`make results`); do not edit by hand. -->", "",
             "Every table below is generated from a result JSON in `benchmarks/results/`. Each section names the command that writes "
             "its JSON and the provenance recorded in it: the commit (`git describe --always --dirty`), the date (UTC) and the machine. "
             "Results written before provenance was recorded carry the commit and date of the git commit that last wrote the file and "
             "no machine. All were measured on a 2-core machine shared with other jobs: wall times are noisy, CPU times steadier. "
             "Conic level means the simulator's conics (noisy edge points refitted); video means rendered frames through the vision pipeline. "
             "How the figures evolved is in CHANGELOG.md."]
    for part in (simulator, renderer, ukf_accuracy, ukf_bound, consistency_parameters, consistency_parameters_true_rope, consistency_noise_terms, consistency_densities, batch_walks, batch_walks_12, consistency_sources, consistency_sources_flight3, peer_ukfm, manifold_vs_vector, manifold_vs_vector_no_heading,
                 manifold_vs_vector_peer, smoothers, fixed_lag_solvers, seeds, lag_study, campaign_study, campaign_efficiency,
                 campaign_machinery, compare, ellipse, ellipse_interleaved, ellipse_robustness, tracking, vision_speed,
                 faults, clock_alignment, calibration, fisheye, export, report_health, overlay, fix_consistency, radius_error, radius_scale_conic, fix_check_scaling, fix_error_correlation, scale, accuracy_scale, scale_fixed_lag, fixed_lag_equality, batch_speed, planning):
        lines += part()
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render_doc())
    print(f"wrote {args.out}")
    if args.out == OUT:  # the README's summary table follows the same JSON
        readme = ROOT / "README.md"
        text = readme.read_text()
        if with_summary(text) != text:
            readme.write_text(with_summary(text))
            print(f"updated the summary table of {readme}")


if __name__ == "__main__":
    main()
