"""Properties of fgloc.base.geometry.camera: distortion, its inverse and its Jacobian, projection."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fgloc.base.errors import GeometryError
from fgloc.base.geometry.camera import Camera, LensModel, intrinsics_from_fov

SETTINGS = settings(max_examples=int(os.environ.get("FGLOC_HYPOTHESIS_EXAMPLES", 150)), deadline=None)
WIDTH, HEIGHT = 2704, 1520


@st.composite
def cameras(draw) -> Camera:
    """GoPro-like 2704x1520 with HFOV 60-100 deg, optional skew and off-centre principal point, and
    distortion from none to strong barrel (k1 down to -0.3) with small tangential terms."""
    K = intrinsics_from_fov(WIDTH, HEIGHT, np.radians(draw(st.floats(60.0, 100.0))))
    K[0, 2] += draw(st.floats(-30.0, 30.0))
    K[1, 2] += draw(st.floats(-30.0, 30.0))
    K[1, 1] *= draw(st.floats(0.98, 1.02))
    K[0, 1] = draw(st.sampled_from([0.0, 0.0, 0.5]))
    distortion = np.array(
        [
            draw(st.floats(-0.3, 0.1)),
            draw(st.floats(-0.05, 0.1)),
            draw(st.floats(-2e-3, 2e-3)),
            draw(st.floats(-2e-3, 2e-3)),
            draw(st.floats(-0.02, 0.02)),
        ]
    )
    return Camera(K, distortion, WIDTH, HEIGHT)


pixels = st.tuples(st.floats(0.0, WIDTH - 1.0), st.floats(0.0, HEIGHT - 1.0))


def _invertible(camera: Camera, normalized: np.ndarray) -> bool:
    """The distortion is a local diffeomorphism along the whole ray from the centre to the point
    (beyond the radius where it folds back no inverse exists)."""
    ray = np.linspace(0.0, 1.0, 50)[:, None] * normalized
    J = camera.distortion_jacobian(ray)
    return bool(np.all(np.linalg.det(J) > 0.05))


@SETTINGS
@given(cameras(), st.lists(pixels, min_size=1, max_size=8))
def test_undistort_inverts_distort_over_the_image(camera: Camera, points) -> None:
    undistorted = np.array(points)  # undistorted pixels anywhere in the image rectangle
    normalized = camera.pixels_to_normalized(undistorted)
    assume(all(_invertible(camera, n[None]) for n in normalized))
    raw = camera.distort_pixels(undistorted)
    np.testing.assert_allclose(camera.undistort_pixels(raw), undistorted, atol=1e-6)
    np.testing.assert_allclose(camera.distort_pixels(camera.undistort_pixels(raw)), raw, atol=1e-6)


def _covers_image(camera: Camera) -> bool:
    """Every raw pixel has a preimage: along the ray to each image corner, the distorted radius
    reached before the model folds back exceeds the corner's (with 2 % to spare for the small
    tangential terms). Real calibrations satisfy this; a strong barrel model on a wide K need not."""
    corners = np.array([[0.0, 0.0], [WIDTH - 1.0, 0.0], [0.0, HEIGHT - 1.0], [WIDTH - 1.0, HEIGHT - 1.0]])
    for corner in camera.pixels_to_normalized(corners):
        radius = np.linalg.norm(corner)
        ray = np.linspace(0.0, 3.0 * radius, 3000)[:, None] * (corner / radius)
        folded = np.flatnonzero(np.linalg.det(camera.distortion_jacobian(ray)) <= 0.05)
        reach = np.linalg.norm(camera.distort(ray[: folded[0] if len(folded) else len(ray)]), axis=1).max()
        if reach < 1.02 * radius:
            return False
    return True


@SETTINGS
@given(cameras(), st.lists(pixels, min_size=1, max_size=8))
def test_distort_inverts_undistort_for_raw_pixels(camera: Camera, points) -> None:
    """Raw image pixels (where the edge detector finds points) round-trip through undistortion."""
    assume(_covers_image(camera))
    raw = np.array(points)
    undistorted = camera.undistort_pixels(raw)
    np.testing.assert_allclose(camera.distort_pixels(undistorted), raw, atol=1e-6)


def test_undistort_matches_opencv() -> None:
    import cv2

    K = intrinsics_from_fov(WIDTH, HEIGHT, np.radians(90.0))
    camera = Camera(K, np.array([-0.08, 0.02, 5e-4, -3e-4, 0.0]), WIDTH, HEIGHT)
    raw = np.random.default_rng(4).uniform([0, 0], [WIDTH - 1, HEIGHT - 1], (200, 2))
    ours = camera.undistort_pixels(raw)
    theirs = cv2.undistortPoints(raw.reshape(-1, 1, 2), K, camera.distortion, P=K).reshape(-1, 2)
    # OpenCV stops its fixed point after a few iterations; agreement to its precision is enough.
    np.testing.assert_allclose(ours, theirs, atol=1e-2)
    projected = cv2.projectPoints(
        np.column_stack([camera.pixels_to_normalized(ours), np.ones(len(raw))]), np.zeros(3), np.zeros(3), K, camera.distortion
    )[0].reshape(-1, 2)
    np.testing.assert_allclose(projected, raw, atol=1e-6)


@SETTINGS
@given(cameras(), st.tuples(st.floats(-1.0, 1.0), st.floats(-0.6, 0.6)))
def test_distortion_jacobian_numerically(camera: Camera, point) -> None:
    _assert_jacobian_is_numerical(camera, np.array([point]), atol=1e-8)


def _assert_jacobian_is_numerical(camera: Camera, x: np.ndarray, atol: float) -> None:
    step = 1e-6
    numerical = np.stack([(camera.distort(x + step * e) - camera.distort(x - step * e)) / (2 * step) for e in np.eye(2)], axis=-1)
    np.testing.assert_allclose(camera.distortion_jacobian(x), numerical, atol=atol)


@SETTINGS
@given(
    cameras(),
    st.lists(st.tuples(st.floats(-5.0, 5.0), st.floats(-3.0, 3.0), st.floats(0.5, 50.0)), min_size=1, max_size=8),
)
def test_project(camera: Camera, points) -> None:
    P = np.array(points)
    undistorted = camera.project(P, distorted=False)
    # Pinhole: K (X/Z, Y/Z, 1), invariant to scaling the point along its ray.
    expected = (P / P[:, 2:]) @ camera.K.T
    np.testing.assert_allclose(undistorted, expected[:, :2], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(camera.project(3.7 * P, distorted=False), undistorted, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(camera.project(P), camera.distort_pixels(undistorted), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(camera.normalized_to_pixels(camera.pixels_to_normalized(undistorted)), undistorted, atol=1e-9)


def test_zero_distortion_is_identity_and_contains() -> None:
    K = intrinsics_from_fov(WIDTH, HEIGHT, np.radians(90.0))
    camera = Camera(K)
    pts = np.array([[0.0, 0.0], [WIDTH - 1.0, HEIGHT - 1.0], [1351.5, 759.5]])
    np.testing.assert_array_equal(camera.distort_pixels(pts), camera.undistort_pixels(pts))
    np.testing.assert_allclose(camera.undistort_pixels(pts), pts, atol=1e-12)
    # HFOV 90 deg: the point 45 deg to the right lands half a pixel beyond the last column's centre.
    np.testing.assert_allclose(camera.project(np.array([[1.0, 0.0, 1.0]]))[0], [WIDTH - 0.5, 759.5], atol=1e-9)
    assert camera.contains(pts).tolist() == [True, True, True]
    assert camera.contains(pts, margin=1.0).tolist() == [False, False, True]
    assert not camera.contains(np.array([[-0.1, 5.0]]))[0]


# --------------------------------------------------------------------------------------------
# The equidistant fisheye (cv2.fisheye, Kalibr 'equidistant')


@st.composite
def fisheye_cameras(draw) -> Camera:
    """GoPro-like 2704x1520 fisheyes with HFOV 90-150 deg, skew and off-centre principal point,
    and coefficients around those real wide lenses calibrate to (k1 up to +-0.1)."""
    D = np.array([draw(st.floats(-0.1, 0.1)), draw(st.floats(-0.05, 0.05)), draw(st.floats(-0.01, 0.01)), draw(st.floats(-0.003, 0.003))])
    K = intrinsics_from_fov(WIDTH, HEIGHT, np.radians(draw(st.floats(90.0, 150.0))), LensModel.FISHEYE_EQUIDISTANT, D)
    K[0, 2] += draw(st.floats(-30.0, 30.0))
    K[1, 2] += draw(st.floats(-30.0, 30.0))
    K[1, 1] *= draw(st.floats(0.98, 1.02))
    K[0, 1] = draw(st.sampled_from([0.0, 0.0, 0.5]))
    return Camera(K, D, WIDTH, HEIGHT, LensModel.FISHEYE_EQUIDISTANT)


def _monotonic_to_corners(camera: Camera) -> bool:
    """theta_d(theta) increases up to the image corners' distorted radius (else no inverse)."""
    corners = np.array([[0.0, 0.0], [WIDTH - 1.0, 0.0], [0.0, HEIGHT - 1.0], [WIDTH - 1.0, HEIGHT - 1.0]])
    reach = np.linalg.norm(camera.pixels_to_normalized(corners), axis=1).max()
    theta = np.linspace(0.0, 0.5 * np.pi - 1e-3, 2000)
    D = camera.distortion
    theta_d = theta * (1 + D[0] * theta**2 + D[1] * theta**4 + D[2] * theta**6 + D[3] * theta**8)
    increasing = np.flatnonzero(np.diff(theta_d) <= 0.0)
    top = theta_d[: increasing[0] + 1].max() if len(increasing) else theta_d.max()
    return bool(top > 1.01 * reach)


@SETTINGS
@given(fisheye_cameras(), st.lists(pixels, min_size=1, max_size=8))
def test_fisheye_round_trip_against_opencv(camera: Camera, points) -> None:
    """project(undistort(x)) = x for raw pixels anywhere in the image, and both directions agree
    with cv2.fisheye.distortPoints / undistortPoints."""
    import cv2

    assume(_monotonic_to_corners(camera))
    raw = np.array(points)
    normalized = camera.undistort_normalized(camera.pixels_to_normalized(raw))
    assert np.all(np.isfinite(normalized))
    np.testing.assert_allclose(camera.project(np.column_stack([normalized, np.ones(len(raw))])), raw, atol=1e-6)
    D = camera.distortion.reshape(4, 1)
    # cv2.fisheye takes the skew as alpha = K[0, 1] / fx (distortPoints) and ignores it in K.
    alpha = camera.K[0, 1] / camera.K[0, 0]
    theirs_raw = cv2.fisheye.distortPoints(normalized.reshape(-1, 1, 2), camera.K, D, alpha=alpha).reshape(-1, 2)
    np.testing.assert_allclose(theirs_raw, raw, atol=1e-6)
    if alpha == 0.0:  # cv2.fisheye.undistortPoints has no skew
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
        theirs = cv2.fisheye.undistortPoints(raw.reshape(-1, 1, 2), camera.K, D, criteria=criteria).reshape(-1, 2)
        # OpenCV's fixed-point iteration does not always converge far off axis (seen: a corner of a
        # 2704x1520 image at ~75 deg, k1 0.098, 1.3 % off while ours re-distorts to the pixel): compare
        # where OpenCV's own answer re-distorts to the pixel it came from.
        back = cv2.fisheye.distortPoints(theirs.reshape(-1, 1, 2), camera.K, D).reshape(-1, 2)
        converged = np.all(np.abs(back - raw) < 1e-6, axis=1)
        np.testing.assert_allclose(normalized[converged], theirs[converged], rtol=1e-6, atol=1e-8)


@SETTINGS
@given(fisheye_cameras(), st.tuples(st.floats(-2.0, 2.0), st.floats(-1.5, 1.5)))
def test_fisheye_distortion_jacobian_numerically(camera: Camera, point) -> None:
    _assert_jacobian_is_numerical(camera, np.array([point]), atol=1e-7)


def test_fisheye_at_the_axis_and_beyond_the_image_circle() -> None:
    D = np.array([0.05, -0.02, 0.004, -0.001])
    K = intrinsics_from_fov(WIDTH, HEIGHT, np.radians(120.0), LensModel.FISHEYE_EQUIDISTANT, D)
    camera = Camera(K, D, WIDTH, HEIGHT, LensModel.FISHEYE_EQUIDISTANT)
    # On the axis the model is the identity to first order with the curvature 2 k1 - 2/3.
    np.testing.assert_allclose(camera.distortion_jacobian(np.zeros((1, 2)))[0], np.eye(2), atol=1e-12)
    tiny = np.array([[1e-9, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(camera.undistort_normalized(camera.distort(tiny)), tiny, atol=1e-15)
    # The HFOV passes through the lens: a ray 60 deg off axis lands on the image's side edge.
    edge = camera.project(np.array([[np.sin(np.radians(60.0)), 0.0, np.cos(np.radians(60.0))]]))[0]
    np.testing.assert_allclose(edge[0], K[0, 2] + 0.5 * WIDTH, atol=1e-9)
    # A distorted radius no ray in front of the camera reaches (theta >= 90 deg) has no preimage.
    far = camera.undistort_normalized(np.array([[3.0, 0.0], [0.3, 0.2]]))
    assert np.all(np.isnan(far[0])) and np.all(np.isfinite(far[1]))


def test_camera_refuses_a_coefficient_count_that_does_not_fit_its_lens() -> None:
    K = intrinsics_from_fov(WIDTH, HEIGHT, np.radians(90.0))
    with pytest.raises(GeometryError, match="fisheye model has 4"):
        Camera(K, np.zeros(5), WIDTH, HEIGHT, LensModel.FISHEYE_EQUIDISTANT)
    with pytest.raises(GeometryError, match="pinhole model has 5"):
        Camera(K, np.zeros(4), WIDTH, HEIGHT)
