"""The visual processing pipeline on tiny rendered sequences: conics against the rendered truth,
identities, tracking vs detection, image folders and video, conics.csv writing, the CLI."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from evaluation.tracking import read_truth, success_rates
from fgloc.app.cli import app
from fgloc.base.flight import read_config, read_conics
from vision.pipeline import PipelineConfig, Source, run_vision, write_conics
from vision_sequences import render_sequence


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    return render_sequence(tmp_path_factory.mktemp("vision") / "flight", scenario="flight2", seed=11, start=4.0, count=24)


def _rates(directory: Path, conics, stats) -> dict:
    truth = read_truth(directory / "truth_conics.csv", read_config(directory / "flight.yaml").camera.model)
    regions = pd.DataFrame([(r.frame, g.center[0], g.center[1], g.half_size) for r in stats.records for g in r.regions], columns=["frame", "x", "y", "half"])
    return success_rates(truth, regions, conics, [r.frame for r in stats.records])


def test_pipeline_recovers_the_rendered_conics_with_identities(sequence):
    conics, stats = run_vision(sequence, progress=lambda done, total: None)
    rates = _rates(sequence, conics, stats)
    assert rates["judged"] >= 40
    assert rates["vp"] >= 0.95 and rates["vped"] >= 0.9, rates
    assert rates["wrong_conics"] == 0
    assert rates["median_center_error_px"] < 0.5
    assert stats.frames == 24 and stats.detected_markers >= 2 and stats.tracked_markers >= 30
    assert set(conics.source) == {Source.DETECT.value, Source.TRACK.value}
    assert set(conics.ring) == {"outer", "inner"}


def test_pipeline_without_tracking_detects_every_frame(sequence):
    conics, stats = run_vision(sequence, settings=PipelineConfig(use_tracking=False), rows=range(0, 24, 4))
    assert stats.frames == 6 and stats.tracked_markers == 0
    assert _rates(sequence, conics, stats)["vped"] >= 0.9


def test_classical_fallback_when_the_model_is_absent(sequence):
    conics, stats = run_vision(sequence, settings=PipelineConfig(model=Path("no/such.onnx")), rows=range(8))
    assert _rates(sequence, conics, stats)["vped"] >= 0.9


def test_video_input_gives_the_same_conics(sequence, tmp_path):
    video_dir = tmp_path / "video"
    shutil.copytree(sequence, video_dir)
    frames = pd.read_csv(video_dir / "frames.csv")
    first = cv2.imread(str(video_dir / "images" / frames.file[0]), cv2.IMREAD_GRAYSCALE)
    writer = cv2.VideoWriter(str(video_dir / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (first.shape[1], first.shape[0]), False)
    for name in frames.file[:10]:
        writer.write(cv2.imread(str(video_dir / "images" / name), cv2.IMREAD_GRAYSCALE))
    writer.release()
    shutil.rmtree(video_dir / "images")
    frames.drop(columns="file").iloc[:10].to_csv(video_dir / "frames.csv", index=False)
    conics, stats = run_vision(video_dir)
    assert stats.frames == 10
    assert _rates(video_dir, conics, stats)["vped"] >= 0.9


def test_write_conics_keeps_the_previous_file(sequence, tmp_path):
    conics, _ = run_vision(sequence, rows=range(3))
    target = tmp_path / "out"
    target.mkdir()
    (target / "conics.csv").write_text("old\n")
    path = write_conics(target, conics)
    assert (target / "conics.previous.csv").read_text() == "old\n"
    back = read_conics(path, (1, 2))
    assert len(back) == len(conics) and np.allclose(back.coefficients, conics.coefficients)
    assert list(back.source) == list(conics.source)


def test_cli_vision_writes_conics(sequence, tmp_path):
    directory = tmp_path / "cli"
    shutil.copytree(sequence, directory)
    frames = pd.read_csv(directory / "frames.csv").iloc[:4]
    frames.to_csv(directory / "frames.csv", index=False)
    result = CliRunner().invoke(app, ["vision", str(directory)])
    assert result.exit_code == 0, result.output
    assert len(read_conics(directory / "conics.csv", (1, 2))) >= 12


def test_cli_vision_reports_a_missing_directory_cleanly(tmp_path):
    result = CliRunner().invoke(app, ["vision", str(tmp_path / "nothing")])
    assert result.exit_code == 2 and "does not exist" in result.output


def test_pipeline_through_a_fisheye(tmp_path):
    """Rendered frames through an equidistant fisheye, the camera turned 30 deg so that the bird
    is seen some 30 deg off axis: vision undistorts the edge points with the fisheye model and
    recovers the rendered conics as through the pinhole."""
    from dataclasses import replace

    from fgloc.base.geometry.camera import LensModel
    from fgloc.sim import load_scenario

    scenario = load_scenario("flight2").with_fisheye((0.05, -0.02, 0.004, -0.001))
    a = np.radians(30.0)
    R_y = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    R_BC = tuple(tuple(float(v) for v in row) for row in np.asarray(scenario.camera.R_BC) @ R_y)
    scenario = replace(scenario, camera=replace(scenario.camera, R_BC=R_BC))
    directory = render_sequence(tmp_path / "flight", scenario=scenario, seed=11, start=4.0, count=8, duration=6.0)
    assert read_config(directory / "flight.yaml").camera.model.lens is LensModel.FISHEYE_EQUIDISTANT
    conics, stats = run_vision(directory, progress=lambda done, total: None)
    rates = _rates(directory, conics, stats)
    assert rates["judged"] >= 14 and rates["vp"] >= 0.95 and rates["wrong_conics"] == 0, rates
    assert rates["median_center_error_px"] < 0.5, rates
