"""Inputs that used to crash the estimators: conic rows that are no real ellipse (the reader accepts
them), a 2 s IMU gap. Every estimator survives them: the bad rows are dropped and counted, the gap is
bridged, and the result stays within twice the clean run's 3D RMSE."""

from __future__ import annotations

import json

import pytest

from fault_flights import assert_survives, estimate, faulty, rmse_3d
from fgloc.base.flight import load_flight


@pytest.fixture(scope="module")
def clean_rmse(clean, tmp_path_factory) -> dict[str, float]:
    folder = tmp_path_factory.mktemp("crash-clean")
    return {m: rmse_3d(estimate(m, clean, folder / m).out, clean) for m in ("ukf", "batch")}


@pytest.mark.parametrize("name, reason", [("conic-line", "not-an-ellipse"), ("conic-imaginary", "imaginary"),
                                          ("conic-hyperbola", "not-an-ellipse"), ("conic-1e300", "not-an-ellipse")])
def test_a_conic_row_that_is_no_ellipse_is_dropped_and_counted(clean, clean_rmse, tmp_path, name, reason):
    flight, _ = faulty(clean, name, tmp_path)
    assert load_flight(flight).conic_rejects == {reason: 1}
    assert_survives(clean, name, "ukf", tmp_path, clean_rmse["ukf"])
    summary = json.loads((tmp_path / f"{name}-ukf" / "filter.json").read_text())
    assert summary["conic_rejects"] == {reason: 1}
    assert_survives(clean, name, "batch", tmp_path, clean_rmse["batch"])


@pytest.mark.parametrize("method", ["ukf", "batch"])
def test_an_imu_gap_of_two_seconds_is_bridged(clean, clean_rmse, tmp_path, method):
    assert_survives(clean, "imu-gap-2s", method, tmp_path, clean_rmse[method])
