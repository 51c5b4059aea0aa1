"""``fgloc detect-ellipses`` on folders and globs: the CSV's columns and conventions, overlays,
atomic output, inputs untouched, typed errors for bad input."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from evaluation.ellipse_synth import render_calibration_pattern
from fgloc.app.cli import app
from fgloc.app.detect import COLUMNS, resolve_images
from fgloc.base.errors import FlightFormatError
from fgloc.base.geometry.conics import conic_to_ellipse

runner = CliRunner()


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    folder = tmp_path_factory.mktemp("photos")
    sheets = []
    for k in range(2):
        sheet = render_calibration_pattern(np.random.default_rng(20 + k), shape=(240, 320), grid=(3, 4))
        cv2.imwrite(str(folder / f"sheet{k}.png"), sheet.image)
        sheets.append(sheet)
    (folder / "notes.txt").write_text("not an image")
    return folder, sheets


def _said(result) -> str:
    return " ".join(result.output.split())  # (rich wraps long messages)


def _digest(folder) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_folder_to_csv_and_overlays(photos, tmp_path):
    folder, sheets = photos
    before = _digest(folder)
    out = tmp_path / "found"
    result = runner.invoke(app, ["detect-ellipses", str(folder), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert _digest(folder) == before  # inputs untouched
    text = (out / "detections.csv").read_text().splitlines()
    assert text[0] == ",".join(COLUMNS)
    table = pd.read_csv(out / "detections.csv")
    assert set(table["image"]) == {"sheet0.png", "sheet1.png"}
    assert (table["a"] >= table["b"]).all() and table["theta"].between(0.0, np.pi).all()
    assert set(table["polarity"]) == {"dark_inside", "bright_inside"}
    # every annulus: one pair id shared by its outer (dark inside) and inner edge; discs unpaired
    for name, sheet in zip(("sheet0.png", "sheet1.png"), sheets):
        rows = table[table["image"] == name]
        paired = rows.dropna(subset=["pair"])
        assert all(sorted(group["polarity"]) == ["bright_inside", "dark_inside"] for _, group in paired.groupby("pair"))
        n_rings = sum(t.ring == "outer" for t in sheet.truth)
        assert paired["pair"].nunique() == n_rings
        # centres in OpenCV pixel-centre coordinates: each disc's truth centre has a row within 0.1 px
        for t in sheet.truth:
            centre = conic_to_ellipse(t.conic).center
            assert np.min(np.hypot(rows["xc"] - centre[0], rows["yc"] - centre[1])) < 0.1
    for name in ("sheet0.png", "sheet1.png"):
        overlay = cv2.imread(str(out / f"{name}.overlay.png"))
        assert overlay is not None and overlay.shape[:2] == (240, 320)


def test_glob_and_preset(photos, tmp_path):
    folder, _ = photos
    out = tmp_path / "found"
    result = runner.invoke(app, ["detect-ellipses", str(folder / "sheet1.*"), "--out", str(out), "--preset", "marker"])
    assert result.exit_code == 0, result.output
    assert set(pd.read_csv(out / "detections.csv")["image"]) == {"sheet1.png"}
    result = runner.invoke(app, ["detect-ellipses", str(folder), "--out", str(tmp_path / "x"), "--preset", "fancy"])
    assert result.exit_code == 2 and "unknown preset 'fancy'" in _said(result)
    assert not (tmp_path / "x").exists()


def test_existing_output_needs_force_and_an_input_folder_is_refused(photos, tmp_path):
    folder, _ = photos
    out = tmp_path / "found"
    assert runner.invoke(app, ["detect-ellipses", str(folder), "--out", str(out)]).exit_code == 0
    first = (out / "detections.csv").read_text()
    again = runner.invoke(app, ["detect-ellipses", str(folder), "--out", str(out)])
    assert again.exit_code == 2 and "not empty" in _said(again)
    assert (out / "detections.csv").read_text() == first
    assert runner.invoke(app, ["detect-ellipses", str(folder / "sheet0.png"), "--out", str(out), "--force"]).exit_code == 0
    assert set(pd.read_csv(out / "detections.csv")["image"]) == {"sheet0.png"}
    before = _digest(folder)
    onto = runner.invoke(app, ["detect-ellipses", str(folder), "--out", str(folder), "--force"])
    assert onto.exit_code == 2 and _digest(folder) == before


def test_bad_inputs_name_the_file(photos, tmp_path):
    folder, _ = photos
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG not really")
    result = runner.invoke(app, ["detect-ellipses", str(broken), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "broken.png" in _said(result) and "not a readable image" in _said(result)
    assert not (tmp_path / "o").exists()  # nothing half-written
    missing = runner.invoke(app, ["detect-ellipses", str(tmp_path / "nope.png"), "--out", str(tmp_path / "o")])
    assert missing.exit_code == 2 and "nope.png" in _said(missing)
    with pytest.raises(FlightFormatError, match="matches no image"):
        resolve_images([str(tmp_path / "*.jpg")])
    twin = tmp_path / "twin"
    twin.mkdir()
    (twin / "sheet0.png").write_bytes((folder / "sheet0.png").read_bytes())
    with pytest.raises(FlightFormatError, match="two images are named 'sheet0.png'"):
        resolve_images([folder, twin])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FlightFormatError, match="no image file"):
        resolve_images([empty])
