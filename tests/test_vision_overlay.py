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
