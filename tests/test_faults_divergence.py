"""Inputs that used to make the estimators diverge silently (exit 0, metres of error): a vision
outage, a third of the conics missing, late camera times, a constant AHRS heading offset, UAV poses
at 1 Hz. Each must stay within twice the clean run's 3D RMSE, inputs untouched."""

from __future__ import annotations

import pytest

from fault_flights import assert_survives, estimate, rmse_3d

FAULTS = ["vision-outage-10s", "conics-deleted-30pct", "camera-time+40ms", "ahrs-heading+20deg", "uav-poses-1hz"]


@pytest.fixture(scope="module")
def clean_rmse(clean, tmp_path_factory) -> dict[str, float]:
    folder = tmp_path_factory.mktemp("divergence-clean")
    return {m: rmse_3d(estimate(m, clean, folder / m).out, clean) for m in ("ukf", "batch")}


@pytest.mark.parametrize("method", ["ukf", "batch"])
@pytest.mark.parametrize("name", FAULTS)
def test_survivable_fault_stays_within_twice_the_clean_error(clean, clean_rmse, tmp_path, name, method):
    assert_survives(clean, name, method, tmp_path, clean_rmse[method])
