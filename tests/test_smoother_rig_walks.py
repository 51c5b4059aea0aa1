"""The batch's rig (rope length, camera offset, marker centres, time offset) is constant within a
flight by default: its per-keyframe parameter variables are tied by walks at RIG_WALK_FLOOR; the
walks of a drifting rig are one option away (``with_walks``, ``fgloc smooth --rig-drift``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from factors.random_walk import walk_sigma
from fgloc.base.flight import read_trajectory, save_flight
from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, build_graph, run_smoother
from fgloc.estimation.smoothing.options import CONSTANT_RIG_WALKS, DRIFTING_RIG_WALKS, RIG_WALK_FLOOR


@pytest.fixture(scope="module")
def short():
    from fgloc.sim import load_scenario, simulate

    return simulate(load_scenario("flight3"), seed=9, duration=6.0).flight


def test_defaults_are_the_constant_rig():
    o = SmootherOptions()
    assert (o.rope_walk, o.offset_walk, o.marker_walk, o.time_offset_walk) == (RIG_WALK_FLOOR,) * 4
    old = o.with_walks(DRIFTING_RIG_WALKS)
    assert (old.rope_walk, old.offset_walk, old.marker_walk, old.time_offset_walk) == (1e-3, 1e-4, 1e-4, 1e-5)
    assert old.with_walks(CONSTANT_RIG_WALKS) == o


def _walk_sigmas(flight, options) -> list[float]:
    """The sigmas of the rope walk factors of keyframe 1 (a scalar between-factor's noise)."""
    graph = build_graph(flight, options)
    motion = graph.motion_factors(1, gauss_markov=False)
    rope = {graph.keys.rope(0), graph.keys.rope(1)}
    return [float(np.sqrt(np.diag(motion.at(i).noiseModel().covariance()))[0])
            for i in range(motion.size()) if set(motion.at(i).keys()) == rope]


def test_graph_walk_is_the_floor(short):
    graph = build_graph(short, SmootherOptions())
    span = graph.keyframes[1].t - graph.keyframes[0].t
    assert _walk_sigmas(short, SmootherOptions()) == pytest.approx([walk_sigma(RIG_WALK_FLOOR, span)])
    assert _walk_sigmas(short, SmootherOptions().with_walks(DRIFTING_RIG_WALKS)) == pytest.approx([walk_sigma(1e-3, span)])


def test_fixed_lag_has_no_walk(short):
    # One variable per parameter in the window (fixed_lag_parameter_segment inf): the walks never enter.
    options = SmootherOptions(parameter_segment=SmootherOptions().fixed_lag_parameter_segment)
    assert _walk_sigmas(short, options) == []


def test_batch_marginals_at_the_floor(short):
    result = run_smoother(short, SmootherMethod.BATCH)
    assert "marginals_error" not in result.diagnostics
    for name in ("rope_length", "dt_x", "dt_y", "dt_z"):
        s = result.trajectory.std[name]
        assert np.all(np.isfinite(s)) and np.all(s > 0), name
        # A rig that does not walk is known alike at every keyframe of the batch.
        assert np.ptp(s) <= 0.01 * s.mean(), name


def test_cli_rig_drift(short, tmp_path):
    from fgloc.app.cli import app

    save_flight(short, tmp_path / "flight")
    runner = CliRunner()
    done = runner.invoke(app, ["smooth", str(tmp_path / "flight"), "--out", str(tmp_path / "walk"), "--rig-drift", "1e-3"])
    assert done.exit_code == 0, done.output
    assert json.loads((tmp_path / "walk" / "diagnostics.json").read_text())["rig_drift"] == 1e-3
    rigid = runner.invoke(app, ["smooth", str(tmp_path / "flight"), "--out", str(tmp_path / "rigid")])
    assert rigid.exit_code == 0, rigid.output
    walk, still = (read_trajectory(tmp_path / name / "estimate.csv") for name in ("walk", "rigid"))
    # The walk lets the ends of the flight forget what the middle learnt.
    assert walk.std["dt_x"][0] > still.std["dt_x"][0]
    refused = runner.invoke(app, ["smooth", str(tmp_path / "flight"), "--out", str(tmp_path / "bad"), "--rig-drift", "-1e-4"])
    assert refused.exit_code == 2 and "--rig-drift" in refused.output
