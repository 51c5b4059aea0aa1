"""Manifold UKF (FilterMethod.UKF) against the additive-quaternion baseline (FilterMethod.UKF_VECTOR)
on the agile flight3, under growing attitude uncertainty.

Methods (``--methods``): ``paper`` the manifold UKF exactly as Algorithm 1 (propagated mean = central
sigma point, no covariance reset: the default of :class:`fgloc.estimation.ukf.core.UnscentedParameters`);
``mean`` the same with the weighted intrinsic (Karcher) mean of the propagated sigma points;
``reset`` with the covariance reset ``P <- J_r P J_r^T`` after each correction; ``mean+reset`` both;
``iterated`` / ``iterated+reset`` with each vector update re-linearized twice about its own result
(``UnscentedParameters.iterations = 3``: iterated posterior linearization, beyond Algorithm 1 and
beyond the textbook baseline, which does one pass); ``vector`` the filterpy additive-quaternion
baseline.

Conditions (same simulated flights, same schedule, measurements, noise and gating for both filters;
only the attitude parametrization differs):

* ``default``: flight3's sensors (AHRS 0.2 deg tilt, 1 deg heading);
* ``degraded-ahrs``: ``benchmarks/flight3_degraded_ahrs.yaml`` (AHRS 2.5 deg tilt / 5 s, 15 deg
  heading drifting over 60 s, 0.1 deg jitter: a bird AHRS without a usable magnetometer). The
  filter reads the degraded sigmas from flight.yaml, as it would in practice;
* ``initial-error``: flight3's sensors, but the filter starts from the AHRS attitude rotated by
  ``--initial-error-deg`` (default 30 deg) about a seeded random axis, with that value as the
  initial attitude sigma per axis (``FilterOptions.initial_attitude_error`` /
  ``initial_attitude_sigma``); the first AHRS sample (~1 s later, 1 deg) pulls it back in one
  strongly nonlinear update;
* ``degraded+initial``: both;
* ``no-heading-ahrs``: ``benchmarks/flight3_no_heading_ahrs.yaml`` (an AHRS with flight3's tilt but
  no usable heading: an unknown offset of 90 deg sigma drifting over 1 h; the filter starts from it
  with a 90 deg heading sigma). The heading errors at the first output of seeds 3 11 12 13 21 are
  88, 29, -173, -38 and 59 deg: the large-error regime the paper's manifold argument is about.

Per run: ME (mean absolute error) and RMSE per East/North/Up after ``--settle`` s, position NEES
with its 95 % band, attitude error (mean over the run, mean and max after the settle time), heading
error (yaw of ``R_est R_true^T``) at the first and the last output, max 3D error after settling, failures (an exception, or a non-finite estimate) and divergences (max 3D error
after settling > ``--diverge`` m), numerical repairs, gated/forced counts, runtime (wall clock,
noisy: 2 shared cores). Seeds are paired: the table also gives the per-seed difference
vector minus manifold.

Sigma-point spread (``--alpha``, ``--beta``, ``--kappa``; default: :class:`UnscentedParameters`'
alpha 0.1, beta 2, kappa 0): the Merwe scaling parameters, applied to every method of the run, the
manifold variants and the vector baseline alike (the baseline's ``MerweScaledSigmaPoints`` reads
``FilterOptions.unscented``). The sigma points sit at ``+-sqrt(N + lambda) = +-alpha sqrt(N + kappa)``
standard deviations, N the dimension the points are drawn in. Equal parameters are not equal spreads:
on flight3 (two markers) the baseline draws in its 20-dim quaternion state (additive noise), so
alpha 0.1 / 0.5 / 1 put its points at +-0.45 / 2.2 / 4.5 sigma; the manifold filter draws in its
19-dim tangent space augmented with the noise (measured: N = 38 in propagation, 26 for a frame
with both markers' fixes and the rope, 23 with one fix and the rope, 22 for an AHRS sample), i.e.
+-0.62 / 3.1 / 6.2 sigma in propagation and +-0.51 / 2.5 / 5.1 sigma in a two-fix update.
A run with non-default values carries them in every record (``alpha``, ``beta``, ``kappa``) and in
the method label (e.g. ``vector (ukf-vector) [alpha 1]``), so runs at several spreads can share one
JSON (``--update`` or ``--merge``).

The peer's problem (``--peer DIR``, UKF-M's inertial-navigation runs, as ``benchmarks/peer_ukfm.py``
reads them; nothing else runs): each seed's data started from ``--peer-errors-deg`` initial
attitude errors about ``--peer-draws`` seeded random axes, with an initial attitude sigma per axis
of the error's size over sqrt(3) (the error is then a typical draw); fgloc's filter (``manifold``: the default unscented covariance; ``paper``: Algorithm 1's
covariance) against the filterpy additive-quaternion UKF (``vector``), at UKF-M's spread. Per run:
NEES per axis of attitude and position, RMSE over the run and over its last third, final errors.
Writes ``benchmarks/results/manifold_vs_vector_peer.json`` (or ``--peer-out``).

    .venv/bin/python benchmarks/manifold_vs_vector.py [--seeds 3 11 12 13 21] [--duration S] [--cache DIR]
        [--methods paper mean reset mean+reset vector] [--conditions ...] [--alpha A --beta B --kappa K]
        [--out FILE] [--update] [--merge PART.json ...]

Writes ``benchmarks/results/manifold_vs_vector.json`` (or ``--out``) and prints Markdown tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import traceback
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluation import metrics  # noqa: E402
from evaluation.tables import summarize  # noqa: E402
from fgloc.base.geometry.so3 import wxyz_to_xyzw  # noqa: E402
from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter  # noqa: E402
from fgloc.estimation.ukf.core import PropagatedMean, UnscentedParameters  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = ROOT / "benchmarks" / "results" / "manifold_vs_vector.json"
DEGRADED = ROOT / "benchmarks" / "flight3_degraded_ahrs.yaml"
NO_HEADING = ROOT / "benchmarks" / "flight3_no_heading_ahrs.yaml"
_SIGMA_MEAN = PropagatedMean.SIGMA_MEAN
# key: (label, method, unscented parameters or None for the defaults)
METHODS = {
    "paper": ("manifold (ukf, Alg. 1)", FilterMethod.UKF, UnscentedParameters()),
    "mean": ("manifold + sigma mean", FilterMethod.UKF, UnscentedParameters(propagated_mean=_SIGMA_MEAN)),
    "reset": ("manifold + reset", FilterMethod.UKF, UnscentedParameters(reset=True)),
    "mean+reset": ("manifold + mean + reset", FilterMethod.UKF, UnscentedParameters(propagated_mean=_SIGMA_MEAN, reset=True)),
    "iterated": ("manifold + iterated (3)", FilterMethod.UKF, UnscentedParameters(iterations=3)),
    "iterated+reset": ("manifold + iterated (3) + reset", FilterMethod.UKF, UnscentedParameters(iterations=3, reset=True)),
    "vector": ("vector (ukf-vector)", FilterMethod.UKF_VECTOR, None),
}
DEFAULT_METHODS = ["paper", "mean", "reset", "mean+reset", "vector"]
SCENARIO_OF = {"default": "flight3", "degraded-ahrs": str(DEGRADED), "initial-error": "flight3",
               "degraded+initial": str(DEGRADED), "no-heading-ahrs": str(NO_HEADING)}


_DEFAULT_UT = UnscentedParameters()


def spread_of(record: dict) -> tuple[float, float, float]:
    """``(alpha, beta, kappa)`` of a run record (records written before the option had the defaults)."""
    return tuple(float(record.get(k, getattr(_DEFAULT_UT, k))) for k in ("alpha", "beta", "kappa"))


def spread_suffix(alpha: float, beta: float, kappa: float) -> str:
    """Label suffix naming the non-default UT parameters ('' for the defaults: old labels unchanged)."""
    parts = [f"{name} {value:g}" for name, value, default in
             (("alpha", alpha, _DEFAULT_UT.alpha), ("beta", beta, _DEFAULT_UT.beta), ("kappa", kappa, _DEFAULT_UT.kappa))
             if value != default]
    return f" [{', '.join(parts)}]" if parts else ""


def _method_order(runs: list[dict]) -> list[str]:
    """Method labels in METHODS order, then by spread."""
    keys = list(METHODS)
    ordered = sorted(runs, key=lambda r: (keys.index(r["method_key"]) if r.get("method_key") in keys else len(keys),
                                          spread_of(r)))
    return list(dict.fromkeys(r["method"] for r in ordered))


def _flight(cache: Path, scenario: str, seed: int, duration: float | None):
    """Simulated conic-level flight, cached on disk (delete the cache after simulator changes)."""
    tag = Path(scenario).stem
    from flight_cache import cached_flight

    return cached_flight(cache / f"{tag}_seed{seed}_{duration or 'full'}", scenario, seed, duration)


def initial_error(seed: int, degrees: float) -> tuple[float, float, float]:
    """Rotation vector (rad) of ``degrees`` about a random axis drawn from ``seed`` (reproducible)."""
    axis = np.random.default_rng(1000 + seed).normal(size=3)
    return tuple(float(v) for v in np.radians(degrees) * axis / np.linalg.norm(axis))


def heading_error_deg(trajectory, truth) -> np.ndarray:
    """Heading (yaw) error per output sample, degrees in (-180, 180]: the rotation about G's vertical
    of ``D = R_est R_true^T`` (exact when D is a pure yaw; the tilt errors here are < 3 deg)."""
    inside = (trajectory.t >= truth.t[0]) & (trajectory.t <= truth.t[-1])
    reference = truth.at(trajectory.t[inside])
    from scipy.spatial.transform import Rotation

    D = (Rotation.from_quat(wxyz_to_xyzw(trajectory.quaternion[inside]))
         * Rotation.from_quat(wxyz_to_xyzw(reference.quaternion)).inv()).as_matrix()
    return np.degrees(np.arctan2(D[:, 1, 0] - D[:, 0, 1], D[:, 0, 0] + D[:, 1, 1]))


def score(result, flight, settle: float, diverge: float) -> dict:
    """The run's numbers (see the module docstring)."""
    s = summarize(result.trajectory, flight.truth, result.position_covariance, settle_time=settle)
    t_settle = float(result.trajectory.t[0]) + settle
    att = metrics.rotation_error_deg(result.trajectory, flight.truth)
    att_settled = metrics.rotation_error_deg(result.trajectory, flight.truth, t_min=t_settle)
    e3 = metrics.error_3d(result.trajectory, flight.truth, t_min=t_settle)
    me = metrics.mean_absolute_error(result.trajectory, flight.truth, t_min=t_settle)
    rmse = metrics.rmse(result.trajectory, flight.truth, t_min=t_settle)
    heading = heading_error_deg(result.trajectory, flight.truth)
    finite = bool(np.all(np.isfinite(result.trajectory.position)))
    d = result.diagnostics
    return {
        "failed": not finite, "diverged": (not finite) or float(np.max(e3)) > diverge,
        "me": me.tolist(), "rmse": rmse.tolist(), "me_all": s.me.tolist(),
        "heading_initial_deg": float(heading[0]), "heading_final_deg": float(heading[-1]), "rmse_3d": s.rmse_3d, "max_3d_settled": float(np.max(e3)),
        "att_mean_deg": float(np.mean(att)), "att_settled_mean_deg": float(np.mean(att_settled)),
        "att_settled_max_deg": float(np.max(att_settled)), "att_max_deg": float(np.max(att)),
        "nees": s.nees, "nees_samples": s.nees_samples, "nees_band": list(s.nees_band), "nees_inside": s.nees_consistent,
        "rope_final": s.final.get("rope_length", float("nan")),
        "repairs": d.jitter_repairs + d.eigen_clips + d.nonfinite_rejections,
        "gated": result.gated, "forced": result.forced, "used": result.used, "runtime_s": result.runtime,
    }


def _pooled_nees(runs: list[dict]) -> str:
    ok = [r for r in runs if not r["failed"]]
    if not ok:
        return "-"
    samples = np.array([r["nees_samples"] for r in ok], float)
    pooled = float(np.sum(samples * np.array([r["nees"] for r in ok])) / np.sum(samples))
    low, high = metrics.nees_band(3, float(np.sum(samples)))
    return f"{pooled:.2f} [{low:.2f}, {high:.2f}]"


def summary_markdown(runs: list[dict], conditions: list[str]) -> str:
    """One row per condition and method: means over seeds of the successful runs."""
    lines = ["| Condition | Method | runs | failed / diverged | ME E/N/U (m) | RMSE E/N/U (m) | att. mean (deg) | "
             "att. after settle mean / max (deg) | final heading err. mean / max (deg) | max 3D after settle (m) | "
             "pooled NEES [95 % band] | NEES in band | repairs | gated fixes | runtime (s) |",
             "|---|---|---:|---:|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|"]
    labels = _method_order(runs)
    for c in conditions:
        for label in labels:
            mine = [r for r in runs if r["condition"] == c and r["method"] == label]
            ok = [r for r in mine if not r["failed"]]
            if not mine:
                continue
            if not ok:
                lines.append(f"| {c} | {label} | {len(mine)} | {len(mine)} / {len(mine)} |" + " - |" * 11)
                continue
            mean = lambda k: float(np.mean([r[k] for r in ok]))  # noqa: E731
            me = np.mean([r["me"] for r in ok], axis=0)
            rm = np.sqrt(np.mean(np.square([r["rmse"] for r in ok]), axis=0))  # RMSE over the pooled seeds
            head = [abs(r["heading_final_deg"]) for r in ok]
            lines.append(
                f"| {c} | {label} | {len(mine)} | {sum(r['failed'] for r in mine)} / {sum(r['diverged'] for r in mine)} | "
                f"{me[0]:.4f} / {me[1]:.4f} / {me[2]:.4f} | {rm[0]:.4f} / {rm[1]:.4f} / {rm[2]:.4f} | {mean('att_mean_deg'):.3f} | "
                f"{mean('att_settled_mean_deg'):.3f} / {max(r['att_settled_max_deg'] for r in ok):.3f} | "
                f"{np.mean(head):.3f} / {max(head):.3f} | "
                f"{max(r['max_3d_settled'] for r in ok):.3f} | {_pooled_nees(ok)} | {sum(r['nees_inside'] for r in ok)}/{len(ok)} | "
                f"{sum(r['repairs'] for r in ok)} | {sum(r['gated'].get('fiducial', 0) for r in ok)} | {mean('runtime_s'):.1f} |")
    return "\n".join(lines)


def paired_markdown(runs: list[dict], conditions: list[str]) -> str:
    """Per seed and spread (alpha, beta, kappa): ME Up, 3D RMSE and settled attitude error of Algorithm 1
    and the vector baseline at the same spread, and vector minus manifold."""
    lines = ["| Condition | seed | ME E/N/U manifold (m) | ME E/N/U vector (m) | RMSE 3D manifold / vector (m) | "
             "att. after settle manifold / vector (deg) | NEES manifold / vector | d ME Up (mm) | d RMSE 3D (mm) |",
             "|---|---:|---|---|---|---|---|---:|---:|"]
    for spread in sorted(dict.fromkeys(spread_of(r) for r in runs)):
        suffix = spread_suffix(*spread)
        labels = [METHODS["paper"][0] + suffix, METHODS["vector"][0] + suffix]
        for c in conditions:
            for seed in dict.fromkeys(r["seed"] for r in runs if r["condition"] == c):
                pair = {r["method"]: r for r in runs if r["condition"] == c and r["seed"] == seed}
                if labels[0] not in pair or labels[1] not in pair:
                    continue
                a, b = pair[labels[0]], pair[labels[1]]
                c_label = c + suffix
                if a["failed"] or b["failed"]:
                    lines.append(f"| {c_label} | {seed} | {'failed' if a['failed'] else '-'} | {'failed' if b['failed'] else '-'} | | | | | |")
                    continue
                f = lambda me: " / ".join(f"{v:.4f}" for v in me)  # noqa: E731
                lines.append(
                    f"| {c_label} | {seed} | {f(a['me'])} | {f(b['me'])} | {a['rmse_3d']:.4f} / {b['rmse_3d']:.4f} | "
                    f"{a['att_settled_mean_deg']:.3f} / {b['att_settled_mean_deg']:.3f} | {a['nees']:.2f} / {b['nees']:.2f} | "
                    f"{1000 * (b['me'][2] - a['me'][2]):+.1f} | {1000 * (b['rmse_3d'] - a['rmse_3d']):+.1f} |")
    return "\n".join(lines)


PEER_METHODS = {"manifold": "manifold (unscented covariance)", "paper": "manifold (Alg. 1 covariance)", "vector": "vector (filterpy)"}


def peer_study(data: Path, degrees: list[float], draws: int, steps: int | None) -> list[dict]:
    """The peer-problem runs (module docstring)."""
    from fgloc.estimation.ukf import inertial_navigation as ins
    from fgloc.estimation.ukf.core import PropagatedCovariance

    runs = []
    for path in sorted(data.glob("seed*.npz")):
        arrays = dict(np.load(path))
        base = ins.Problem.from_arrays(arrays)
        truth = (arrays["Rots"], arrays["vs"], arrays["ps"])
        seed = int(path.stem[len("seed"):])
        for deg in degrees:
            for draw in range(draws):
                axis = np.random.default_rng(1000 * seed + draw).normal(size=3)
                rotation = np.radians(deg) * axis / np.linalg.norm(axis)
                # sigma deg / sqrt(3) per axis: an error of that size is a typical draw (E|e|^2 = 3 sigma^2)
                problem = ins.with_initial_error(base, arrays["Rots"][0], rotation, float(np.radians(deg) / np.sqrt(3.0)))
                ut = UnscentedParameters(alpha=problem.alpha[0])
                for key in PEER_METHODS:
                    record = {"seed": seed, "initial_error_deg": deg, "draw": draw, "method_key": key, "method": PEER_METHODS[key]}
                    try:
                        if key == "vector":
                            run = ins.replay_vector(problem, ut, steps)
                        else:
                            covariance = PropagatedCovariance.ALGORITHM1 if key == "paper" else PropagatedCovariance.UNSCENTED
                            run = ins.replay(problem, replace(ut, covariance=covariance), steps)
                        n = len(run.vs)
                        c = ins.consistency(run.Rots, run.vs, run.ps, run.Ps, *truth)
                        tail = slice(2 * n // 3, n)
                        c_tail = ins.consistency(run.Rots[tail], run.vs[tail], run.ps[tail], run.Ps[tail],
                                                 *(t[:n][tail] for t in truth))
                        e = ins.peer_error(run.Rots[-1:], run.vs[-1:], run.ps[-1:], *(t[n - 1:n] for t in truth))[0]
                        finite = bool(np.all(np.isfinite(run.ps)) and np.all(np.isfinite(run.Ps)))
                        record.update({"failed": not finite, "nees_attitude": c.nees_attitude, "nees_position": c.nees_position,
                                       "rmse_attitude_deg": c.rmse_attitude_deg, "rmse_position_m": c.rmse_position_m,
                                       "rmse_attitude_deg_last_third": c_tail.rmse_attitude_deg,
                                       "rmse_position_m_last_third": c_tail.rmse_position_m,
                                       "final_attitude_deg": float(np.degrees(np.linalg.norm(e[:3]))),
                                       "final_position_m": float(np.linalg.norm(e[6:])), "seconds_per_step": run.seconds_per_step})
                    except Exception as error:  # a failure is a result here
                        record.update({"failed": True, "error": f"{type(error).__name__}: {error}"})
                    runs.append(record)
                    text = (f"NEES {record['nees_attitude']:.2f}/{record['nees_position']:.2f} RMSE {record['rmse_attitude_deg']:.2f} deg "
                            f"{record['rmse_position_m']:.3f} m, last third {record['rmse_attitude_deg_last_third']:.2f} deg "
                            f"{record['rmse_position_m_last_third']:.3f} m") if not record["failed"] else record.get("error", "non-finite")
                    print(f"peer seed {seed} {deg:g} deg draw {draw} {key:>8}: {text}", flush=True)
    return runs


def peer_markdown(runs: list[dict]) -> str:
    """Means over the runs of each initial error and method."""
    lines = ["| initial error (deg) | method | runs | failed | NEES att. / pos. | RMSE att. (deg) / pos. (m) | "
             "last third att. / pos. | final att. (deg) / pos. (m) |", "|---:|---|---:|---:|---|---|---|---|"]
    for deg in dict.fromkeys(r["initial_error_deg"] for r in runs):
        for key, label in PEER_METHODS.items():
            mine = [r for r in runs if r["initial_error_deg"] == deg and r["method_key"] == key]
            ok = [r for r in mine if not r["failed"]]
            if not mine:
                continue
            m = lambda k: float(np.mean([r[k] for r in ok])) if ok else float("nan")  # noqa: E731
            lines.append(f"| {deg:g} | {label} | {len(mine)} | {len(mine) - len(ok)} | {m('nees_attitude'):.2f} / {m('nees_position'):.2f} | "
                         f"{m('rmse_attitude_deg'):.2f} / {m('rmse_position_m'):.3f} | {m('rmse_attitude_deg_last_third'):.2f} / "
                         f"{m('rmse_position_m_last_third'):.3f} | {m('final_attitude_deg'):.2f} / {m('final_position_m'):.3f} |")
    return "\n".join(lines)


def _run_peer(args) -> None:
    runs = peer_study(args.peer, args.peer_errors_deg, args.peer_draws, args.peer_steps)
    out = {"problem": "UKF-M inertial_navigation", "data": args.peer.name, "initial_errors_deg": args.peer_errors_deg,
           "draws": args.peer_draws, "steps": args.peer_steps, "runs": runs, "provenance": provenance()}
    args.peer_out.parent.mkdir(parents=True, exist_ok=True)
    args.peer_out.write_text(json.dumps(out, indent=1, default=float))
    print(peer_markdown(runs))
    print(f"\n-> {args.peer_out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", nargs="+", type=int, default=[3, 11, 12, 13, 21])
    parser.add_argument("--duration", type=float, default=None, help="flight length (s); default: flight3's 103 s")
    parser.add_argument("--settle", type=float, default=10.0, help="scoring starts this long after the first fix (s)")
    parser.add_argument("--diverge", type=float, default=0.5, help="max 3D error after settling that counts as diverged (m)")
    parser.add_argument("--initial-error-deg", type=float, default=30.0)
    parser.add_argument("--conditions", nargs="+", default=list(SCENARIO_OF), choices=list(SCENARIO_OF))
    parser.add_argument("--methods", nargs="+", default=DEFAULT_METHODS, choices=list(METHODS))
    parser.add_argument("--alpha", type=float, default=_DEFAULT_UT.alpha,
                        help="UT spread alpha for every method of the run (default %(default)s)")
    parser.add_argument("--beta", type=float, default=_DEFAULT_UT.beta, help="UT beta (default %(default)s)")
    parser.add_argument("--kappa", type=float, default=_DEFAULT_UT.kappa, help="UT kappa (default %(default)s)")
    parser.add_argument("--merge", nargs="+", type=Path, default=None,
                        help="run nothing: merge the runs of --methods and --conditions in these result files (later "
                             "files replace runs of the same condition, seed and method label) into --out, print the tables")
    parser.add_argument("--update", action="store_true",
                        help="merge into the existing --out file: replace its runs of the same condition, seed and "
                             "method, keep the others (run one method without rerunning the rest)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON results (default: benchmarks/results/manifold_vs_vector.json)")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_manifold_vs_vector")
    parser.add_argument("--peer", type=Path, default=None, help="run only the peer problem on this folder of seed<s>.npz")
    parser.add_argument("--peer-errors-deg", nargs="+", type=float, default=[10.0, 45.0])
    parser.add_argument("--peer-draws", type=int, default=3, help="initial-error axes per seed and size")
    parser.add_argument("--peer-steps", type=int, default=None, help="cut the peer runs to this many steps")
    parser.add_argument("--peer-out", type=Path, default=RESULTS.with_name("manifold_vs_vector_peer.json"))
    args = parser.parse_args()
    if args.peer is not None:
        _run_peer(args)
        return
    if args.merge:
        _merge(args.merge, args.out, args.methods, args.conditions)
        return
    spread = {"alpha": args.alpha, "beta": args.beta, "kappa": args.kappa}
    suffix = spread_suffix(args.alpha, args.beta, args.kappa)
    runs = []
    for condition in args.conditions:
        for seed in args.seeds:
            flight = _flight(args.cache, SCENARIO_OF[condition], seed, args.duration)
            # One set of UT parameters for every method: the vector baseline reads options.unscented.
            # One state too: the paper's (the vector baseline has no time-offset state).
            options = FilterOptions(unscented=replace(FilterOptions().unscented, **spread), time_offset_state=False)
            if "initial" in condition:
                options = replace(options, initial_attitude_error=initial_error(seed, args.initial_error_deg),
                                  initial_attitude_sigma=float(np.radians(args.initial_error_deg)))
            for key in args.methods:
                label, method, unscented = METHODS[key]
                label = label + suffix
                record = {"condition": condition, "seed": seed, "method": label, "method_key": key, **spread}
                run_options = options if unscented is None else replace(options, unscented=replace(unscented, **spread))
                try:
                    record.update(score(run_filter(flight, method, run_options), flight, args.settle, args.diverge))
                except Exception as error:  # a failure is a result here, not a crash of the benchmark
                    record.update({"failed": True, "diverged": True, "error": f"{type(error).__name__}: {error}",
                                   "traceback": traceback.format_exc(limit=3)})
                runs.append(record)
                r = record
                text = (f"ME {np.round(r['me'], 4)} heading {r['heading_initial_deg']:.1f} -> {r['heading_final_deg']:.2f} deg att {r['att_settled_mean_deg']:.3f}/{r['att_settled_max_deg']:.3f} deg "
                        f"NEES {r['nees']:.2f} max3D {r['max_3d_settled']:.3f} ({r['runtime_s']:.1f} s)") if not r["failed"] else r.get("error", "non-finite")
                print(f"{condition:>17} seed {seed:>3} {label:>36}: {text}", flush=True)
    previous = None
    if args.update and args.out.is_file():
        previous = json.loads(args.out.read_text())
        mine = {(r["condition"], r["seed"], r["method"]) for r in runs}
        runs = [r for r in previous["runs"] if (r["condition"], r["seed"], r["method"]) not in mine] + runs
        args.methods = list(dict.fromkeys(previous.get("methods", []) + args.methods))
        args.conditions = list(dict.fromkeys(previous.get("conditions", []) + args.conditions))
        args.seeds = sorted(set(previous.get("seeds", [])) | set(args.seeds))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"settle_s": args.settle, "diverge_m": args.diverge, "duration_s": args.duration,
                                   "initial_error_deg": args.initial_error_deg, "degraded_scenario": DEGRADED.name,
                                   "no_heading_scenario": NO_HEADING.name, "methods": args.methods,
                                   "conditions": args.conditions, "seeds": args.seeds, "runs": runs,
                                   "provenance": provenance(previous.get("provenance") if previous else None)},
                                  indent=1, default=float))
    print(f"\nManifold vs vector-space UKF, flight3 (agile), seeds {args.seeds}; scored after {args.settle:g} s\n")
    print(summary_markdown(runs, args.conditions))
    print("\nPer seed, Algorithm 1 against the vector baseline (d = vector minus manifold; positive = manifold better)\n")
    print(paired_markdown(runs, args.conditions))
    print(f"\n-> {args.out}")


def _merge(parts: list[Path], out: Path, methods: list[str], conditions: list[str]) -> None:
    """Merge the runs of ``methods`` (keys) and ``conditions`` in result files (the runs of later files
    replace those of the same condition, seed and method label), write ``out`` with the first file's
    settings and the union of the kept methods/conditions/seeds."""
    merged: dict = {}
    runs: dict = {}
    for part in parts:
        data = json.loads(part.read_text())
        if not merged:
            merged = {k: v for k, v in data.items() if k not in ("runs", "methods", "conditions", "seeds", "commit")}
        kept = [r for r in data["runs"] if r.get("method_key") in methods and r["condition"] in conditions]
        for k, field in (("methods", "method_key"), ("conditions", "condition")):
            merged[k] = list(dict.fromkeys(merged.get(k, []) + [r[field] for r in kept]))
        merged["seeds"] = sorted(set(merged.get("seeds", [])) | {r["seed"] for r in kept})
        merged.setdefault("parts", []).append({"file": part.name, "commit": data.get("commit"), "provenance": data.get("provenance")})
        for r in kept:
            runs[(r["condition"], r["seed"], r["method"])] = r
    merged["runs"] = list(runs.values())
    merged["provenance"] = provenance()  # of the merge; each part's own is in "parts"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(merged, indent=1, default=float))
    conditions = [c for c in SCENARIO_OF if c in merged["conditions"]]
    print(summary_markdown(merged["runs"], conditions))
    print("\nPer seed, Algorithm 1 against the vector baseline at the same spread (d = vector minus manifold)\n")
    print(paired_markdown(merged["runs"], conditions))
    print(f"\n-> {out}")


if __name__ == "__main__":
    main()
