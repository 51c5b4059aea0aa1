"""fgloc's generic UKF against UKF-M on UKF-M's own problem (inertial navigation, SO(3) x R^6).

Replays every ``seed<s>.npz`` of a data folder (UKF-M's inputs, truth and its per-step estimates;
the folder's README describes the problem and the fields) through fgloc's filter with the model
of :mod:`fgloc.estimation.ukf.inertial_navigation`, in three modes:

* ``ukfm``: :meth:`UnscentedParameters.ukfm` with the file's alphas (UKF-M's separate sigma sets,
  weights and 1e-9 regularization): this should be UKF-M, step for step;
* ``default``: fgloc's default scheme (one sigma set on the state augmented with the noise, the
  unscented covariance about the weighted mean) at UKF-M's spread ``alpha[0]``;
* ``algorithm-1``: the same with the covariance about the central point (the paper's Algorithm 1
  as written, :attr:`PropagatedCovariance.ALGORITHM1`).

Per seed and mode: ``max_rel_state_diff`` and ``max_rel_cov_diff`` (largest over all steps of
:func:`inertial_navigation.relative_differences` against UKF-M's hRots/hvs/hps/hPs),
``nees_attitude``, ``nees_position`` (per axis, averaged over steps), ``rmse_attitude_deg``,
``rmse_position_m``, the same four of UKF-M's own estimates (``ukfm_*``), and the wall-clock time
per step (one propagation, and an update where there is an observation; noisy on a shared machine).

    .venv/bin/python benchmarks/peer_ukfm.py --data DIR [--json OUT] [--steps N] [--modes ukfm default algorithm-1]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fgloc.estimation.ukf import inertial_navigation as ins  # noqa: E402
from fgloc.estimation.ukf.core import PropagatedCovariance, UnscentedParameters  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "peer_ukfm.json"


def parameters_of(mode: str, problem: ins.Problem) -> UnscentedParameters:
    """The filter parameters of a mode (module docstring)."""
    if mode == "ukfm":
        return UnscentedParameters.ukfm(problem.alpha)
    if mode == "default":
        return UnscentedParameters(alpha=problem.alpha[0])
    if mode == "algorithm-1":
        return UnscentedParameters(alpha=problem.alpha[0], covariance=PropagatedCovariance.ALGORITHM1)
    raise ValueError(f"unknown mode {mode!r}")


MODES = ("ukfm", "default", "algorithm-1")


def seed_files(data: Path) -> list[tuple[int, Path]]:
    """``seed<s>.npz`` of a folder, by seed."""
    files = []
    for path in data.glob("seed*.npz"):
        try:
            files.append((int(path.stem[len("seed"):]), path))
        except ValueError:
            continue
    if not files:
        raise SystemExit(f"no seed<s>.npz in {data}")
    return sorted(files)


def run_seed(seed: int, path: Path, modes: list[str], steps: int | None) -> list[dict]:
    arrays = dict(np.load(path))
    problem = ins.Problem.from_arrays(arrays)
    N = problem.steps if steps is None else min(steps, problem.steps)
    truth = (arrays["Rots"], arrays["vs"], arrays["ps"])
    peer = ins.consistency(arrays["hRots"][:N], arrays["hvs"][:N], arrays["hps"][:N], arrays["hPs"][:N], *truth)
    records = []
    for mode in modes:
        run = ins.replay(problem, parameters_of(mode, problem), N)
        state_diff, cov_diff = ins.relative_differences(run, arrays["hRots"], arrays["hvs"], arrays["hps"], arrays["hPs"])
        mine = ins.consistency(run.Rots, run.vs, run.ps, run.Ps, *truth)
        record = {"seed": seed, "mode": mode, "steps": N, "file_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                  "max_rel_state_diff": float(state_diff.max()), "max_rel_cov_diff": float(cov_diff.max()),
                  "nees_attitude": mine.nees_attitude, "nees_position": mine.nees_position,
                  "rmse_attitude_deg": mine.rmse_attitude_deg, "rmse_position_m": mine.rmse_position_m,
                  "ukfm_nees_attitude": peer.nees_attitude, "ukfm_nees_position": peer.nees_position,
                  "ukfm_rmse_attitude_deg": peer.rmse_attitude_deg, "ukfm_rmse_position_m": peer.rmse_position_m,
                  "seconds_per_step": run.seconds_per_step}
        records.append(record)
        print(f"seed {seed} {mode:>12}: state {record['max_rel_state_diff']:.2e} cov {record['max_rel_cov_diff']:.2e} "
              f"NEES att/pos {mine.nees_attitude:.2f}/{mine.nees_position:.2f} (UKF-M {peer.nees_attitude:.2f}/{peer.nees_position:.2f}) "
              f"RMSE {mine.rmse_attitude_deg:.3f} deg {mine.rmse_position_m:.3f} m (UKF-M {peer.rmse_attitude_deg:.3f} deg "
              f"{peer.rmse_position_m:.3f} m) {1e3 * run.seconds_per_step:.2f} ms/step", flush=True)
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="folder with seed<s>.npz (UKF-M's inertial-navigation runs)")
    parser.add_argument("--json", type=Path, default=RESULTS, help="output (default: benchmarks/results/peer_ukfm.json)")
    parser.add_argument("--steps", type=int, default=None, help="cut each run to this many steps (default: all)")
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    args = parser.parse_args()
    runs = [r for seed, path in seed_files(args.data) for r in run_seed(seed, path, args.modes, args.steps)]
    out = {"problem": "UKF-M inertial_navigation (SO(3) x R^6, 3 landmarks)", "data": args.data.name,
           "modes": args.modes, "runs": runs, "provenance": provenance()}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(args.json)
    print(f"-> {args.json}")


if __name__ == "__main__":
    main()
