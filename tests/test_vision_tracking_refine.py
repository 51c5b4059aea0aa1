"""Seeded ring refinement: re-measuring a moved ring from its previous ellipse."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fgloc.base.geometry.camera import Camera, intrinsics_from_fov
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, ellipse_to_conic
from vision.tracking.refine import RefineConfig, refine_ring

CAMERA = Camera(intrinsics_from_fov(640, 480, np.radians(90.0)), np.zeros(5), 640, 480)


def ring_image(centers, radius, shape=(128, 128), rng=None, inner_ratio=0.41, noise=3.0):
    """Ring markers rendered exactly: 8x supersampled hard discs averaged down, so the 50 % level
    of every edge lies on the true circle; plus noise."""
    factor = 8
    h, w = shape
    y, x = np.mgrid[0 : h * factor, 0 : w * factor]
    u, v = (x + 0.5) / factor - 0.5, (y + 0.5) / factor - 0.5
    image = np.full((h * factor, w * factor), 210.0, np.float32)
    for cx, cy in centers:
        rho = np.hypot(u - cx, v - cy)
        image[(rho < radius) & (rho >= inner_ratio * radius)] = 25.0
    image = image.reshape(h, factor, w, factor).mean(axis=(1, 3))
    image += (rng or np.random.default_rng(0)).normal(0.0, noise, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


def circle(cx, cy, r):
    return ellipse_to_conic(EllipseParameters((cx, cy), r, r, 0.0))


@pytest.mark.parametrize("shift", [(0.0, 0.0), (3.0, -2.0), (-5.0, 4.0)])
def test_refine_recovers_a_moved_ring(shift):
    rng = np.random.default_rng(0)
    cx, cy, r = 64.3, 63.6, 26.0
    image = cv2.GaussianBlur(ring_image([(cx, cy)], r, rng=rng), (0, 0), 0.8)
    # Last frame the ring was `shift` away, 1 px larger; the tracker says it moved by `shift`.
    previous = circle(cx - shift[0] - 0.7, cy - shift[1] + 0.5, r + 1.0)
    outer = refine_ring(image, previous, (shift[0] + 0.7, shift[1] - 0.5), True, CAMERA)
    inner = refine_ring(image, circle(cx - shift[0], cy - shift[1], 0.41 * r), shift, False, CAMERA)
    assert outer is not None and inner is not None
    for refined, radius in ((outer, r), (inner, 0.41 * r)):
        e = conic_to_ellipse(refined.conic)
        assert e.center == pytest.approx((cx, cy), abs=0.15)
        assert e.major == pytest.approx(radius, abs=0.3) and e.minor == pytest.approx(radius, abs=0.3)
        assert refined.support > 0.9 and refined.rms < 0.3


@pytest.mark.parametrize("blur", [0.6, 1.2])
def test_curvature_correction_removes_the_blurred_rings_shrink(blur):
    # A blurred disk's derivative maximum lies blur^2 / (2R) inside it: both rings measure small,
    # the inner (smaller R) more, unless the refinement moves each edge out by its curvature shift.
    r = 26.0
    errors = {False: [], True: []}
    for cx, cy in [(64.3, 63.6), (63.8, 64.45), (64.1, 64.05)]:
        image = cv2.GaussianBlur(ring_image([(cx, cy)], r, noise=0.0), (0, 0), blur)
        for corrected in (False, True):
            config = RefineConfig(curvature=corrected)
            for radius, dark_inside in ((r, True), (0.41 * r, False)):
                found = refine_ring(image, circle(cx, cy, radius), (0.0, 0.0), dark_inside, CAMERA, config)
                e = conic_to_ellipse(found.conic)
                errors[corrected].append(np.sqrt(e.major * e.minor) - radius)
    plain, corrected = np.array(errors[False]).reshape(3, 2), np.array(errors[True]).reshape(3, 2)
    expected = -(blur**2) / (2.0 * np.array([r, 0.41 * r]))
    assert np.all(plain.mean(axis=0) < 0.6 * expected)  # at least the blur's own share of the shrink
    assert np.all(np.abs(corrected.mean(axis=0)) < 0.25 * np.abs(plain.mean(axis=0)))


def test_refine_ignores_a_rope_across_the_ring():
    rng = np.random.default_rng(1)
    cx, cy, r = 64.0, 64.0, 26.0
    image = ring_image([(cx, cy)], r, rng=rng)
    cv2.line(image, (44, 0), (64, 127), 120, 5, cv2.LINE_AA)  # grey rope over the ring
    image = cv2.GaussianBlur(image, (0, 0), 0.8)
    outer = refine_ring(image, circle(cx + 1.0, cy, r), (-1.0, 0.0), True, CAMERA)
    assert outer is not None
    e = conic_to_ellipse(outer.conic)
    assert e.center == pytest.approx((cx, cy), abs=0.2) and e.major == pytest.approx(r, abs=0.4)
    assert outer.support < 0.98  # the samples under the rope were dropped


def test_refine_rejects_missing_or_wrong_edges():
    rng = np.random.default_rng(2)
    blank = ring_image([], 26.0, rng=rng)
    assert refine_ring(blank, circle(64, 64, 26), (0, 0), True, CAMERA) is None
    image = ring_image([(64, 64)], 26.0, rng=rng)
    # A prediction far too large (another ellipse size) does not snap onto the ring.
    assert refine_ring(image, circle(64, 64, 40), (0, 0), True, CAMERA) is None


def test_undistort_pixels_of_a_fisheye_matches_the_camera_model():
    import numpy as np

    from fgloc.base.geometry.camera import Camera, LensModel, intrinsics_from_fov
    from vision.tracking.refine import undistort_pixels

    D = np.array([0.05, -0.02, 0.004, -0.001])
    camera = Camera(intrinsics_from_fov(2704, 1520, np.radians(120.0), LensModel.FISHEYE_EQUIDISTANT, D), D, 2704, 1520, LensModel.FISHEYE_EQUIDISTANT)
    raw = np.random.default_rng(3).uniform([0, 0], [2703, 1519], (300, 2))
    np.testing.assert_allclose(undistort_pixels(camera, raw), camera.undistort_pixels(raw), atol=1e-6)
