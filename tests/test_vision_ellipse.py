"""End-to-end tests of the arc-based ellipse detector on synthetic ring-marker patches."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from evaluation.ellipse_metrics import ellipse_overlap
from evaluation.ellipse_synth import MarkerPlacement, PatchSettings, random_marker_patch, render_markers
from fgloc.base.geometry.camera import Camera
from fgloc.base.geometry.conics import conic_to_ellipse, normalize_conic, sample_ellipse
from vision import DetectedEllipse, detect_ellipses, pair_rings
from vision.ellipse import DetectorConfig, Polarity


def _normal(tilt_deg: float, azimuth: float = 0.7) -> np.ndarray:
    t = np.deg2rad(tilt_deg)
    return np.array([np.sin(t) * np.cos(azimuth), np.sin(t) * np.sin(azimuth), -np.cos(t)])


def _marker_patch(seed: int, tilt: float = 30.0, radius: float = 40.0, rope=None, noise: float = 3.0, blur: float = 0.8):
    rng = np.random.default_rng(seed)
    marker = MarkerPlacement((101.3, 98.6), radius, 0.41, _normal(tilt))
    return render_markers(rng, (200, 200), [marker], rope, blur, 0.0, noise, None)


def _match(found: list[DetectedEllipse], truth_conic: np.ndarray) -> DetectedEllipse | None:
    best = max(found, key=lambda e: ellipse_overlap(e.conic, truth_conic), default=None)
    return best if best is not None and ellipse_overlap(best.conic, truth_conic) >= 0.8 else None


def _center_error(e: DetectedEllipse, truth_conic: np.ndarray) -> float:
    t = conic_to_ellipse(truth_conic)
    return float(np.hypot(e.center[0] - t.center[0], e.center[1] - t.center[1]))


def test_both_rings_found_with_subpixel_centres():
    patch = _marker_patch(1)
    found = detect_ellipses(patch.image)
    assert len(found) == 2
    for truth in patch.truth:
        match = _match(found, truth.conic)
        assert match is not None, truth.ring
        assert _center_error(match, truth.conic) < 0.1
        expected = Polarity.DARK_INSIDE if truth.ring == "outer" else Polarity.BRIGHT_INSIDE
        assert match.polarity is expected
        assert 0.9 <= match.score <= 1.0
        assert isinstance(match.conic, np.ndarray) and match.conic.shape == (3, 3)
    pairs = pair_rings(found)
    assert len(pairs) == 1 and pairs[0].outer.axes[0] > pairs[0].inner.axes[0]


def test_strong_tilt_and_blur():
    patch = _marker_patch(2, tilt=60.0, radius=50.0, noise=5.0, blur=1.5)
    found = detect_ellipses(patch.image)
    for truth in patch.truth:
        match = _match(found, truth.conic)
        assert match is not None, truth.ring
        assert _center_error(match, truth.conic) < 0.15


def test_ring_half_hidden_by_rope_is_found():
    # A wide rope through the marker's centre hides half of both edges.
    center = np.array([101.3, 98.6])
    direction = np.array([np.cos(0.4), np.sin(0.4)])
    patch = _marker_patch(3, tilt=20.0, radius=45.0, rope=(center + 22.0 * np.array([-direction[1], direction[0]]), direction, 44.0))
    outer = next(t for t in patch.truth if t.ring == "outer")
    assert 0.4 <= outer.visible <= 0.6  # the test is about a half-hidden ring
    found = detect_ellipses(patch.image)
    match = _match(found, outer.conic)
    assert match is not None
    assert _center_error(match, outer.conic) < 0.3


def test_patch_without_marker_yields_nothing():
    for seed in range(6):
        patch = random_marker_patch(np.random.default_rng(100 + seed), PatchSettings(marker=False, rope_probability=1.0))
        assert detect_ellipses(patch.image) == []


def test_roi_and_bgr_give_full_image_conics():
    patch = _marker_patch(4)
    big = np.full((400, 500), int(np.median(patch.image)), np.uint8)
    dx, dy = 170, 120
    big[dy : dy + 200, dx : dx + 200] = patch.image
    bgr = np.repeat(big[:, :, None], 3, axis=2)
    found = detect_ellipses(bgr, roi=(dx - 5, dy - 5, 210, 210))
    direct = detect_ellipses(patch.image)
    assert len(found) == len(direct) == 2
    for e in direct:
        shifted = min(found, key=lambda f: abs(f.axes[0] - e.axes[0]))
        assert shifted.center[0] == pytest.approx(e.center[0] + dx, abs=0.02)
        assert shifted.center[1] == pytest.approx(e.center[1] + dy, abs=0.02)
        points = sample_ellipse(conic_to_ellipse(shifted.conic), np.linspace(0, 6, 7))
        h = np.column_stack([points, np.ones(7)])
        assert np.allclose(np.einsum("ni,ij,nj->n", h, normalize_conic(shifted.conic), h), 0.0, atol=1e-9)


def test_camera_undistorts_edge_points():
    patch = _marker_patch(5)
    K = np.array([[300.0, 0, 10.0], [0, 300.0, 20.0], [0, 0, 1]])
    camera = Camera(K, np.array([-0.25, 0.05, 0.0, 0.0, 0.0]), 200, 200)
    raw = detect_ellipses(patch.image)
    undistorted = detect_ellipses(patch.image, camera=camera)
    assert len(raw) == len(undistorted) == 2
    for e in undistorted:
        r = min(raw, key=lambda f: abs(f.axes[0] - e.axes[0]))
        # The undistorted conic passes through the undistorted raw edge of the raw detection.
        edge = camera.undistort_pixels(sample_ellipse(conic_to_ellipse(r.conic), np.linspace(0, 2 * np.pi, 50)))
        h = np.column_stack([edge, np.ones(len(edge))])
        C = e.conic
        value = np.einsum("ni,ij,nj->n", h, C, h)
        gradient = 2.0 * (h @ C)[:, :2]
        assert np.max(np.abs(value) / np.linalg.norm(gradient, axis=1)) < 0.05
        assert abs(e.center[0] - r.center[0]) > 0.1 or abs(e.center[1] - r.center[1]) > 0.1


def test_bad_roi_raises_typed_error():
    from fgloc.base.errors import GeometryError

    with pytest.raises(GeometryError):
        detect_ellipses(np.zeros((50, 50), np.uint8), roi=(60, 60, 10, 10))


def test_small_tilted_marker_pairs_through_partner_search():
    # Outer edge 20 x 10 px, inner ~8 x 4 px and blurred: the inner ring's arcs never form a group;
    # the search guided by the outer edge finds it (and without the search it is missed).
    # (seed 9: with seed 6 the inner edge was missed only by a last-bit rounding of the profile
    # window, which the refinement no longer depends on; it is found without the search now)
    patch = _marker_patch(9, tilt=60.0, radius=20.0, noise=3.0, blur=1.4)
    inner = next(t for t in patch.truth if t.ring == "inner")
    without = detect_ellipses(patch.image, config=DetectorConfig(partner_search_support=2.0))
    assert _match(without, inner.conic) is None
    found = detect_ellipses(patch.image)
    for truth in patch.truth:
        match = _match(found, truth.conic)
        assert match is not None, truth.ring
        assert _center_error(match, truth.conic) < 0.25
    assert len(pair_rings(found)) == 1


def test_marker_preset_detections_are_those_recorded_before_the_speed_ups():
    """The marker preset (the vision pipeline's default) gives the detections recorded before the
    speed-ups of issue 15 (tests/data/ellipse_marker_detections.json: synthetic marker patches and
    full frames with two markers): the same ellipses in the same order, values to 1e-9 (bit for
    bit on the machine that recorded them; other CPUs may round numpy's last bits differently)."""
    from evaluation.ellipse_synth import random_full_image

    recorded = json.loads((Path(__file__).parent / "data" / "ellipse_marker_detections.json").read_text())
    rng = np.random.default_rng(2026)
    images = [random_marker_patch(rng, PatchSettings(marker=True)).image for _ in recorded["patches"]]
    rng = np.random.default_rng(16)
    images += [random_full_image(rng).image for _ in recorded["full"]]
    for image, expected in zip(images, recorded["patches"] + recorded["full"]):
        found = detect_ellipses(image)
        assert len(found) == len(expected)
        for e, r in zip(found, expected):
            assert e.polarity.value == r["polarity"] and e.n_points == r["n_points"]
            np.testing.assert_allclose([*e.center, *e.axes, e.angle, e.score, e.rms], [*r["center"], *r["axes"], r["angle"], r["score"], r["rms"]], rtol=0, atol=1e-9)
