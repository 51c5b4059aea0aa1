"""The general preset of the ellipse detector on images with many ellipses: a rendered photograph of
a calibration sheet (discs and black annuli, oblique, lens distortion, uneven light, blur, noise)
and, when ``FGLOC_ELSDC_DATA`` names a folder of real photographs with ground truth (images/,
ground_truth/), two of those."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from evaluation.ellipse_dataset import load_truth_images, read_truth, truth_rings
from evaluation.ellipse_metrics import DetectionScore, ellipse_overlap, score_image
from evaluation.ellipse_synth import render_calibration_pattern
from fgloc.base.errors import FlightFormatError
from fgloc.base.geometry.conics import conic_to_ellipse
from vision import DetectorConfig, Preset, detect_ellipses, pair_rings
from vision.ellipse.kernels import chain_segments


@pytest.fixture(scope="module")
def sheet():
    return render_calibration_pattern(np.random.default_rng(7), shape=(360, 480), grid=(4, 6))


def _score(found, truth) -> DetectionScore:
    score = DetectionScore()
    score_image(score, [e.conic for e in found], [t.conic for t in truth])
    return score


def test_general_preset_finds_every_disc_and_ring_edge_of_a_calibration_sheet(sheet):
    found = detect_ellipses(sheet.image, config=DetectorConfig.preset(Preset.GENERAL))
    score = _score(found, sheet.truth)
    assert len(sheet.truth) > DetectorConfig().max_refined  # more than the marker preset's fixed cap
    assert score.recall >= 0.95 and score.precision >= 0.95, score.summary()
    assert score.summary()["center_error_median"] < 0.1
    # each annulus: its outer and inner edge found as one ring pair
    rings = {t.marker for t in sheet.truth if t.ring == "outer" and t.visible == 1.0}
    centres = {(t.marker, t.ring): np.array(conic_to_ellipse(t.conic).center) for t in sheet.truth if t.ring != "disc"}
    paired = set()
    for pair in pair_rings(found):
        for marker in rings:
            if np.hypot(*(np.array(pair.outer.center) - centres[marker, "outer"])) < 1.0:
                paired.add(marker)
                # the two edges' centres agree as the truth's do (lens distortion moves them apart)
                truth_offset = np.hypot(*(centres[marker, "outer"] - centres[marker, "inner"]))
                assert abs(pair.center_distance - truth_offset) < 0.15
    assert len(paired) >= 0.95 * len(rings)


def test_marker_preset_is_unchanged_and_capped(sheet):
    # the vision pipeline's default: fixed caps, whatever the image size
    config = DetectorConfig()
    assert DetectorConfig.preset("marker") == config
    assert config.caps((2000, 3000)) == (config.max_queries, config.max_refined)
    found = detect_ellipses(sheet.image)
    assert _score(found, sheet.truth).recall < 0.9  # 24 refinements for 40 edges


def test_caps_of_the_general_preset_scale_with_the_area():
    general = DetectorConfig.preset(Preset.GENERAL)
    small, large = general.caps((100, 100)), general.caps((1000, 2000))
    assert small == (general.max_queries, general.max_refined)  # the floor
    assert large == (int(np.ceil(general.queries_per_megapixel * 2.0)), int(np.ceil(general.refined_per_megapixel * 2.0)))
    assert DetectorConfig.preset("general", max_refined=5).max_refined == 5


def test_chain_segments_split_curves_within_the_tolerance_and_keep_lines_whole():
    edges = np.zeros((120, 160), np.uint8)
    cv2.line(edges, (10, 100), (150, 100), 255, 1)
    cv2.circle(edges, (70, 50), 30, 255, 1)
    segments = chain_segments(edges, 1.0)
    ends = np.concatenate([segments[:, :2], segments[:, 2:]])
    assert np.all(edges[ends[:, 1].astype(int), ends[:, 0].astype(int)] > 0)  # ends on edge pixels
    line = segments[np.all(np.isclose(segments[:, [1, 3]], 100.0), axis=1)]
    assert len(line) == 1 and np.isclose(abs(line[0, 2] - line[0, 0]), 140.0)
    circle = segments[~np.all(np.isclose(segments[:, [1, 3]], 100.0), axis=1)]
    # chords of a radius-30 circle within 1 px of it: sagitta <= 1 px + pixel rounding
    chord = np.hypot(circle[:, 2] - circle[:, 0], circle[:, 3] - circle[:, 1])
    assert len(circle) >= 8 and np.all(chord <= 2 * np.sqrt(2 * 30 * 1.7))
    assert np.isclose(chord.sum(), 2 * np.pi * 30, rtol=0.1)


def test_truth_reader_shifts_to_pixel_centres_and_names_bad_rows(tmp_path):
    good = tmp_path / "a.txt"
    good.write_text("10.5,20.5,8,4,0.3\n30.5,20.5,4,2,0.3\n")
    conics = read_truth(good)
    e = conic_to_ellipse(conics[0])
    assert np.allclose(e.center, (10.0, 20.0)) and np.isclose(e.major, 8.0) and np.isclose(e.minor, 4.0)
    bad = tmp_path / "b.txt"
    bad.write_text("10,20,8,4,0.3\n10,20,x,4,0.3\n")
    with pytest.raises(FlightFormatError, match=r"b.txt.*row 2.*'a'"):
        read_truth(bad)
    short = tmp_path / "c.txt"
    short.write_text("10,20,8\n")
    with pytest.raises(FlightFormatError, match="row 1"):
        read_truth(short)


def test_truth_rings_pair_concentric_edges(sheet):
    truth = [t.conic for t in sheet.truth]
    pairs = truth_rings(truth)
    expected = {(i, j) for i, t in enumerate(sheet.truth) for j, u in enumerate(sheet.truth) if t.ring == "outer" and u.ring == "inner" and t.marker == u.marker}
    assert set(pairs) == expected


ELSDC = os.environ.get("FGLOC_ELSDC_DATA")


@pytest.mark.skipif(not ELSDC, reason="FGLOC_ELSDC_DATA (a folder of real photographs with images/ and ground_truth/) is not set")
@pytest.mark.parametrize("name", ["circle1img1", "ring2img1"])
def test_general_preset_on_real_photographs(name):
    photo = next(p for p in load_truth_images(Path(ELSDC), prefix=name) if p.name == name)
    found = detect_ellipses(photo.image, config=DetectorConfig.preset(Preset.GENERAL))
    score = DetectionScore()
    score_image(score, [e.conic for e in found], photo.truth)
    assert score.f_measure >= 0.95, score.summary()
    # The truth's centres carry a constant offset per image (about 0.15 px in u on most, 0.6 px on
    # circle1 and circle2: a convention of how they were made), so the test is the scatter about it.
    truth = [(c, conic_to_ellipse(c)) for c in photo.truth]
    offsets = []
    for e in found:
        best, params = min(truth, key=lambda t: np.hypot(e.center[0] - t[1].center[0], e.center[1] - t[1].center[1]) + abs(e.axes[0] - t[1].major))
        if ellipse_overlap(e.conic, best) >= 0.8:
            offsets.append(np.array(e.center) - params.center)
    offsets = np.array(offsets)
    scatter = np.hypot(*(offsets - np.median(offsets, axis=0)).T)
    assert np.median(scatter) < 0.1


def test_general_preset_finds_the_sheet_at_a_tenth_of_its_contrast(sheet):
    """A sheet photographed at a tenth of the contrast (steps of ~20 gray levels): the general
    preset's 4-level contrast floor keeps its edges, the marker preset's 12-level floor, kept by
    the frame preset, rejects them (noise and range set the threshold on ordinary photographs)."""
    gray = sheet.image.astype(np.float64)
    faint = np.clip(np.round(gray.mean() + 0.1 * (gray - gray.mean())), 0, 255).astype(np.uint8)
    general = _score(detect_ellipses(faint, config=DetectorConfig.preset(Preset.GENERAL)), sheet.truth)
    assert general.recall >= 0.9 and general.precision >= 0.95, general.summary()
    framed = _score(detect_ellipses(faint, config=DetectorConfig.preset(Preset.FRAME)), sheet.truth)
    assert framed.recall < 0.5
