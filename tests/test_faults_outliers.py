"""Outliers at the default settings: 5 % of the conics replaced by random ellipses elsewhere in the
image, and marker identities swapped in 10 % of the frames. Every estimator keeps within twice its
clean 3D RMSE without being told (robust by default)."""

from __future__ import annotations

import pytest

from fault_flights import assert_survives, estimate, rmse_3d

METHODS = ["ukf", "batch", "fixed-lag"]


@pytest.fixture(scope="module")
def clean_rmse(clean, tmp_path_factory) -> dict[str, float]:
    folder = tmp_path_factory.mktemp("outliers-clean")
    return {m: rmse_3d(estimate(m, clean, folder / m).out, clean) for m in METHODS}


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["outlier-conics-5pct", "identity-swaps-10pct"])
def test_outliers_at_default_settings(clean, clean_rmse, tmp_path, name, method):
    assert_survives(clean, name, method, tmp_path, clean_rmse[method])
