"""`fgloc simulate` and `fgloc info`: valid output, refusal, --force, nothing half-written."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest
from typer.testing import CliRunner

import fgloc.base.errors
import fgloc.sim
from fgloc.app.cli import app
from fgloc.base.flight import load_flight
from fgloc.sim.simulator import TRUTH_CONICS_CSV

runner = CliRunner()


def _run(*args: str):
    return runner.invoke(app, list(args))


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "flight"
    result = _run("simulate", "--scenario", "flight1", "--out", str(out), "--duration", "4", "--seed", "4", "--plot")
    assert result.exit_code == 0, result.output
    return out


def test_simulate_writes_a_valid_flight_directory(simulated):
    flight = load_flight(simulated)
    assert flight.conics is not None and len(flight.conics) > 0
    assert flight.truth is not None and flight.frames is not None
    assert (simulated / TRUTH_CONICS_CSV).is_file()
    assert (simulated / "simulation.png").stat().st_size > 10_000
    meta = flight.config.metadata
    assert meta["scenario"] == "flight1" and meta["seed"] == 4 and meta["perfect"] is False
    assert "fgloc_version" in meta
    assert flight.config.camera.readout > 0
    assert abs(flight.end - flight.start - 4.0) < 1e-9


def test_simulate_refuses_a_non_empty_directory(simulated):
    before = sorted(p.name for p in simulated.iterdir())
    result = _run("simulate", "--scenario", "flight1", "--out", str(simulated), "--duration", "2")
    assert result.exit_code == 2
    assert "not empty" in result.output
    assert sorted(p.name for p in simulated.iterdir()) == before


def test_force_overwrites_a_previous_flight(tmp_path):
    out = tmp_path / "f"
    assert _run("simulate", "--scenario", "flight3", "--out", str(out), "--duration", "2").exit_code == 0
    (out / "stale.txt").write_text("old")
    result = _run("simulate", "--scenario", "flight3", "--out", str(out), "--duration", "2", "--force", "--perfect")
    assert result.exit_code == 0, result.output
    assert not (out / "stale.txt").exists()
    assert load_flight(out).config.metadata["perfect"] is True


def test_force_never_replaces_a_folder_fgloc_did_not_write(tmp_path):
    out = tmp_path / "f"
    out.mkdir()
    (out / "survey-notes.txt").write_text("mine")
    result = _run("simulate", "--scenario", "flight3", "--out", str(out), "--duration", "2", "--force")
    assert result.exit_code == 2
    assert "not written by fgloc" in result.output
    assert [p.name for p in out.iterdir()] == ["survey-notes.txt"]


def test_failure_leaves_nothing_half_written(tmp_path, monkeypatch):
    out = tmp_path / "f"
    real = fgloc.sim.write_simulation_files

    def failing(simulation, directory):
        real(simulation, directory)  # files are written, then something goes wrong
        raise fgloc.base.errors.SimulationError("injected failure")

    monkeypatch.setattr(fgloc.sim, "write_simulation_files", failing)
    result = _run("simulate", "--scenario", "flight1", "--out", str(out), "--duration", "2")
    assert result.exit_code == 2
    assert "injected failure" in result.output
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_bad_scenario_is_a_clear_error(tmp_path):
    result = _run("simulate", "--scenario", "nope", "--out", str(tmp_path / "x"))
    assert result.exit_code == 2
    assert "unknown scenario" in result.output
    assert not (tmp_path / "x").exists()


def test_render_without_renderer_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "fgloc.sim.render", None)  # import now raises ImportError
    result = _run("simulate", "--scenario", "flight1", "--out", str(tmp_path / "x"), "--duration", "1", "--render")
    assert result.exit_code == 2
    assert "fgloc.sim.render" in result.output
    assert not (tmp_path / "x").exists()


def test_render_calls_the_renderer_inside_the_atomic_directory(tmp_path, monkeypatch):
    calls = []

    def fake_render_flight(world, flight, directory, progress, scene):
        calls.append((world, flight, scene))
        assert (Path(directory) / "conics.csv").is_file()  # flight files come first
        (Path(directory) / "video.mp4").write_bytes(b"fake")
        progress(1.0)

    module = types.ModuleType("fgloc.sim.render")
    module.render_flight = fake_render_flight

    class FakeScene:
        @staticmethod
        def from_seed(seed, realism):
            return ("scene", seed, realism)

    module.Scene = FakeScene
    monkeypatch.setitem(sys.modules, "fgloc.sim.render", module)
    out = tmp_path / "r"
    result = _run("simulate", "--scenario", "flight1", "--out", str(out), "--duration", "1", "--render")
    assert result.exit_code == 0, result.output
    assert len(calls) == 1 and calls[0][1].frames is not None
    from fgloc.sim.render_camera import VideoPreset, VideoRealism

    assert calls[0][2][2] == VideoRealism.preset_named(VideoPreset.GOPRO)  # the default --video
    assert (out / "video.mp4").read_bytes() == b"fake"


def test_info(simulated):
    result = _run("info", str(simulated))
    assert result.exit_code == 0, result.output
    for text in ["imu.csv", "200.00", "master.csv", "100.00", "frames.csv", "30.00", "marker 1", "marker 2", "flight1", "rope length"]:
        assert text in result.output, text


def test_info_on_missing_directory_is_a_clear_error(tmp_path):
    result = _run("info", str(tmp_path / "missing"))
    assert result.exit_code == 2
    assert "does not exist" in result.output
