"""Consistency terms of the UKF: bias-equivalent process noise for the paper's state, correlated
AHRS samples, the ``ukf-bias`` method in the filter, the CLI and ``compare``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fgloc.base.flight import read_trajectory, save_flight
from fgloc.base.gauss_markov import correlated_sample_factor
from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter
from fgloc.estimation.ukf.noise import (
    ahrs_covariance,
    bias_equivalent_densities,
    bias_window,
    process_noise,
    turn_on_bias_sigma,
)


@pytest.fixture(scope="module")
def short():
    from fgloc.sim import load_scenario, simulate

    return simulate(load_scenario("flight3"), seed=9, duration=8.0).flight


@settings(max_examples=25, deadline=None)
@given(st.floats(0.05, 5.0), st.floats(0.2, 100.0))
def test_correlated_factor_matches_variance_of_the_mean(interval, tau):
    # Exact variance of the mean of N samples of a unit Gauss-Markov error, sum rho^|i-j| / N^2,
    # against factor / N: equal for N >> tau / interval.
    rho = np.exp(-interval / tau)
    n = int(max(200, 400 * tau / interval))
    k = np.arange(1, n)
    exact = (n + 2.0 * np.sum((n - k) * rho**k)) / n**2
    assert correlated_sample_factor(interval, tau) / n == pytest.approx(exact, rel=0.02 + 2.0 * tau / (interval * n))


def test_correlated_factor_limits():
    assert correlated_sample_factor(1.0, 0.0) == 1.0  # white
    assert correlated_sample_factor(100.0, 1.0) == pytest.approx(1.0, abs=1e-12)  # far apart
    assert correlated_sample_factor(1.0, 5.0) == pytest.approx(2 * 5.0 / 1.0, rel=0.01)  # ~ 2 tau / interval


def test_ahrs_covariance_inflated_per_axis(short):
    R = np.eye(3)
    raw = ahrs_covariance(short, R)
    options = FilterOptions(ahrs_interval=1.0, ahrs_tilt_correlation=5.0, ahrs_heading_correlation=60.0)
    fused = ahrs_covariance(short, R, options)
    ratio = np.diag(fused) / np.diag(raw)
    assert ratio == pytest.approx([correlated_sample_factor(1.0, 5.0)] * 2 + [correlated_sample_factor(1.0, 60.0)])
    # In L's axes the inflation is the same rotated matrix.
    from scipy.spatial.transform import Rotation

    R_GL = Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix()
    assert np.allclose(R_GL @ ahrs_covariance(short, R_GL, options) @ R_GL.T, fused)


def test_bias_equivalent_noise(short):
    options = FilterOptions(bias_window=4.0)
    g0, a0 = turn_on_bias_sigma(short, options)
    stated = short.config.metadata["imu_initial_bias_sigma"]
    assert (g0, a0) == (pytest.approx(stated["gyro"]), pytest.approx(stated["accel"]))
    q_g, q_a = bias_equivalent_densities(short, options)
    imu = short.config.imu
    D = short.imu.t[-1] - short.imu.t[0]
    # White noise over the window integrates to the variance of a bias held over the window.
    assert q_g**2 * 4.0 == pytest.approx((g0**2 + imu.gyro_bias_random_walk**2 * D / 2) * 4.0**2)
    assert q_a**2 * 4.0 == pytest.approx((a0**2 + imu.accel_bias_random_walk**2 * D / 2) * 4.0**2)
    paper = process_noise(short, options)
    assert paper.gyro == pytest.approx(np.hypot(imu.gyro_noise_density, q_g))
    assert paper.accel == pytest.approx(np.hypot(imu.accel_noise_density, q_a))
    # Bias states carry the bias themselves: no inflation; nor when switched off.
    for noise in (process_noise(short, options, imu_bias=True),
                  process_noise(short, replace(options, bias_equivalent_noise=False))):
        assert (noise.gyro, noise.accel) == (imu.gyro_noise_density, imu.accel_noise_density)
    # Default window: the nominal rope's pendulum period.
    assert bias_window(short, FilterOptions()) == pytest.approx(2 * np.pi * np.sqrt(short.config.rope.length / 9.80665))
    # Without stated turn-on levels the bias priors of the options are used.
    metadata = {k: v for k, v in short.config.metadata.items() if k != "imu_initial_bias_sigma"}
    bare = replace(short, config=replace(short.config, metadata=metadata))
    assert turn_on_bias_sigma(bare, options) == (options.initial_gyro_bias_sigma, options.initial_accel_bias_sigma)


def test_ukf_keeps_paper_state_and_ukf_bias_adds_biases(short, tmp_path):
    from fgloc.app.cli import app

    paper = run_filter(short, FilterMethod.UKF)
    biased = run_filter(short, FilterMethod.UKF_BIAS, FilterOptions(bias_prior_from_flight=True))
    assert paper.method is FilterMethod.UKF and biased.method is FilterMethod.UKF_BIAS
    assert not any(name.startswith(("bg_", "ba_")) for name in paper.trajectory.columns)
    assert {"bg_x", "ba_z"} <= set(biased.trajectory.columns)
    # The stated turn-on level is the bias prior.
    assert biased.trajectory.std["ba_x"][0] <= short.config.metadata["imu_initial_bias_sigma"]["accel"] * 1.0001
    save_flight(short, tmp_path / "flight")
    runner = CliRunner()
    for args, name in ((["--method", "ukf-bias"], "o1"), (["--imu-bias"], "o2")):
        done = runner.invoke(app, ["filter", str(tmp_path / "flight"), "--out", str(tmp_path / name), *args])
        assert done.exit_code == 0, done.output
        assert "bg_z" in read_trajectory(tmp_path / name / "estimate.csv").columns
    refused = runner.invoke(app, ["filter", str(tmp_path / "flight"), "--out", str(tmp_path / "o3"),
                                  "--method", "ukf-vector", "--imu-bias"])
    assert refused.exit_code == 2


def test_compare_runs_ukf_bias(short, tmp_path):
    from fgloc.app.pipeline import compare

    save_flight(short, tmp_path / "flight")
    result = compare(tmp_path / "flight", tmp_path / "report", methods=("ukf", "ukf-bias"), use_video=False, bound=False)
    runs = {run.name: run for run in result.comparison.runs}
    assert list(runs) == ["ukf", "ukf-bias"] and all(run.ok for run in runs.values()), [r.error for r in runs.values()]
    assert "bg_x" in read_trajectory(result.out / "ukf-bias" / "estimate.csv").columns
    assert "| ukf-bias | ME (cm) |" in (result.out / "report.md").read_text()
