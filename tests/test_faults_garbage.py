"""Garbage that used to give garbage with exit 0: a camera K in other units, a UAV track in mm, IMU
times in ms or on another time base, a gyro in deg/s. Each is refused before any estimate with a
typed error (exit 2) naming its likely cause; nothing is written, the inputs are untouched. And the
readers' smaller faults: a folder where a file belongs is named as such, a garbage header gives a
short message."""

from __future__ import annotations

import pytest

from fault_flights import assert_refused

GARBAGE = ["focal-1e9", "principal-point-1e7", "master-in-mm", "imu-times-ms", "imu-shifted", "gyro-deg-per-s"]


@pytest.mark.parametrize("method", ["ukf", "batch"])
@pytest.mark.parametrize("name", GARBAGE)
def test_garbage_is_refused_with_its_cause(clean, tmp_path, name, method):
    assert_refused(clean, name, method, tmp_path)


def test_a_directory_named_like_a_file_is_named_as_such(clean, tmp_path):
    message = assert_refused(clean, "imu-csv-directory", "ukf", tmp_path)
    assert "is a directory, not a file" in message


def test_a_garbage_header_gives_a_short_message(clean, tmp_path):
    message = assert_refused(clean, "garbage-header", "batch", tmp_path)
    assert "required column is missing" in message and "400 columns in all" in message


def test_a_filter_that_gates_most_fixes_says_so_with_its_own_exit_code(clean, tmp_path):
    import json

    from evaluation.faults import checksums
    from fault_flights import estimate, faulty

    flight, before = faulty(clean, "camera-mount-45deg", tmp_path)
    run = estimate("ukf", flight, tmp_path / "out")
    assert run.exit_code == 3, run.output
    summary = json.loads((tmp_path / "out" / "filter.json").read_text())
    assert summary["status"] == "failed" and summary["gated_share"] > 0.5 and "gated" in summary["diagnosis"]
    assert (tmp_path / "out" / "estimate.csv").is_file()
    accepted = estimate("ukf", flight, tmp_path / "accepted", "--accept-gated")
    assert accepted.exit_code == 0
    assert checksums(flight) == before
