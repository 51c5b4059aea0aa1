"""The fixes' error-correlation model: the integrated correlation of known series, the ring-difference
estimate per axis, the inflation's geometry, and a conic-level flight (independent fixes) reading ~1."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.estimation.measurements import CALIBRATED_FIXES, fiducial_fixes
from fgloc.estimation.measurements.correlation import INDEPENDENT, CorrelationFactors, correlation_factors, inflate, integrated_correlation


def _ar1(phi: float, n: int, rng: np.random.Generator, rows: int = 1) -> np.ndarray:
    x = np.empty((rows, n))
    x[:, 0] = rng.standard_normal(rows) / np.sqrt(1 - phi**2)
    e = rng.standard_normal((rows, n))
    for k in range(1, n):
        x[:, k] = phi * x[:, k - 1] + e[:, k]
    return x


@pytest.mark.parametrize("phi", [0.5, 0.8])
def test_ar1_gives_its_integrated_correlation(phi):
    # The variance of a mean of an AR(1) series over that of independent samples: (1 + phi) / (1 - phi).
    x = _ar1(phi, 20000, np.random.default_rng(3), rows=2)
    factor, lags = integrated_correlation(x, max_lag=100)
    expected = (1 + phi) / (1 - phi)
    assert factor == pytest.approx(expected, rel=0.15)
    assert lags >= 3


def test_white_series_reads_one_and_gaps_are_skipped():
    rng = np.random.default_rng(4)
    x = rng.standard_normal((2, 20000))
    assert integrated_correlation(x, max_lag=30)[0] < 1.1
    y = _ar1(0.7, 20000, rng)
    y[0, rng.random(20000) < 0.2] = np.nan  # dropped fixes: pairs across a gap are not formed
    assert integrated_correlation(y, max_lag=100)[0] == pytest.approx(1.7 / 0.3, rel=0.2)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=0, max_size=60), st.integers(1, 40), st.floats(1.0, 50.0))
def test_factor_is_floored_at_one_and_capped(values, max_lag, cap):
    factor, lags = integrated_correlation(np.array(values), max_lag, cap)
    assert 1.0 <= factor <= cap
    assert 0 <= lags <= max_lag


def test_ring_difference_series_gives_range_and_lateral_apart():
    # Two markers, correlated along the line of sight (AR(1) 0.8: factor 9), white across it.
    rng = np.random.default_rng(6)
    n = 6000
    frame = np.tile(np.arange(n), 2)
    marker = np.repeat([1, 2], n)
    position = np.tile([0.0, 0.0, 7.0], (2 * n, 1))
    d = np.zeros((2 * n, 3))
    d[:, 2] = 1e-3 * _ar1(0.8, n, rng, rows=2).ravel() + 0.01  # a constant offset is removed, not counted
    d[:, :2] = 1e-4 * rng.standard_normal((2 * n, 2))
    S = np.tile(np.diag([1e-8, 1e-8, 1e-6]), (2 * n, 1, 1))
    f = correlation_factors(frame, marker, d, S, position, max_lag=60, cap=30.0)
    assert f.range == pytest.approx(9.0, rel=0.2)
    assert f.lateral < 1.15
    assert f.count == 2 * n


@settings(max_examples=30, deadline=None)
@given(st.floats(1.0, 20.0), st.floats(1.0, 20.0), st.floats(-1, 1), st.floats(-1, 1))
def test_inflation_scales_along_and_across_the_line_of_sight(f_range, f_lateral, x, y):
    p = np.array([[x, y, 7.0]])
    u = p[0] / np.linalg.norm(p[0])
    A = np.array([[2.0, 0.3, 0.1], [0.3, 1.0, 0.2], [0.1, 0.2, 3.0]]) * 1e-6
    C = inflate(p, A[None], CorrelationFactors(f_range, f_lateral, 1, 1, 10))[0]
    assert u @ C @ u == pytest.approx(f_range * (u @ A @ u), rel=1e-9)
    a = np.cross(u, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    assert a @ C @ a == pytest.approx(f_lateral * (a @ A @ a), rel=1e-9)
    assert np.allclose(inflate(p, A[None], INDEPENDENT)[0], A)


def test_conic_level_flight_reads_independent_fixes():
    # The conic simulator's fixes are independent frame to frame: the estimate must stay ~1 so that
    # the option does not inflate where nothing is correlated.
    from fgloc.sim import load_scenario, simulate

    flight = simulate(load_scenario("flight2"), seed=2020, duration=10.0).flight
    plain = fiducial_fixes(flight, CALIBRATED_FIXES)
    fixes = fiducial_fixes(flight, replace(CALIBRATED_FIXES, error_correlation=True))
    assert len(fixes) == len(plain)
    f_range, f_lateral = fixes[0].correlation_range, fixes[0].correlation_lateral
    assert 1.0 <= f_range < 1.3 and 1.0 <= f_lateral < 1.3
    ratio = np.array([np.trace(f.covariance_C) / np.trace(g.covariance_C) for f, g in zip(fixes, plain)])
    assert np.all(ratio >= 1.0 - 1e-12) and np.all(ratio <= max(f_range, f_lateral) + 1e-9)
    stated = fiducial_fixes(flight, replace(CALIBRATED_FIXES, error_correlation=True, correlation_factor=4.0))
    assert np.allclose([f.covariance_C for f in stated], [4.0 * g.covariance_C for g in plain], rtol=1e-9, atol=0)


def test_cli_filter_with_fix_correlation_inflates_the_fixes(tmp_path):
    # `fgloc filter --fix-correlation` reaches the fix front end: on a conic-level flight the factors
    # are ~1, so the estimate moves a little (not at all would mean the flag did nothing) and its
    # final sigmas are no smaller.
    import pandas as pd
    from typer.testing import CliRunner

    from fgloc.app.cli import app
    from fgloc.sim import load_scenario, simulate

    simulate(load_scenario("flight2"), seed=2020, duration=6.0).save(tmp_path / "f", force=True)
    runner = CliRunner()
    for out, extra in (("plain", []), ("corr", ["--fix-correlation"])):
        result = runner.invoke(app, ["filter", str(tmp_path / "f"), "--out", str(tmp_path / out), *extra])
        assert result.exit_code == 0, result.output
    plain, corr = (pd.read_csv(tmp_path / out / "estimate.csv") for out in ("plain", "corr"))
    std = [c for c in plain.columns if c.startswith("std_")]
    assert std and not np.array_equal(corr[std].to_numpy(), plain[std].to_numpy())
    assert np.all(corr[std].to_numpy()[-1] >= plain[std].to_numpy()[-1] * (1 - 1e-3))
