"""The truth-free fix-consistency check (fgloc.estimation.ukf.fix_check): the two markers'
innovation difference reads consistent on a calibrated flight and flips its verdict when the
stated fix covariance is scaled by 0.25 (overconfident) or 4 (conservative); the fix's own NIS,
dominated by the master-pose term, does not."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evaluation.health import InnovationSeries, Statistic, Verdict, consistency
from fgloc.estimation.measurements import CALIBRATED_FIXES, fiducial_fixes
from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter
from fgloc.estimation.ukf.fix_check import FIX_DIFFERENCE, fix_difference_nis
from fgloc.sim import simulate


@pytest.fixture(scope="module")
def flight():
    return simulate("flight2", seed=11, duration=8.0).flight


def _verdicts(flight, scale: float) -> tuple[Verdict, Verdict, float]:
    """The check's verdict, the fix NIS's verdict and the check's median ratio with every fix
    covariance scaled by ``scale`` (the edge noise and bias the calibrated front end finds, scaled
    by its square root: the fix covariance is quadratic in both)."""
    calibrated = fiducial_fixes(flight, CALIBRATED_FIXES)
    k = float(np.sqrt(scale))
    options = replace(CALIBRATED_FIXES, edge_noise_px=k * calibrated[0].edge_noise_px, edge_bias_px=k * calibrated[0].edge_bias_px,
                      edge_offset_px=calibrated[0].edge_offset_px, covariance_floor=scale * CALIBRATED_FIXES.covariance_floor)
    series = InnovationSeries.from_records(run_filter(flight, FilterMethod.UKF, FilterOptions(measurements=options)).updates)
    out = []
    for kind in (FIX_DIFFERENCE, "fiducial"):
        mask = series.kind == kind
        assert mask.sum() > 100
        out.append(consistency("ukf", kind, Statistic.NIS, series.nis[mask], 3))
    return out[0].verdict, out[1].verdict, out[0].median_ratio


@pytest.mark.parametrize("scale, expected", [(1.0, Verdict.CONSISTENT), (0.25, Verdict.OVERCONFIDENT), (4.0, Verdict.CONSERVATIVE)])
def test_check_flips_with_the_fix_covariance(flight, scale, expected):
    check, _, ratio = _verdicts(flight, scale)
    assert check is expected, ratio


def test_fix_nis_alone_cannot_tell(flight):
    """Why the check exists: the fix's own NIS reads the same verdict for all three scales."""
    assert len({_verdicts(flight, scale)[1] for scale in (0.25, 1.0, 4.0)}) == 1


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_difference_nis_is_chi_square_under_its_covariance(seed):
    """Drawn from the stated covariance, the difference's NIS averages its dimension (3), and a
    term common to both blocks (the master pose) leaves it unchanged."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(6, 6))
    S = A @ A.T + 0.1 * np.eye(6)
    common = rng.normal(size=3)
    draws = rng.multivariate_normal(np.zeros(6), S, size=4000) + np.tile(common, 2)
    first, second = np.arange(3), np.arange(3, 6)
    values = np.array([fix_difference_nis(x, S, first, second) for x in draws])
    assert abs(values.mean() - 3.0) < 0.35
    assert fix_difference_nis(draws[0], S, first, second) == pytest.approx(fix_difference_nis(draws[0] - np.tile(common, 2), S, first, second))


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(0, 2))
def test_difference_nis_matches_a_dense_solve(seed, place):
    """The compiled statistic against numpy's solve, for blocks anywhere in a frame's stack."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(10, 10))
    S = A @ A.T + 0.1 * np.eye(10)
    x = rng.normal(size=10)
    first, second = np.arange(3 * place, 3 * place + 3), np.arange(7, 10) if place < 2 else np.arange(0, 3)
    D = np.zeros((3, 10))
    D[:, first] = np.eye(3)
    D[:, second] -= np.eye(3)
    expected = (D @ x) @ np.linalg.solve(D @ S @ D.T, D @ x)
    assert fix_difference_nis(x, S, first, second) == pytest.approx(expected, rel=1e-9)
