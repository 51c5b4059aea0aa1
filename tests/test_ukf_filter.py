"""End to end: simulated flight2 conics -> UKF on Lie groups -> accuracy, gating, baseline, CLI."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from evaluation import metrics
from evaluation.tables import summarize
from fgloc.base.flight import load_flight, read_trajectory, save_flight
from fgloc.base.geometry.conics import coefficients_to_matrix, matrix_to_coefficients, translate_conic
from fgloc.estimation.measurements import CALIBRATED_FIXES, fiducial_fixes
from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter
from fgloc.estimation.ukf.slung_load import Preintegrated, epoch_increments


@pytest.fixture(scope="module")
def flight():
    from fgloc.sim import load_scenario, simulate

    return simulate(load_scenario("flight2"), seed=5, duration=25.0).flight


@pytest.fixture(scope="module")
def result(flight):
    return run_filter(flight, FilterMethod.UKF)


def test_end_to_end_accuracy(flight, result):
    s = summarize(result.trajectory, flight.truth, result.position_covariance, settle_time=10.0)
    # Loose bounds (the paper's table is 0.03-0.07 m ME per axis on real flights).
    assert np.all(s.me < 0.07), s.me
    assert s.rmse_3d < 0.12
    assert s.rotation_deg < 0.6
    # Rope length and the camera offset along the optical axis are only weakly separable in 25 s
    # (see the report): require consistency with the reported sigma rather than a fixed bound.
    for name in ("rope_length", "dt_z", "tf1_z", "tf2_z"):
        assert abs(s.final[name]) < 4.0 * result.trajectory.std[name][-1] + 0.01, name
    assert s.parameter_max("tf", final=True) < 0.04
    assert max(abs(s.final[f"dt_{a}"]) for a in "xy") < 0.03
    assert np.isfinite(s.nees) and s.nees < 12.0
    assert result.used["fiducial"] > 1000 and result.used["rope"] > 500 and result.used["ahrs"] >= 20
    assert result.diagnostics.nonfinite_rejections == 0
    est = result.trajectory
    for name in ("east", "north", "up", "ve", "rope_length", "dt_x", "tf1_x", "tf2_z"):
        assert name in est.std and np.all(np.isfinite(est.std[name])) and np.all(est.std[name] > 0)
    assert np.allclose(np.linalg.norm(est.quaternion, axis=1), 1.0)


def test_exact_fix_times_agrees_with_frame_updates(flight, result):
    exact = run_filter(flight, FilterMethod.UKF, FilterOptions(exact_fix_times=True, rope_interval=0.03))
    a = metrics.mean_absolute_error(result.trajectory, flight.truth)
    b = metrics.mean_absolute_error(exact.trajectory, flight.truth)
    # Fix-by-fix updates treat the frame's shared master error as independent per fix: still
    # within the loose bound, and the stacked frame update is at least as accurate.
    assert np.all(b < 0.07), b
    assert a.mean() <= b.mean() + 0.005, (a, b)
    assert exact.used["fiducial"] == result.used["fiducial"]


def test_imu_bias_extension(flight):
    extended = run_filter(flight, FilterMethod.UKF_BIAS)
    s = summarize(extended.trajectory, flight.truth, extended.position_covariance, settle_time=10.0)
    assert np.all(s.me < 0.07), s.me
    for name in ("bg_x", "ba_z"):
        assert name in extended.trajectory.columns and name in extended.trajectory.std
    # Biases are consistent with their reported sigmas (horizontal accel bias trades off against
    # tilt, so only consistency is asked, not convergence, in 25 s).
    truth = flight.truth.at(extended.trajectory.t[-1:]).columns
    for name in ("bg_x", "bg_y", "bg_z", "ba_x", "ba_y", "ba_z"):
        error = extended.trajectory.columns[name][-1] - truth[name][0]
        assert abs(error) < 4.0 * extended.trajectory.std[name][-1], name
    assert s.nees < 12.0


def test_preintegration_matches_sample_by_sample_integration(flight):
    imu = flight.imu
    epochs = np.array([imu.t[3] + 0.001, imu.t[10] + 0.004, imu.t[11], imu.t[30] + 0.002])
    pre: Preintegrated = epoch_increments(imu, epochs)
    from fgloc.base.geometry import so3

    for k in range(len(epochs) - 1):
        a, b = epochs[k], epochs[k + 1]
        R, v, p = np.eye(3), np.zeros(3), np.zeros(3)
        t = a
        while t < b - 1e-12:
            j = int(np.searchsorted(imu.t, t, side="right") - 1)
            step = min(b, imu.t[j + 1]) - t
            acc = R @ imu.accel[j]
            p = p + v * step + 0.5 * acc * step * step
            v = v + acc * step
            R = R @ so3.exp(imu.gyro[j] * step)
            t += step
        np.testing.assert_allclose(pre.dR[k], R, atol=1e-12)
        np.testing.assert_allclose(pre.dv[k], v, atol=1e-12)
        np.testing.assert_allclose(pre.dp[k], p, atol=1e-12)


def test_gating_counts_injected_outliers(flight):
    """The UKF's own gate, with the fixes' track screen off (it would drop these before the filter:
    checked at the end)."""
    unscreened = FilterOptions(measurements=replace(CALIBRATED_FIXES, outlier_window=None))
    result = run_filter(flight, FilterMethod.UKF, unscreened)
    conics = flight.conics
    frames = np.unique(conics.frame)[100:700:30]  # 20 frames, well after convergence
    corrupt = np.isin(conics.frame, frames) & (conics.marker == 1)
    coefficients = conics.coefficients.copy()
    for i in np.flatnonzero(corrupt):
        coefficients[i] = matrix_to_coefficients(translate_conic(coefficients_to_matrix(coefficients[i]), 40.0, -25.0))
    bad = replace(flight, conics=replace(conics, coefficients=coefficients))
    corrupted = run_filter(bad, FilterMethod.UKF, unscreened)
    assert corrupted.gated["fiducial"] - result.gated["fiducial"] >= 18
    assert corrupted.gated["fiducial"] <= result.gated["fiducial"] + 22
    clean = metrics.mean_absolute_error(result.trajectory, flight.truth)
    dirty = metrics.mean_absolute_error(corrupted.trajectory, flight.truth)
    assert np.all(dirty < clean + 0.005)
    # Without gating the outliers pull the estimate away.
    ungated = run_filter(bad, FilterMethod.UKF, replace(unscreened, gate_probability=None))
    assert ungated.gated["fiducial"] == 0
    assert np.max(metrics.error_3d(ungated.trajectory, flight.truth)) > np.max(metrics.error_3d(corrupted.trajectory, flight.truth))
    # By default the track screen drops the 20 displaced fixes before the filter sees them.
    screened = fiducial_fixes(bad, CALIBRATED_FIXES)
    assert len(fiducial_fixes(flight, CALIBRATED_FIXES)) - len(screened) >= 18
    assert not any(f.frame in set(frames.tolist()) and f.marker == 1 for f in screened)


def test_vector_baseline_and_cli(tmp_path):
    from fgloc.app.cli import app
    from fgloc.sim import load_scenario, simulate

    short = simulate(load_scenario("flight3"), seed=7, duration=8.0).flight
    manifold = run_filter(short, FilterMethod.UKF)
    vector = run_filter(short, FilterMethod.UKF_VECTOR)
    assert vector.method is FilterMethod.UKF_VECTOR
    me_m = metrics.mean_absolute_error(manifold.trajectory, short.truth)
    me_v = metrics.mean_absolute_error(vector.trajectory, short.truth)
    assert np.all(me_v < 0.15) and np.all(me_m < 0.1)
    save_flight(short, tmp_path / "flight")
    runner = CliRunner()
    out = tmp_path / "out"
    done = runner.invoke(app, ["filter", str(tmp_path / "flight"), "--out", str(out), "--method", "ukf"])
    assert done.exit_code == 0, done.output
    estimate = read_trajectory(out / "estimate.csv")
    for name in ("rope_length", "dt_x", "dt_y", "dt_z", "tf1_x", "tf2_z"):
        assert name in estimate.columns and name in estimate.std
    assert {"east", "north", "up", "ve"} <= set(estimate.std)
    shown = runner.invoke(app, ["evaluate", str(out), "--truth", str(tmp_path / "flight"), "--plot", "--settle", "2"])
    assert shown.exit_code == 0, shown.output
    assert "ME (m)" in shown.output and "NEES" in shown.output and (out / "errors.png").stat().st_size > 10000
    refused = runner.invoke(app, ["filter", str(tmp_path / "flight"), "--out", str(out)])
    assert refused.exit_code == 2 and "not empty" in " ".join(refused.output.split())
    wrong = runner.invoke(app, ["filter", str(tmp_path / "flight"), "--out", str(tmp_path / "o2"), "--method", "ekf"])
    assert wrong.exit_code == 2 and "ukf-vector" in " ".join(wrong.output.split())
    assert load_flight(tmp_path / "flight").truth is not None
