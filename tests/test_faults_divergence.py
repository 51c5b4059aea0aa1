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


# Measured, not reached (benchmarks/faults.py, docs/results.md "Hostile input"): the paper's state has
# no camera time offset, so 40 ms of camera clock error costs the UKF 2.1x its clean error on this
# flight (0.125 vs 0.059 m); the smoothers estimate the offset (1.0x). Strict: the day the UKF
# survives it, this marker must go.
UKF_CAMERA_TIME = pytest.mark.xfail(strict=True, reason="UKF without a time-offset state: 2.1x the clean error")
# Measured, not reached: 10 s without vision cost the batch 2.04x its clean error (0.076 vs 0.037 m;
# the UKF, whose clean error is larger, 1.5x): the rope, IMU and AHRS alone let the swing drift.
BATCH_OUTAGE = pytest.mark.xfail(strict=True, reason="batch through a 10 s vision outage: 2.04x the clean error")


@pytest.mark.parametrize("method", ["ukf", "batch"])
@pytest.mark.parametrize("name", FAULTS)
def test_survivable_fault_stays_within_twice_the_clean_error(clean, clean_rmse, tmp_path, name, method, request):
    if (name, method) == ("camera-time+40ms", "ukf"):
        request.applymarker(UKF_CAMERA_TIME)
    if (name, method) == ("vision-outage-10s", "batch"):
        request.applymarker(BATCH_OUTAGE)
    assert_survives(clean, name, method, tmp_path, clean_rmse[method])
