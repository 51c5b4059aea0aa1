"""evaluation.metrics against hand computations on tiny trajectories."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from evaluation import metrics
from fgloc.base.flight import Trajectory


def _identity(n):
    return np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))


@pytest.fixture
def pair():
    # Truth at 0, 1, 2, 3 s moving east at 1 m/s; estimate at 0.5, 1.5, 2.5 s (truth interpolated).
    truth = Trajectory(
        t=np.array([0.0, 1.0, 2.0, 3.0]),
        position=np.column_stack([np.arange(4.0), np.zeros(4), np.full(4, 10.0)]),
        quaternion=_identity(4),
        velocity=np.tile([1.0, 0.0, 0.0], (4, 1)),
        columns={"rope_length": np.array([7.0, 7.0, 7.2, 7.2])},
    )
    errors = np.array([[0.1, -0.2, 0.0], [-0.3, 0.2, 0.4], [0.2, 0.0, -0.1]])
    t = np.array([0.5, 1.5, 2.5])
    angle = np.radians(2.0)
    estimate = Trajectory(
        t=np.r_[t, 5.0],  # the last sample is outside the truth and must be ignored
        position=np.vstack([np.column_stack([t, np.zeros(3), np.full(3, 10.0)]) + errors, [0, 0, 0]]),
        quaternion=np.vstack([_identity(2), [np.cos(angle / 2), 0, 0, np.sin(angle / 2)], [1, 0, 0, 0]]),
        velocity=np.tile([1.0, 0.0, 0.0], (4, 1)),
        columns={"rope_length": np.array([7.0, 7.1, 7.25, 0.0])},
        std={"east": np.full(4, 0.2), "north": np.full(4, 0.1), "up": np.full(4, 0.5)},
    )
    return estimate, truth, errors


def test_means_and_spreads(pair):
    estimate, truth, e = pair
    np.testing.assert_allclose(metrics.mean_absolute_error(estimate, truth), [0.2, 0.4 / 3, 0.5 / 3])
    np.testing.assert_allclose(metrics.mean_error(estimate, truth), [0.0, 0.0, 0.1], atol=1e-12)
    sd_east = np.sqrt((0.01 + 0.09 + 0.04) / 3)
    np.testing.assert_allclose(metrics.error_std(estimate, truth)[0], sd_east)
    np.testing.assert_allclose(metrics.error_std(estimate, truth)[2], np.sqrt(((-0.1) ** 2 + 0.3**2 + (-0.2) ** 2) / 3))
    np.testing.assert_allclose(metrics.rmse(estimate, truth), np.sqrt(np.mean(e**2, axis=0)))
    np.testing.assert_allclose(metrics.rmse_3d(estimate, truth), np.sqrt((0.05 + 0.29 + 0.05) / 3))
    np.testing.assert_allclose(metrics.error_3d(estimate, truth), [np.sqrt(0.05), np.sqrt(0.29), np.sqrt(0.05)])
    np.testing.assert_allclose(metrics.rotation_error_deg(estimate, truth), [0.0, 0.0, 2.0], atol=1e-9)
    # t_min drops the first sample.
    np.testing.assert_allclose(metrics.mean_absolute_error(estimate, truth, t_min=1.0), [0.25, 0.1, 0.25])


def test_nees_and_band(pair):
    estimate, truth, e = pair
    expected = (e[:, 0] / 0.2) ** 2 + (e[:, 1] / 0.1) ** 2 + (e[:, 2] / 0.5) ** 2
    np.testing.assert_allclose(metrics.position_nees(estimate, truth), expected)
    full = np.tile(np.diag([0.04, 0.01, 0.25]), (4, 1, 1))
    np.testing.assert_allclose(metrics.position_nees(estimate, truth, covariances=full), expected)
    lower, upper = metrics.nees_band(3, 100)
    assert lower == pytest.approx(chi2.ppf(0.025, 300) / 100)
    assert upper == pytest.approx(chi2.ppf(0.975, 300) / 100)


def test_columns(pair):
    estimate, truth, _ = pair
    errors = metrics.column_errors(estimate, truth, ["rope_length"])["rope_length"]
    np.testing.assert_allclose(errors, [0.0, 0.0, 0.05], atol=1e-12)  # truth 7.0, 7.1, 7.2
    assert metrics.final_column_errors(estimate, truth)["rope_length"] == pytest.approx(0.05)
    assert metrics.max_abs_column_errors(estimate, truth, t_min=1.0)["rope_length"] == pytest.approx(0.05)


def test_effective_sample_size_and_outages():
    rng = np.random.default_rng(0)
    white = rng.normal(size=4000)
    assert 3000 < metrics.effective_sample_size(white) < 5000
    # AR(1) with phi = 0.9: tau = (1 + phi) / (1 - phi) = 19.
    x = np.zeros(20000)
    for k in range(1, len(x)):
        x[k] = 0.9 * x[k - 1] + rng.normal()
    assert 20000 / 30 < metrics.effective_sample_size(x) < 20000 / 12
    gaps = metrics.outages(np.array([1.0, 1.1, 1.2, 3.0, 3.1]), 0.5, start=0.0, end=5.0)
    assert gaps == [(0.0, 1.0), (1.2, 3.0), (3.1, 5.0)]
