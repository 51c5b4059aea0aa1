"""The estimators' chi-square quantile (``2 gammaincinv(k/2, q)``, without importing scipy.stats)
is scipy.stats' ``chi2.ppf`` bit for bit: the gates and the fix front end's medians must not move."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from fgloc.estimation.measurements.arrays import chi_square_quantile


@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=1e-6, max_value=1.0 - 1e-9), st.integers(min_value=1, max_value=60))
def test_equals_scipy_stats(quantile: float, dimension: int) -> None:
    assert chi_square_quantile(quantile, dimension) == float(chi2.ppf(quantile, dimension))


def test_the_gate_values_in_use() -> None:
    for quantile in (0.5, 0.95, 0.99, 0.999, 0.9999):
        for dimension in (1, 2, 3, 6, 9):
            assert chi_square_quantile(quantile, dimension) == float(chi2.ppf(quantile, dimension))
