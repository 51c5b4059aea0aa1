"""fgloc.app.isolation: a step run in a process of its own gives the result it gives here, relays
its progress, and a child that fails or dies is a typed error naming the step."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from fgloc.app.isolation import run_here, run_isolated
from fgloc.base.errors import EstimationError
from fgloc.base.flight import load_flight
from fgloc.sim import simulate


@pytest.fixture(scope="module")
def flight_dir(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("isolation") / "flight"
    simulate("flight2", seed=3, duration=4.0).save(directory)
    return directory


def _summary(flight, scale: float, report) -> dict:
    """What the child saw of the flight (module level: the child imports it by name)."""
    report("summary", 0.5)
    return {"imu": flight.imu.gyro * scale, "truth": flight.truth is not None, "pid": os.getpid()}


def _fails(flight, report) -> None:
    raise ValueError("no usable conic\nsecond line")


def _dies(flight, report) -> None:
    os._exit(7)


def test_child_result_equals_here_and_progress_comes_back(flight_dir: Path, tmp_path: Path) -> None:
    seen = []
    isolated = run_isolated(_summary, flight_dir, (2.0,), tmp_path, lambda stage, f: seen.append((stage, f)))
    here = run_here(_summary, load_flight(flight_dir, truth=False), (2.0,))
    np.testing.assert_array_equal(isolated["imu"], here["imu"])
    assert isolated["pid"] != os.getpid() and not isolated["truth"]
    assert ("summary", 0.5) in seen
    assert run_isolated(_summary, flight_dir, (1.0,), tmp_path, truth=True)["truth"]
    assert not list(tmp_path.iterdir()), "job and result files are removed"


def test_a_failing_or_dying_child_is_a_typed_error(flight_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(EstimationError, match=r"checks: ValueError: no usable conic$"):
        run_isolated(_fails, flight_dir, (), tmp_path, label="checks")
    with pytest.raises(EstimationError, match="_dies: its process ended with exit code 7 and no result"):
        run_isolated(_dies, flight_dir, (), tmp_path)
    assert not list(tmp_path.iterdir())
