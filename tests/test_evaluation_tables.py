"""evaluation.tables and evaluation.plots on a tiny trajectory pair."""

from __future__ import annotations

import numpy as np

from evaluation.plots import plot_position_errors
from evaluation.tables import paper_table_markdown, parameter_markdown, summarize, summary_markdown
from fgloc.base.flight import Trajectory


def _pair():
    t = np.linspace(0.0, 40.0, 401)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    truth = Trajectory(t, np.column_stack([t, 0 * t, 0 * t]), q, columns={"rope_length": np.full(len(t), 7.0), "dt_x": np.zeros(len(t))})
    e = np.column_stack([0.01 * np.sin(t), 0.02 * np.cos(t), np.full(len(t), -0.03)])
    est = Trajectory(t, truth.position + e, q, columns={"rope_length": 7.0 + 0.1 * np.exp(-t), "dt_x": np.full(len(t), 0.004)},
                     std={"east": np.full(len(t), 0.01), "north": np.full(len(t), 0.02), "up": np.full(len(t), 0.03)})
    return est, truth, e


def test_summary_matches_hand_computation(tmp_path):
    est, truth, e = _pair()
    s = summarize(est, truth, settle_time=30.0)
    np.testing.assert_allclose(s.me, np.mean(np.abs(e), axis=0))
    np.testing.assert_allclose(s.sd, np.std(e, axis=0))
    np.testing.assert_allclose(s.rmse_3d, np.sqrt(np.mean(np.sum(e**2, axis=1))))
    expected_nees = np.mean(np.sin(est.t) ** 2 + np.cos(est.t) ** 2 + 1.0)
    assert abs(s.nees - expected_nees) < 1e-9
    assert abs(s.final["rope_length"] - 0.1 * np.exp(-40.0)) < 1e-12
    assert abs(s.settled_max["rope_length"] - 0.1 * np.exp(-30.0)) < 1e-12
    assert s.parameter_max("dt_") == 0.004
    table = paper_table_markdown({"run": s})
    assert f"{s.me[0]:.4f}" in table and f"{s.sd[2]:.4f}" in table
    assert "NEES" in summary_markdown({"run": s}) and "rope_length" in parameter_markdown(s)
    path = plot_position_errors(est, truth, tmp_path / "e.png", outages=[(5.0, 8.0)], title="t")
    assert path.stat().st_size > 10000
