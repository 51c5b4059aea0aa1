"""Are the fixes' errors white? Fix errors against truth on the cached GoPro renders of
``fix_consistency.py``, binned per second: a fix covariance can be right fix by fix (NEES about 3)
while the errors move together over many frames, and then every parameter's sigma, which the
estimators shrink as if the fixes were independent, is too small.

Per (flight, seed) and conic source, first the conics themselves against the renderer's truth
conics (centre and radius errors, px, per ring and marker), then the fixes. For the fixes, per source (the conic simulator's ``conic``, the vision's ``video``), for
the two-ring fixes of each marker: the mean error and mean z (error / sigma) per camera axis, and
the **correlation ratio**: the rms of the 1 s bins' mean error over what independent errors would
give, sqrt(mean sigma^2 / fixes per bin). 1 = white; r means the bin mean is r times noisier than
white noise would make it, about r^2 fixes behaving as one.

    .venv/bin/python benchmarks/fix_error_correlation.py [--cases flight3:8887 flight3:8888 ...]
        [--cache DIR] [--bin 1.0]

Reads the flights that ``fix_consistency.py --duration 30 --video gopro`` cached (their
``conics.csv`` is the vision's of the last run); writes ``benchmarks/results/fix_error_correlation.json``.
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
from fix_consistency import SOURCES, fix_truth  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "fix_error_correlation.json"


def correlation(times: np.ndarray, errors: np.ndarray, sigmas: np.ndarray, width: float) -> dict:
    """Mean error, mean z and the correlation ratio per axis of one marker's fixes (module doc)."""
    bins = np.floor(times / width).astype(int)
    means, white = [], []
    for b in np.unique(bins):
        rows = bins == b
        if rows.sum() < 3:
            continue
        means.append(errors[rows].mean(axis=0))
        white.append(np.mean(sigmas[rows] ** 2, axis=0) / rows.sum())
    means, white = np.array(means), np.array(white)
    return {"n": int(len(times)), "bins": int(len(means)), "mean_error_mm": (1e3 * errors.mean(axis=0)).tolist(),
            "sigma_mm": (1e3 * np.sqrt(np.mean(sigmas**2, axis=0))).tolist(), "mean_z": (errors / sigmas).mean(axis=0).tolist(),
            "correlation_ratio": np.sqrt(np.mean(means**2, axis=0) / np.mean(white, axis=0)).tolist()}


def conic_correlation(conics, truth, width: float) -> dict:
    """Per ring and marker, the conics' centre (u, v) and radius sqrt(ab) errors (px) against the
    renderer's truth conics of the same (frame, marker, ring), unoccluded rings only: their rms and
    correlation ratio (the spread of the errors standing in for sigma): where in the image the
    fixes' correlated error arises."""
    from fgloc.base.geometry.conics import conic_to_ellipse

    index = {(int(f), int(m), str(r)): k for k, (f, m, r) in enumerate(zip(truth.frame, truth.marker, truth.ring))}
    measured, true = conics.matrices(), truth.matrices()
    rows: dict[str, list] = {}
    for k in range(len(conics.frame)):
        j = index.get((int(conics.frame[k]), int(conics.marker[k]), str(conics.ring[k])))
        if j is None or truth.score[j] < 0.999:
            continue
        try:
            e, g = conic_to_ellipse(measured[k]), conic_to_ellipse(true[j])
        except Exception:  # noqa: BLE001 (a degenerate conic is not an ellipse: not judged)
            continue
        rows.setdefault(f"{conics.ring[k]} {int(conics.marker[k])}", []).append(
            (float(conics.t[k]), e.center[0] - g.center[0], e.center[1] - g.center[1], np.sqrt(e.major * e.minor) - np.sqrt(g.major * g.minor)))
    out = {}
    for key, values in sorted(rows.items()):
        a = np.array(values)
        if len(a) < 30:
            continue
        errors = a[:, 1:]
        c = correlation(a[:, 0], errors, np.broadcast_to(errors.std(axis=0), errors.shape), width)
        out[key] = {"n": c["n"], "rms_px": np.sqrt(np.mean(errors**2, axis=0)).tolist(), "correlation_ratio": c["correlation_ratio"]}
    return out


def measure(cache: Path, name: str, seed: int, width: float) -> dict:
    from fgloc.base.flight import TRUTH_CONICS_CSV, load_flight, read_conics
    from fgloc.estimation.measurements import CALIBRATED_FIXES, fiducial_fixes
    from fgloc.sim import simulate

    directory = cache / f"{name}_seed{seed}_30s_gopro"
    world = simulate(name, seed=seed, duration=30.0).world
    out = {"flight": name, "seed": seed}
    truth = read_conics(directory / TRUTH_CONICS_CSV)
    for source, file in SOURCES.items():
        flight = load_flight(directory, conics_file=file)
        out[f"{source}_conics"] = conic_correlation(flight.conics, truth, width)
        fixes = fiducial_fixes(flight, CALIBRATED_FIXES)
        error = np.array([f.position_C for f in fixes]) - fix_truth(world, fixes)
        sigma = np.sqrt(np.array([np.diag(f.covariance_C) for f in fixes]))
        t = np.array([f.t for f in fixes])
        marker = np.array([f.marker for f in fixes])
        two = np.array([len(f.rings) == 2 for f in fixes])
        out[source] = {str(m): correlation(t[(marker == m) & two], error[(marker == m) & two], sigma[(marker == m) & two], width)
                       for m in np.unique(marker) if ((marker == m) & two).sum() >= 30}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=["flight1:8887", "flight2:8887", "flight3:8887", "flight3:8888"],
                        help="flight:seed of cached 30 s GoPro renders")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_fix_consistency")
    parser.add_argument("--bin", type=float, default=1.0, help="bin width (s)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    rows = []
    print("| flight | source | marker | fixes | mean error x/y/z (mm) | sigma x/y/z (mm) | mean z x/y/z | correlation ratio x/y/z |")
    print("|---|---|---:|---:|---|---|---|---|")
    for case in args.cases:
        name, seed = case.split(":")
        row = measure(args.cache, name, int(seed), args.bin)
        rows.append(row)
        for source in SOURCES:
            for marker, c in row[source].items():
                print(f"| {name} seed {seed} | {source} | {marker} | {c['n']} | " + " / ".join(f"{v:+.2f}" for v in c["mean_error_mm"])
                      + " | " + " / ".join(f"{v:.2f}" for v in c["sigma_mm"]) + " | " + " / ".join(f"{v:+.2f}" for v in c["mean_z"])
                      + " | " + " / ".join(f"{v:.1f}" for v in c["correlation_ratio"]) + " |", flush=True)
    print("\n| flight | conics | ring marker | conics | rms centre u / v, radius (px) | correlation ratio u / v / radius |")
    print("|---|---|---|---:|---|---|")
    for row in rows:
        for source in SOURCES:
            for key, c in row[f"{source}_conics"].items():
                print(f"| {row['flight']} seed {row['seed']} | {source} | {key} | {c['n']} | " + " / ".join(f"{v:.3f}" for v in c["rms_px"])
                      + " | " + " / ".join(f"{v:.1f}" for v in c["correlation_ratio"]) + " |")
    atomic_write_text(args.out, json.dumps({"bin_s": args.bin, "rows": rows, "provenance": provenance()}, indent=1))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
