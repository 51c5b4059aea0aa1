"""`fgloc sync`: a simulated flight whose camera clock is off by a second or two (unknown to fgloc)
is aligned to within one frame period; the aligned flight differs from the input only in its frame
and conic times and camera.time_offset; the input is untouched. The 10-seed must-show is
benchmarks/bench_sync.py."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from fgloc.app.cli import app
from fgloc.base.errors import EstimationError
from fgloc.base.flight import load_flight
from fgloc.estimation.sync import camera_attitudes, estimate_time_offset


@pytest.fixture(scope="module")
def offset_flight(tmp_path_factory):
    from fgloc.sim import simulate
    from fgloc.sim.scenarios import load_scenario

    scenario = load_scenario("flight2")
    scenario = dataclasses.replace(scenario, duration=25.0, errors=dataclasses.replace(scenario.errors, time_offset=(1.2, 1.8)))
    simulation = simulate(scenario, seed=4)
    folder = tmp_path_factory.mktemp("sync") / "flight"
    simulation.save(folder)
    return folder, simulation


def test_bird_attitude_from_the_marker_pair_matches_the_truth(offset_flight):
    from scipy.spatial.transform import Rotation

    folder, simulation = offset_flight
    frames, times, R_CL = camera_attitudes(load_flight(folder))
    world, tau = simulation.world, simulation.hidden.time_offset
    R_GB, _ = world.uav.interpolate(times + tau)
    R_GL, _ = world.bird.interpolate(times + tau)
    truth = np.swapaxes(R_GB @ world.R_BC, 1, 2) @ R_GL
    error = np.degrees(Rotation.from_matrix(np.swapaxes(truth, 1, 2) @ R_CL).magnitude())
    assert len(frames) > 300 and np.median(error) < 5.0, np.median(error)


@pytest.fixture(scope="module")
def aligned(offset_flight, tmp_path_factory):
    """The CLI's aligned flight, and the input's files as they were before."""
    folder, _ = offset_flight
    before = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
    out = tmp_path_factory.mktemp("aligned") / "flight"
    result = CliRunner().invoke(app, ["sync", str(folder), "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, before


def test_sync_finds_the_offset_within_one_frame_and_writes_the_aligned_flight(offset_flight, aligned):
    folder, simulation = offset_flight
    out, before = aligned
    document = yaml.safe_load((out / "flight.yaml").read_text())
    truth = simulation.hidden.time_offset
    found = document["camera"]["time_offset"]
    assert abs(found - truth) < 1.0 / 30.0, (found, truth)
    assert document["metadata"]["sync"]["confident"] and abs(found - truth) < 5 * document["metadata"]["sync"]["std"] + 1e-3
    for name in ("frames.csv", "conics.csv", "truth_conics.csv"):
        old, new = pd.read_csv(folder / name), pd.read_csv(out / name)
        np.testing.assert_allclose(new.t - old.t, found, atol=1e-12)
        assert new.drop(columns="t").equals(old.drop(columns="t"))
    for name in ("master.csv", "imu.csv", "ahrs.csv", "truth.csv"):
        assert (out / name).read_bytes() == before[name]
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} == before  # input untouched


def test_the_aligned_flight_needs_no_further_offset(aligned):
    again = estimate_time_offset(load_flight(aligned[0]))
    assert abs(again.offset) < 1.0 / 30.0 / 4.0, again


def test_a_flight_without_conics_is_refused(offset_flight, tmp_path):
    import shutil

    folder, _ = offset_flight
    shutil.copytree(folder, tmp_path / "bare")
    (tmp_path / "bare" / "conics.csv").unlink()
    with pytest.raises(EstimationError, match="needs conics.csv"):
        estimate_time_offset(load_flight(tmp_path / "bare"))
    result = CliRunner().invoke(app, ["sync", str(tmp_path / "bare"), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and "conics.csv" in result.output and not (tmp_path / "out").exists()
