"""What is achievable for the UKF's parameters: the Cramer-Rao bound of rope length, dt and t_F.

For each flight and seed: the batch graph's Cramer-Rao bound (:func:`fgloc.estimation.smoothing.cramer_rao_bound`,
the same physics plus IMU biases, the residual camera time offset and the UAV's correlated position
error as unknowns, linearised at the truth) on the flight truncated to its first ``--at`` seconds of
vision (the last keyframe's sigma = the filtering bound at that time) and on the whole flight (the
last keyframe's sigma = the filtering bound at the end), next to the UKF's reported sigma and error
at the same two times. The parameters' random walks are the UKF's (``FilterOptions``, 0: the truth is
constant), at least ``RIG_WALK_FLOOR``. The graph's fixes are the smoother's
(``SmootherOptions.measurements`` = the UKF's ``CALIBRATED_FIXES``, plus the graph's estimated vision floor); the
priors are flight.yaml's (:class:`fgloc.base.flight.Priors`), and the rope constraint the flight's rope
(:func:`fgloc.estimation.measurements.rope.rope_constraint_sigma`), as the UKF's and the smoothers' are.

    .venv/bin/python benchmarks/bound_ukf.py [--flights flight1 flight2 flight3] [--seeds default 11 12 13]
        [--cache DIR] [--at 30] [--no-ukf]

Writes ``benchmarks/results/ukf_bound.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fgloc.base.atomic import atomic_write_text  # noqa: E402
from fgloc.base.flight import Flight  # noqa: E402
from fgloc.estimation.smoothing.options import RIG_WALK_FLOOR  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = ROOT / "benchmarks" / "results" / "ukf_bound.json"


def _flight(cache: Path, scenario: str, seed: str) -> Flight:
    from flight_cache import cached_flight

    return cached_flight(cache / f"{scenario}_seed{seed}", scenario, None if seed == "default" else int(seed))


def truncate(flight: Flight, t_end: float) -> Flight:
    """The same flight with every series cut at ``t_end`` (s): the data a causal filter has seen."""
    def cut(series, names):
        keep = series.t <= t_end
        fields = {name: (getattr(series, name)[keep] if getattr(series, name) is not None else None) for name in names}
        return replace(series, t=series.t[keep], **fields)

    master = cut(flight.master, ["position", "quaternion"])
    master = replace(master, std={k: v[flight.master.t <= t_end] for k, v in flight.master.std.items()})
    truth = None
    if flight.truth is not None:
        keep = flight.truth.t <= t_end
        truth = replace(flight.truth, t=flight.truth.t[keep], position=flight.truth.position[keep],
                        quaternion=flight.truth.quaternion[keep],
                        velocity=None if flight.truth.velocity is None else flight.truth.velocity[keep],
                        columns={k: v[keep] for k, v in flight.truth.columns.items()},
                        std={k: v[keep] for k, v in flight.truth.std.items()})
    frames = None
    if flight.frames is not None:
        keep = flight.frames.t <= t_end
        frames = replace(flight.frames, frame=flight.frames.frame[keep], t=flight.frames.t[keep],
                         file=None if flight.frames.file is None else [f for f, k in zip(flight.frames.file, keep) if k])
    conics = flight.conics.select(flight.conics.t <= t_end) if flight.conics is not None else None
    return replace(flight, master=master, imu=cut(flight.imu, ["gyro", "accel"]), ahrs=cut(flight.ahrs, ["quaternion"]),
                   frames=frames, conics=conics, truth=truth)


PARAMETERS = ["rope_length", "dt_x", "dt_y", "dt_z"]
# RIG_WALK_FLOOR (1e-5; ukf_bound.json was written at 1e-6): flight3 15 s, seed 3: the bound of l,
# dt, t_F at 1e-6 and 1e-5 agree to 0.001 cm (by hand, session 8); at 0 the banded Cholesky fails.


def _tf_names(flight: Flight) -> list[str]:
    return [f"tf{m.id}_{a}" for m in flight.config.markers for a in "xyz"]


def _at(trajectory, t: float) -> int:
    return int(np.clip(np.searchsorted(trajectory.t, t, side="right") - 1, 0, len(trajectory.t) - 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", nargs="+", default=["flight1", "flight2", "flight3"])
    parser.add_argument("--seeds", nargs="+", default=["default", "11", "12", "13"])
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fgloc_accuracy_ukf")
    parser.add_argument("--at", type=float, default=30.0, help="s after the first fix")
    parser.add_argument("--no-ukf", action="store_true")
    args = parser.parse_args()
    from fgloc.estimation.measurements import fiducial_fixes
    from fgloc.estimation.smoothing import SmootherOptions, cramer_rao_bound
    from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter

    ukf_options = FilterOptions()
    # The graph holds a parameter per keyframe tied by its walk: a zero walk (the UKF's constant rig)
    # makes its normal equations singular, RIG_WALK_FLOOR keeps them solvable and the bound unchanged.
    smoother_options = SmootherOptions(rope_sigma=None, rope_walk=max(ukf_options.rope_density, RIG_WALK_FLOOR), offset_walk=max(ukf_options.dt_density, RIG_WALK_FLOOR),
                                       marker_walk=max(ukf_options.tf_density, RIG_WALK_FLOOR))
    runs = []
    for scenario in args.flights:
        for seed in args.seeds:
            flight = _flight(args.cache, scenario, seed)
            t0 = fiducial_fixes(flight)[0].t
            t_mid = t0 + args.at
            names = PARAMETERS + _tf_names(flight)
            record = {"flight": scenario, "seed": flight.config.metadata.get("seed", seed), "t_first_fix": t0, "t_mid": t_mid}
            for label, data in (("mid", truncate(flight, t_mid)), ("end", flight)):
                bound = cramer_rao_bound(data, smoother_options)
                record[f"crb_{label}"] = {n: float(bound.std[n][-1]) for n in names}
                record[f"crb_{label}_t"] = float(bound.t[-1])
                record[f"crb_{label}_time_offset"] = float(bound.std["time_offset"][-1])
            if not args.no_ukf:
                result = run_filter(flight, FilterMethod.UKF, ukf_options)
                est, truth = result.trajectory, flight.truth
                for label, t in (("mid", t_mid), ("end", est.t[-1])):
                    i = _at(est, t)
                    j = _at(truth, est.t[i])
                    record[f"ukf_{label}_sigma"] = {n: float(est.std[n][i]) for n in names}
                    record[f"ukf_{label}_error"] = {n: float(est.columns[n][i] - truth.columns[n][j]) for n in names}
            runs.append(record)
            print(json.dumps({k: (np.round(list(v.values()), 4).tolist() if isinstance(v, dict) else v) for k, v in record.items()}), flush=True)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(RESULTS, json.dumps({"parameters": PARAMETERS, "at": args.at, "runs": runs, "provenance": provenance()}, indent=1))
    print(markdown(runs))
    print(f"\n-> {RESULTS.relative_to(ROOT)}")


def markdown(runs: list[dict]) -> str:
    """CRB sigma / UKF sigma / UKF error (cm) per parameter at ``at`` s and at the end; t_F is the
    largest over markers and axes."""
    head = "| Run | when | " + " | ".join(f"{n} CRB / UKF sigma / UKF err (cm)" for n in ["l", "dt_x", "dt_y", "dt_z", "t_F max"]) + " |"
    lines = [head, "|---|---|" + "---:|" * 5]
    for r in runs:
        for label in ("mid", "end"):
            crb = r[f"crb_{label}"]
            cells = []
            for n in PARAMETERS + ["tf"]:
                keys = [k for k in crb if k.startswith("tf")] if n == "tf" else [n]
                c = max(crb[k] for k in keys)
                if f"ukf_{label}_sigma" in r:
                    s = max(r[f"ukf_{label}_sigma"][k] for k in keys)
                    e = max(abs(r[f"ukf_{label}_error"][k]) for k in keys)
                    cells.append(f"{100 * c:.2f} / {100 * s:.2f} / {100 * e:.2f}")
                else:
                    cells.append(f"{100 * c:.2f}")
            lines.append(f"| {r['flight']} seed {r['seed']} | {'30 s' if label == 'mid' else 'end'} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
