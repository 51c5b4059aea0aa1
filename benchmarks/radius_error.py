"""Is the error both rings of a marker share a constant of the flight or a process in time?

On the cached GoPro renders of ``fix_consistency.py`` (``--duration 30 --video gopro``), the vision's
ring radii against the renderer's truth conics of the same (frame, marker, ring), unoccluded rings
only. The radius is sqrt(a b) of the ellipse (px); its error is taken relative (measured / true - 1,
the apparent scale error that moves a fix along its line of sight by the same fraction) and in px.

Per (flight, seed, marker) and ring, and for the marker's **common** scale error (the mean of its
two rings' relative errors in frames where both are seen, the part a two-ring fix cannot see in the
rings' disagreement):

* the constant of the flight (the mean) against the time-varying part (the standard deviation
  about it), and the time-varying part's Gauss-Markov fit: lag-one correlation of consecutive frames
  -> correlation time ``-dt / ln rho``, and the rho of 1 s (what a first-order process predicts
  against what is measured);
* the share of the time-varying part both rings share (correlation of the outer and inner ring's
  relative errors about their means).

Then, over the cases: the spread of the per-flight constant between flights, seeds and markers (a
pre-flight calibration removes what repeats; a per-flight constant state what does not). Prints a
Markdown table and writes ``benchmarks/results/radius_error.json``.

    .venv/bin/python benchmarks/radius_error.py [--cases flight1:8887 ...] [--cache DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from fgloc.base.atomic import atomic_write_text  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "radius_error.json"
CASES = [f"{f}:{s}" for f in ("flight1", "flight2", "flight3") for s in (8887, 8888, 8889)]


def radii(matrices: np.ndarray) -> np.ndarray:
    """sqrt(a b) (px) of each conic (N, 3, 3); NaN where it is no ellipse."""
    C = matrices / np.where(np.trace(matrices[:, :2, :2], axis1=1, axis2=2) < 0, -1.0, 1.0)[:, None, None]
    A = C[:, :2, :2]
    det = np.linalg.det(A)
    ok = det > 0
    out = np.full(len(C), np.nan)
    centre = -np.linalg.solve(A[ok], C[ok, :2, 2][..., None])[..., 0]
    f = C[ok, 2, 2] + np.einsum("ni,ni->n", C[ok, :2, 2], centre)
    # semi-axes a, b = sqrt(-f / lambda_i): a b = -f / sqrt(det A)
    product = -f / np.sqrt(det[ok])
    out[ok] = np.sqrt(np.where(product > 0, product, np.nan))
    return out


def gauss_markov(t: np.ndarray, x: np.ndarray, frame_dt: float) -> dict:
    """Constant (mean), time-varying sigma about it, the lag-one rho of consecutive frames and the
    correlation time it implies, and rho at 1 s measured against the first-order prediction."""
    mean = float(np.mean(x))
    r = x - mean
    sigma = float(np.std(r))
    steps = np.round(np.diff(t) / frame_dt).astype(int)
    one = steps == 1
    rho1 = float(np.corrcoef(r[:-1][one], r[1:][one])[0, 1]) if one.sum() > 10 else float("nan")
    tau = float(-frame_dt / np.log(rho1)) if 0 < rho1 < 1 else float("inf") if rho1 >= 1 else 0.0
    # rho at 1 s, measured: pairs exactly 1 s apart on the frame grid
    k = int(round(1.0 / frame_dt))
    index = np.round((t - t[0]) / frame_dt).astype(int)
    position = {v: i for i, v in enumerate(index)}
    pairs = [(i, position[v + k]) for i, v in enumerate(index) if v + k in position]
    rho_1s = float(np.corrcoef(r[[a for a, _ in pairs]], r[[b for _, b in pairs]])[0, 1]) if len(pairs) > 10 else float("nan")
    return {"n": int(len(x)), "constant": mean, "sigma": sigma, "rho_frame": rho1, "correlation_time_s": tau,
            "rho_1s": rho_1s, "rho_1s_first_order": float(rho1**k) if np.isfinite(rho1) and rho1 > 0 else float("nan")}


def measure(directory: Path) -> dict:
    from fgloc.base.flight import TRUTH_CONICS_CSV, load_flight, read_conics

    flight = load_flight(directory)
    conics, truth = flight.conics, read_conics(directory / TRUTH_CONICS_CSV)
    frame_dt = 1.0 / flight.config.camera.fps
    index = {(int(f), int(m), str(r)): k for k, (f, m, r) in enumerate(zip(truth.frame, truth.marker, truth.ring))}
    measured, true = radii(conics.matrices()), radii(truth.matrices())
    rows: dict[tuple[int, str], dict[int, tuple[float, float, float]]] = {}
    for k in range(len(conics.frame)):
        j = index.get((int(conics.frame[k]), int(conics.marker[k]), str(conics.ring[k])))
        if j is None or truth.score[j] < 0.999 or not np.isfinite(measured[k] + true[j]):
            continue
        rows.setdefault((int(conics.marker[k]), str(conics.ring[k])), {})[int(conics.frame[k])] = (
            float(conics.t[k]), measured[k] / true[j] - 1.0, measured[k] - true[j])
    out = {}
    for marker in sorted({m for m, _ in rows}):
        entry = {}
        for ring in ("outer", "inner"):
            series = rows.get((marker, ring), {})
            if len(series) < 30:
                continue
            a = np.array([series[f] for f in sorted(series)])
            entry[ring] = {**gauss_markov(a[:, 0], a[:, 1], frame_dt), "constant_px": float(np.mean(a[:, 2])),
                           "sigma_px": float(np.std(a[:, 2]))}
        both = sorted(set(rows.get((marker, "outer"), {})) & set(rows.get((marker, "inner"), {})))
        if len(both) >= 30:
            o = np.array([rows[(marker, "outer")][f] for f in both])
            i = np.array([rows[(marker, "inner")][f] for f in both])
            common = 0.5 * (o[:, 1] + i[:, 1])
            entry["common"] = gauss_markov(o[:, 0], common, frame_dt)
            entry["common"]["ring_correlation"] = float(np.corrcoef(o[:, 1] - o[:, 1].mean(), i[:, 1] - i[:, 1].mean())[0, 1])
            entry["common"]["difference_sigma"] = float(np.std(0.5 * (o[:, 1] - i[:, 1])))
        out[str(marker)] = entry
    return out


def summary(cases: dict) -> dict:
    """Over all (case, marker): the per-flight constants' mean and spread (what a calibration would
    remove, what stays for a per-flight state) against the time-varying sigma, per ring and common."""
    out = {}
    for part in ("outer", "inner", "common"):
        values = [m[part] for c in cases.values() for m in c.values() if part in m]
        if not values:
            continue
        constants = np.array([v["constant"] for v in values])
        out[part] = {"cases": len(values), "constant_mean": float(constants.mean()), "constant_spread": float(constants.std(ddof=1)),
                     "constant_rms": float(np.sqrt(np.mean(constants**2))),
                     "time_varying_sigma_rms": float(np.sqrt(np.mean([v["sigma"] ** 2 for v in values]))),
                     "correlation_time_s_median": float(np.median([v["correlation_time_s"] for v in values])),
                     "rho_1s_median": float(np.median([v["rho_1s"] for v in values])),
                     "rho_1s_first_order_median": float(np.median([v["rho_1s_first_order"] for v in values]))}
        if part == "common":
            out[part]["ring_correlation_median"] = float(np.median([v["ring_correlation"] for v in values]))
    return out


def markdown(cases: dict, total: dict) -> str:
    lines = ["| case | marker | part | constant % | time-varying sigma % | rho frame | corr. time s | rho 1 s (first order) | rings' correlation |",
             "|---|---:|---|---:|---:|---:|---:|---|---:|"]
    for case, markers in cases.items():
        for marker, entry in markers.items():
            for part, v in entry.items():
                lines.append(f"| {case} | {marker} | {part} | {100 * v['constant']:+.3f} | {100 * v['sigma']:.3f} | {v['rho_frame']:.2f} | "
                             f"{v['correlation_time_s']:.2f} | {v['rho_1s']:.2f} ({v['rho_1s_first_order']:.2f}) | "
                             f"{v['ring_correlation']:.2f} |" if part == "common" else
                             f"| {case} | {marker} | {part} | {100 * v['constant']:+.3f} | {100 * v['sigma']:.3f} | {v['rho_frame']:.2f} | "
                             f"{v['correlation_time_s']:.2f} | {v['rho_1s']:.2f} ({v['rho_1s_first_order']:.2f}) | |")
    lines += ["", "| part | (case, marker) | constant mean % | constant spread % | time-varying sigma % | corr. time s (median) | rho 1 s (first order) |",
              "|---|---:|---:|---:|---:|---:|---|"]
    for part, v in total.items():
        lines.append(f"| {part} | {v['cases']} | {100 * v['constant_mean']:+.3f} | {100 * v['constant_spread']:.3f} | "
                     f"{100 * v['time_varying_sigma_rms']:.3f} | {v['correlation_time_s_median']:.2f} | "
                     f"{v['rho_1s_median']:.2f} ({v['rho_1s_first_order_median']:.2f}) |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=CASES, help="flight:seed of the cached 30 s GoPro renders")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_fix_consistency")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    started = provenance()
    cases = {}
    for case in args.cases:
        name, seed = case.split(":")
        directory = args.cache / f"{name}_seed{seed}_30s_gopro"
        if not (directory / "conics.csv").is_file():
            print(f"{case}: no cached render with video conics in {directory}, skipped", flush=True)
            continue
        cases[case] = measure(directory)
    total = summary(cases)
    print(markdown(cases, total))
    atomic_write_text(args.out, json.dumps({"cases": cases, "summary": total, "provenance": started}, indent=1))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
