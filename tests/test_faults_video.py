"""Faults of a flight's frames: a video or image folder holding half the frames frames.csv lists is
a typed error naming both counts and both files, or with --allow-frame-mismatch a warning listing
the frames processed; an unknown tracker is refused before any work; the inputs are never touched."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import cv2
import pandas as pd
import pytest
from typer.testing import CliRunner

from fgloc.app.cli import app
from fgloc.base.errors import FglocError, InconsistentFlightError
from vision.pipeline import run_vision
from vision_sequences import render_sequence

FRAMES = 8


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> Path:
    return render_sequence(tmp_path_factory.mktemp("faults_video") / "flight", seed=11, start=4.0, count=FRAMES, duration=6.0)


def _checksums(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.rglob("*")) if p.is_file()}


def _half_the_images(rendered: Path, directory: Path) -> Path:
    shutil.copytree(rendered, directory)
    for name in pd.read_csv(directory / "frames.csv").file[FRAMES // 2 :]:
        (directory / "images" / name).unlink()
    return directory


def _half_the_video(rendered: Path, directory: Path) -> Path:
    """video.mp4 of the first half of the frames, frames.csv still listing all of them."""
    shutil.copytree(rendered, directory)
    frames = pd.read_csv(directory / "frames.csv")
    images = [cv2.imread(str(directory / "images" / name), cv2.IMREAD_GRAYSCALE) for name in frames.file[: FRAMES // 2]]
    writer = cv2.VideoWriter(str(directory / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, images[0].shape[::-1], False)
    for image in images:
        writer.write(image)
    writer.release()
    shutil.rmtree(directory / "images")
    frames.drop(columns="file").to_csv(directory / "frames.csv", index=False)
    return directory


@pytest.mark.parametrize("cut, source", [(_half_the_images, "images"), (_half_the_video, "video.mp4")])
def test_half_the_frames_is_a_typed_error_naming_both_counts_and_files(rendered, tmp_path, cut, source):
    directory = cut(rendered, tmp_path / "flight")
    before = _checksums(directory)
    with pytest.raises(InconsistentFlightError) as caught:
        run_vision(directory)
    message = str(caught.value)
    assert f"lists {FRAMES} frames but " in message and f" {FRAMES // 2} " in message, message
    assert str(directory / "frames.csv") in message and str(directory / source) in message, message
    assert set(caught.value.files) == {str(directory / "frames.csv"), str(directory / source)}
    assert "--allow-frame-mismatch" in message and len(message.replace(str(directory), "")) <= 400
    result = CliRunner().invoke(app, ["vision", str(directory)])
    assert result.exit_code == 2, result.output  # a typed error, not a traceback
    assert f"lists {FRAMES} frames" in " ".join(result.output.split())
    assert _checksums(directory) == before  # no input changed, no output written


def test_allowed_mismatch_processes_the_frames_both_have_with_a_warning(rendered, tmp_path):
    directory = _half_the_images(rendered, tmp_path / "flight")
    before = _checksums(directory)
    frames = pd.read_csv(directory / "frames.csv")
    result = CliRunner().invoke(app, ["vision", str(directory), "--allow-frame-mismatch"])
    assert result.exit_code == 0, result.output
    output = " ".join(result.output.split())
    kept = frames.frame[: FRAMES // 2].tolist()
    assert "warning:" in output and f"processed {FRAMES // 2} frames ({kept[0]}-{kept[-1]})" in output, output
    after = _checksums(directory)
    assert {k: after[k] for k in before} == before and set(after) - set(before) == {"conics.csv"}
    conics = pd.read_csv(directory / "conics.csv")
    assert len(conics) and set(conics.frame) <= set(kept)


def test_the_error_is_an_fgloc_error_for_every_caller(rendered, tmp_path):
    directory = _half_the_video(rendered, tmp_path / "flight")
    with pytest.raises(FglocError):
        run_vision(directory, rows=range(2))  # a segment of an inconsistent flight is refused too


def test_an_unknown_tracker_is_refused_before_the_work(rendered, tmp_path):
    directory = tmp_path / "flight"
    shutil.copytree(rendered, directory)
    before = _checksums(directory)
    result = CliRunner().invoke(app, ["vision", str(directory), "--tracker", "nope"])
    assert result.exit_code == 2 and "'nope'" in result.output and "kcf" in result.output, result.output
    assert _checksums(directory) == before
