"""``fgloc vision --overlay`` on a tiny rendered sequence: a decimated video OpenCV reads back with
the expected frames, a contact sheet, the fitted rings drawn where the conics are, and the conics
the same as without the overlay."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from fgloc.app.cli import app
from fgloc.base.flight import read_config
from vision.overlay import CONTACT_SHEET, OVERLAY_VIDEO, OVERLAY_WIDTH, ellipse_polyline
from vision_sequences import render_sequence


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    return render_sequence(tmp_path_factory.mktemp("overlay") / "flight", scenario="flight2", seed=11, start=4.0, count=12)


def test_overlay_video_and_contact_sheet(sequence: Path) -> None:
    result = CliRunner().invoke(app, ["vision", str(sequence), "--overlay", "--overlay-every", "3"])
    assert result.exit_code == 0, result.output
    video = cv2.VideoCapture(str(sequence / OVERLAY_VIDEO))
    frames = []
    while True:
        ok, image = video.read()
        if not ok:
            break
        frames.append(image)
    assert len(frames) == 4 and frames[0].shape[1] == OVERLAY_WIDTH
    sheet = cv2.imread(str(sequence / CONTACT_SHEET))
    assert sheet is not None and sheet.shape[1] == 4 * (OVERLAY_WIDTH // 2)
    # The first overlay frame has the first frame's outer rings drawn along their conics: it
    # differs there from the plain frame (colour itself does not survive the codec's chroma).
    conics = pd.read_csv(sequence / "conics.csv")
    camera = read_config(sequence / "flight.yaml").camera.model
    first_frame = conics.frame.min()
    image = cv2.imread(str(sequence / "images" / f"{int(first_frame):06d}.png"))
    scale = OVERLAY_WIDTH / image.shape[1]
    plain = cv2.resize(image, (OVERLAY_WIDTH, frames[0].shape[0]), interpolation=cv2.INTER_AREA).astype(int)
    outer = conics[(conics.frame == first_frame) & (conics.ring == "outer")]
    assert len(outer) >= 1
    for _, row in outer.iterrows():
        a, b, c, d, e, f = row[["a", "b", "c", "d", "e", "f"]]
        points = np.round(ellipse_polyline(np.array([[a, b, d], [b, c, e], [d, e, f]]), camera) * scale).astype(int)
        change = np.abs(frames[0][points[:, 1], points[:, 0]].astype(int) - plain[points[:, 1], points[:, 0]]).sum(axis=1)
        assert np.median(change) > 60, np.median(change)
    assert not list(sequence.glob(".*partial*"))


def test_overlay_changes_no_conic(sequence: Path) -> None:
    runner = CliRunner()
    assert runner.invoke(app, ["vision", str(sequence)]).exit_code == 0
    plain = (sequence / "conics.csv").read_text()
    assert runner.invoke(app, ["vision", str(sequence), "--overlay"]).exit_code == 0
    assert (sequence / "conics.csv").read_text() == plain
    result = runner.invoke(app, ["vision", str(sequence), "--overlay", "--overlay-every", "0"])
    assert result.exit_code == 2 and "at least 1" in result.output


def test_a_tracker_region_shows_its_psr() -> None:
    from fgloc.base.geometry.camera import Camera
    from vision.overlay import draw_overlay
    from vision.types import FrameResult, RegionRecord, Source

    image = np.full((380, 676), 128, np.uint8)
    camera = Camera(np.array([[600.0, 0, 338], [0, 600.0, 190], [0, 0, 1]]), np.zeros(5), 676, 380)
    region = RegionRecord((300.0, 150.0), 40.0, 1, Source.TRACK, True)
    plain = draw_overlay(image, FrameResult({}, [region]), camera, 0.0, 0, width=676)
    with_psr = draw_overlay(image, FrameResult({}, [RegionRecord((300.0, 150.0), 40.0, 1, Source.TRACK, True, 12.5)]), camera, 0.0, 0,
                            width=676)
    changed = np.argwhere(np.any(with_psr != plain, axis=2))
    assert len(changed) > 50  # the label's pixels
    assert changed[:, 0].min() >= 190 - 2  # under the box (its lower edge at v = 190)
