"""What error do both rings of a marker share in images: a constant of the flight, or a process?

On the cached 30 s GoPro renders of ``fix_consistency.py`` (``--duration 30 --video gopro``), against
the renderer's truth, per (flight, seed, marker):

* **conics**: each ring's relative error of the semi-major and semi-minor axis and of sqrt(a b)
  against the truth conic of the same (frame, marker, ring), unoccluded rings only: the flight's
  constant (mean) and the spread about it;
* **fixes** (two-ring fixes of the estimators' front end): the relative range error
  ``s = (error . u) / range`` (u the true line of sight), what one apparent-scale error of the
  marker's rings does to the fix. Its flight constant, its spread about it, the autocorrelation at
  lags of 1-60 frames, and a first-order Gauss-Markov fit of the slow part: ``rho(lag) = w
  exp(-lag / tau)`` fitted to lags of 3-30 frames (the white part drops out after lag 0), slow sigma
  ``sqrt(w) * spread``; the correlation of the two markers' 1 s means (a camera-wide part);
* **which part moves the parameters** (``--oracle``): the batch smoother fed fixes made from the
  truth plus one part of the measured range error (the flight constant, the 1 s means about it, the
  rest), the parameters' z-scores against the video's own fixes: a part that leaves them within
  2 sigma needs no model, the part that moves them is what a state must explain.

The constant decides for a pre-flight calibration (what repeats over flights and markers), the
slow part for a Gauss-Markov state. Prints Markdown tables and writes ``benchmarks/results/radius_error.json``.

    .venv/bin/python benchmarks/radius_error.py [--cases flight1:8887 ...] [--oracle] [--cache DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from fgloc.base.atomic import atomic_write_text  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "radius_error.json"
CASES = [f"{f}:{s}" for f in ("flight1", "flight2", "flight3") for s in (8887, 8888, 8889)]
LAGS = (1, 2, 3, 6, 15, 30, 60)  # frames
FIT_LAGS = (3, 6, 15, 30)
PARAMETERS = ("rope_length", "dt_x", "dt_y", "dt_z")
DURATION = 30.0  # s, the renders fix_consistency.py caches for the cases


def semi_axes(matrices: np.ndarray) -> np.ndarray:
    """Semi-major and semi-minor axis (px) of each conic (N, 3, 3) -> (N, 2); NaN where no ellipse."""
    C = matrices * np.where(np.trace(matrices[:, :2, :2], axis1=1, axis2=2) < 0, -1.0, 1.0)[:, None, None]
    A = C[:, :2, :2]
    out = np.full((len(C), 2), np.nan)
    ok = np.linalg.det(A) > 0
    centre = -np.linalg.solve(A[ok], C[ok, :2, 2][..., None])[..., 0]
    f = C[ok, 2, 2] + np.einsum("ni,ni->n", C[ok, :2, 2], centre)
    lam = np.linalg.eigvalsh(A[ok])  # ascending: the major axis first
    with np.errstate(invalid="ignore"):
        out[ok] = np.sqrt(-f[:, None] / lam)
    return out


def axis_errors(conics, truth) -> dict:
    """Per marker and ring: the flight constant and spread of the relative semi-axis errors."""
    index = {(int(f), int(m), str(r)): k for k, (f, m, r) in enumerate(zip(truth.frame, truth.marker, truth.ring))}
    measured, true = semi_axes(conics.matrices()), semi_axes(truth.matrices())
    rows: dict[str, list] = {}
    for k in range(len(conics.frame)):
        j = index.get((int(conics.frame[k]), int(conics.marker[k]), str(conics.ring[k])))
        if j is None or truth.score[j] < 0.999 or not np.all(np.isfinite(measured[k])) or not np.all(np.isfinite(true[j])):
            continue
        major, minor = measured[k] / true[j] - 1.0
        root = np.sqrt(measured[k].prod() / true[j].prod()) - 1.0
        rows.setdefault(f"{int(conics.marker[k])} {conics.ring[k]}", []).append((major, minor, root))
    out = {}
    for key, values in sorted(rows.items()):
        a = np.array(values)
        out[key] = {"n": len(a), **{f"{name}_constant": float(a[:, i].mean()) for i, name in enumerate(("major", "minor", "sqrt_ab"))},
                    **{f"{name}_spread": float(a[:, i].std()) for i, name in enumerate(("major", "minor", "sqrt_ab"))}}
    return out


def autocorrelation(frames: np.ndarray, x: np.ndarray, lag: int) -> float:
    """Autocorrelation of ``x`` (about its mean) between samples ``lag`` frames apart."""
    r = x - x.mean()
    position = {int(v): i for i, v in enumerate(frames)}
    pairs = np.array([(i, position[int(v) + lag]) for i, v in enumerate(frames) if int(v) + lag in position]).reshape(-1, 2)
    return float(np.mean(r[pairs[:, 0]] * r[pairs[:, 1]]) / r.var()) if len(pairs) > 10 else float("nan")


def gauss_markov_fit(acf: dict[int, float], frame_dt: float) -> tuple[float, float]:
    """``(w, tau)`` of ``rho(lag) = w exp(-lag dt / tau)`` fitted in log to the positive ACF values at
    :data:`FIT_LAGS` (NaN when fewer than two are positive or the fit does not decay)."""
    lags = np.array([lag for lag in FIT_LAGS if acf.get(lag, np.nan) > 0.0], dtype=float)
    if len(lags) < 2:
        return float("nan"), float("nan")
    slope, intercept = np.polyfit(lags * frame_dt, np.log([acf[int(lag)] for lag in lags]), 1)
    return (float(np.exp(intercept)), float(-1.0 / slope)) if slope < 0 else (float("nan"), float("nan"))


def range_parts(fixes, truth: np.ndarray, width: float = 1.0) -> dict:
    """Per marker, the relative range error of its two-ring fixes split into the flight constant,
    the ``width`` s means about it (slow) and the rest (fast), as arrays over all fixes (0 for
    one-ring fixes), with the error along the line of sight ``u``."""
    error = np.array([f.position_C for f in fixes]) - truth
    rng = np.linalg.norm(truth, axis=1)
    u = truth / rng[:, None]
    s = np.einsum("ni,ni->n", error, u) / rng
    marker = np.array([f.marker for f in fixes])
    two = np.array([len(f.rings) == 2 for f in fixes])
    t = np.array([f.t for f in fixes])
    constant, slow = np.zeros(len(fixes)), np.zeros(len(fixes))
    for m in np.unique(marker):
        rows = (marker == m) & two
        if not rows.any():
            continue
        constant[rows] = s[rows].mean()
        bins = np.floor(t / width).astype(int)
        for b in np.unique(bins[rows]):
            inside = rows & (bins == b)
            slow[inside] = s[inside].mean() - constant[inside]
    fast = np.where(two, s - constant - slow, 0.0)
    return {"s": s, "u": u, "range": rng, "two": two, "marker": marker, "t": t, "constant": constant, "slow": slow, "fast": fast,
            "lateral": error - (s * rng)[:, None] * u}


def fix_range_statistics(flight, parts: dict) -> dict:
    frame_dt = 1.0 / flight.config.camera.fps
    out = {}
    means = {}
    for m in np.unique(parts["marker"]):
        rows = (parts["marker"] == m) & parts["two"]
        if rows.sum() < 60:
            continue
        x, t = parts["s"][rows], parts["t"][rows]
        frames = np.round(t / frame_dt).astype(int)
        acf = {lag: autocorrelation(frames, x, lag) for lag in LAGS}
        w, tau = gauss_markov_fit(acf, frame_dt)
        spread = float(x.std())
        bins = np.floor(t).astype(int)
        means[int(m)] = {int(b): float(x[bins == b].mean()) for b in np.unique(bins) if (bins == b).sum() >= 3}
        out[str(int(m))] = {"n": int(rows.sum()), "constant": float(x.mean()), "spread": spread, "acf": {str(k): v for k, v in acf.items()},
                            "slow_share": w, "correlation_time_s": tau, "slow_sigma": float(np.sqrt(w) * spread) if np.isfinite(w) else None,
                            "one_second_rms": float(np.sqrt(np.mean(np.square(list(means[int(m)].values())))))}
    if len(means) == 2:
        a, b = means.values()
        common = sorted(set(a) & set(b))
        out["marker_correlation_1s"] = float(np.corrcoef([a[k] - np.mean(list(a.values())) for k in common],
                                                         [b[k] - np.mean(list(b.values())) for k in common])[0, 1])
    return out


@contextlib.contextmanager
def fixes_replaced(fixes):
    """The smoothers fed ``fixes`` instead of the front end's (the oracle's hybrid fixes)."""
    import fgloc.estimation.smoothing.api as api

    original = api.fiducial_fixes
    api.fiducial_fixes = lambda *args, **kwargs: fixes
    try:
        yield
    finally:
        api.fiducial_fixes = original


def oracle(flight, fixes, truth: np.ndarray, parts: dict, settle: float) -> dict:
    """Batch z-scores of :data:`PARAMETERS` (and RMSE) with fixes made from the truth plus one part
    of the measured error (module docstring)."""
    from fix_consistency import estimator_statistics

    R = (parts["range"])[:, None] * parts["u"]
    variants = {"video": np.array([f.position_C for f in fixes]) - truth, "truth": np.zeros_like(truth),
                "lateral": parts["lateral"], "range": parts["s"][:, None] * R,
                "range constant": parts["constant"][:, None] * R, "range slow (1 s)": parts["slow"][:, None] * R,
                "range fast": np.where(parts["two"], parts["fast"], 0.0)[:, None] * R}
    out = {}
    for label, error in variants.items():
        hybrid = [replace(f, position_C=truth[k] + error[k]) for k, f in enumerate(fixes)]
        with fixes_replaced(hybrid):
            stats = estimator_statistics(flight, "batch", settle)
        out[label] = {"rmse_cm": (100 * np.asarray(stats["rmse_m"])).tolist(), "z": {n: stats["z"][n] for n in PARAMETERS},
                      "error_cm": {n: 100 * stats["error_m"][n] for n in PARAMETERS}}
    return out


def measure(directory: Path, name: str, seed: int, with_oracle: bool, settle: float) -> dict:
    from fix_consistency import fix_truth
    from fgloc.base.flight import TRUTH_CONICS_CSV, load_flight, read_conics
    from fgloc.estimation.measurements import CALIBRATED_FIXES, fiducial_fixes
    from fgloc.sim import simulate

    flight = load_flight(directory)
    world = simulate(name, seed=seed, duration=DURATION).world
    fixes = fiducial_fixes(flight, CALIBRATED_FIXES)
    truth = fix_truth(world, fixes)
    parts = range_parts(fixes, truth)
    out = {"conics": axis_errors(flight.conics, read_conics(directory / TRUTH_CONICS_CSV)), "fixes": fix_range_statistics(flight, parts)}
    if with_oracle:
        out["oracle"] = oracle(flight, fixes, truth, parts, settle)
    return out


def summary(cases: dict) -> dict:
    markers = [v for c in cases.values() for k, v in c["fixes"].items() if k != "marker_correlation_1s"]
    constants = np.array([m["constant"] for m in markers])
    slow = np.array([m["slow_sigma"] for m in markers if m["slow_sigma"] is not None])
    tau = np.array([m["correlation_time_s"] for m in markers if np.isfinite(m["correlation_time_s"])])
    out = {"markers": len(markers), "constant_mean": float(constants.mean()), "constant_spread": float(constants.std(ddof=1)),
           "spread_rms": float(np.sqrt(np.mean([m["spread"] ** 2 for m in markers]))),
           "slow_share_median": float(np.nanmedian([m["slow_share"] for m in markers])),
           "slow_sigma_median": float(np.median(slow)) if len(slow) else None,
           "correlation_time_s_median": float(np.median(tau)) if len(tau) else None,
           "one_second_rms": float(np.sqrt(np.mean([m["one_second_rms"] ** 2 for m in markers]))),
           "marker_correlation_1s_median": float(np.median([c["fixes"]["marker_correlation_1s"] for c in cases.values()
                                                            if "marker_correlation_1s" in c["fixes"]]))}
    oracles = [c["oracle"] for c in cases.values() if "oracle" in c]
    if oracles:
        out["oracle_within_2sigma"] = {label: float(np.mean([abs(z) <= 2.0 for o in oracles for z in o[label]["z"].values()]))
                                       for label in oracles[0]}
        out["oracle_dt_x_abs_z_mean"] = {label: float(np.mean([abs(o[label]["z"]["dt_x"]) for o in oracles])) for label in oracles[0]}
    return out


def markdown(cases: dict, total: dict) -> str:
    lines = ["| case | marker | fixes | range error constant % | spread % | acf 1 / 6 / 30 / 60 frames | slow share | corr. time s | slow sigma % | 1 s means rms % |",
             "|---|---:|---:|---:|---:|---|---:|---:|---:|---:|"]
    for case, c in cases.items():
        for marker, m in c["fixes"].items():
            if marker == "marker_correlation_1s":
                continue
            acf = " / ".join(f"{m['acf'][str(k)]:+.2f}" for k in (1, 6, 30, 60))
            slow = "-" if m["slow_sigma"] is None else f"{100 * m['slow_sigma']:.3f}"
            lines.append(f"| {case} | {marker} | {m['n']} | {100 * m['constant']:+.3f} | {100 * m['spread']:.3f} | {acf} | "
                         f"{m['slow_share']:.2f} | {m['correlation_time_s']:.2f} | {slow} | {100 * m['one_second_rms']:.3f} |")
    lines += ["", f"Over {total['markers']} (case, marker): constant {100 * total['constant_mean']:+.3f} % (spread between them "
              f"{100 * total['constant_spread']:.3f} %), spread about it {100 * total['spread_rms']:.3f} %, slow share "
              f"{total['slow_share_median']:.2f}, slow sigma {100 * (total['slow_sigma_median'] or float('nan')):.3f} %, correlation time "
              f"{total['correlation_time_s_median'] or float('nan'):.2f} s (medians), 1 s means rms {100 * total['one_second_rms']:.3f} %, "
              f"the markers' 1 s means correlated {total['marker_correlation_1s_median']:+.2f}."]
    if "oracle_within_2sigma" in total:
        lines += ["", "| batch fed truth + | parameters within 2 sigma | mean abs z of dt_x |", "|---|---:|---:|"]
        for label, share in total["oracle_within_2sigma"].items():
            lines.append(f"| {label} | {100 * share:.0f} % | {total['oracle_dt_x_abs_z_mean'][label]:.1f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=CASES, help="flight:seed of the cached 30 s GoPro renders")
    parser.add_argument("--oracle", action="store_true", help="also the batch fed truth plus each part of the error")
    parser.add_argument("--settle", type=float, default=3.0)
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_fix_consistency")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    started = provenance()
    cases = {}
    for case in args.cases:
        name, seed = case.split(":")
        directory = args.cache / f"{name}_seed{seed}_{DURATION:g}s_gopro"
        if not (directory / "conics.csv").is_file():
            print(f"{case}: no cached render with video conics in {directory}, skipped", flush=True)
            continue
        cases[case] = measure(directory, name, int(seed), args.oracle, args.settle)
        print(f"{case} done", flush=True)
    total = summary(cases)
    print(markdown(cases, total))
    atomic_write_text(args.out, json.dumps({"cases": cases, "summary": total, "provenance": started}, indent=1))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
