"""Properties of fgloc.base.geometry.conics: projection of circles, circle pose from a conic, ellipse
parameters, patch transform, ellipse fitting."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fgloc.base.errors import GeometryError
from fgloc.base.geometry import so3
from fgloc.base.geometry.camera import Camera, intrinsics_from_fov
from fgloc.base.geometry.conics import (
    EllipseParameters,
    algebraic_residuals,
    circle_poses_from_conic,
    circle_to_normalized_conic,
    circle_to_pixel_conic,
    coefficients_to_matrix,
    conic_to_ellipse,
    disambiguate_normals,
    ellipse_to_conic,
    fit_ellipse,
    is_ellipse,
    matrix_to_coefficients,
    normalize_conic,
    pixel_to_normalized_conic,
    sample_ellipse,
    sampson_distances,
    translate_conic,
)

# FGLOC_HYPOTHESIS_EXAMPLES raises the count for a thorough local run; the default keeps CI fast.
SETTINGS = settings(max_examples=int(os.environ.get("FGLOC_HYPOTHESIS_EXAMPLES", 120)), deadline=None)
K = intrinsics_from_fov(2704, 1520, np.radians(90.0))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _circle_points(center: np.ndarray, normal: np.ndarray, radius: float, count: int = 64) -> np.ndarray:
    a = _unit(np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0]))
    b = np.cross(normal, a)
    angles = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    return center + radius * (np.outer(np.cos(angles), a) + np.outer(np.sin(angles), b))


@st.composite
def circles(draw, min_tilt: float = 1e-3, max_tilt: float = np.radians(70.0)):
    """A circle in front of the camera, inside the field of view, seen at an angle ``tilt`` between
    its normal and the line of sight, with radius/distance in [0.003, 0.2] (a 11-cm ring at 18 m up
    to a large ring at 1 m)."""
    z = draw(st.floats(1.0, 20.0))
    x = draw(st.floats(-0.6, 0.6)) * z
    y = draw(st.floats(-0.4, 0.4)) * z
    center = np.array([x, y, z])
    relative = 10 ** draw(st.floats(np.log10(0.003), np.log10(0.2)))
    radius = relative * np.linalg.norm(center)
    tilt = draw(st.floats(min_tilt, max_tilt))
    azimuth = draw(st.floats(0.0, 2 * np.pi))
    view = -_unit(center)  # from the circle toward the camera
    a = _unit(np.cross(view, [1.0, 0.0, 0.0]))
    b = np.cross(view, a)
    normal = np.cos(tilt) * view + np.sin(tilt) * (np.cos(azimuth) * a + np.sin(azimuth) * b)
    assume(normal[2] < -1e-3)
    # The whole circle in front of the camera (its image is then an ellipse).
    assume(center[2] - radius * np.sqrt(max(0.0, 1.0 - normal[2] ** 2)) > 0.1 * center[2])
    return center, normal, radius


def _best_match(solutions, center: np.ndarray, normal: np.ndarray) -> tuple[float, float]:
    """Relative centre error and normal error of the solution closest to the truth."""
    errors = [(np.linalg.norm(s.center - center) / np.linalg.norm(center), np.linalg.norm(s.normal - normal)) for s in solutions]
    return min(errors, key=lambda e: max(e))


# --------------------------------------------------------------------------------------------
# projection and circle pose


@SETTINGS
@given(circles())
def test_projected_circle_points_lie_on_the_conic(circle) -> None:
    center, normal, radius = circle
    points = _circle_points(center, normal, radius)
    camera = Camera(K)
    pixels = camera.project(points, distorted=False)
    C = circle_to_pixel_conic(center, normal, radius, K)
    assert is_ellipse(C)
    # Sampson distance is in pixels: exact projection up to rounding.
    assert sampson_distances(C, pixels).max() < 1e-6
    normalized = points[:, :2] / points[:, 2:]
    Q = circle_to_normalized_conic(center, normal, radius)
    np.testing.assert_allclose(algebraic_residuals(Q, normalized), 0.0, atol=1e-12)
    # Q = K^T C K is the same conic as the direct normalized one.
    np.testing.assert_allclose(pixel_to_normalized_conic(C, K), Q, atol=1e-9)


@SETTINGS
@given(circles(), st.booleans())
def test_circle_pose_from_conic_recovers_truth(circle, through_pixels: bool) -> None:
    center, normal, radius = circle
    if through_pixels:
        Q = pixel_to_normalized_conic(circle_to_pixel_conic(center, normal, radius, K), K)
    else:
        Q = circle_to_normalized_conic(center, normal, radius)
    solutions = circle_poses_from_conic(Q, radius)
    assert len(solutions) == 2
    for solution in solutions:
        assert solution.center[2] > 0.0 and solution.normal[2] < 0.0
        assert abs(np.linalg.norm(solution.normal) - 1.0) < 1e-12
        # Both solutions reproduce the conic: the ambiguity is real, not a numerical artefact.
        np.testing.assert_allclose(circle_to_normalized_conic(solution.center, solution.normal, radius), normalize_conic(Q), atol=1e-7)
    center_error, normal_error = _best_match(solutions, center, normal)
    assert center_error < 1e-9 and normal_error < 1e-9, (center_error, normal_error)


@SETTINGS
@given(circles(), st.floats(1e-6, 1e3), st.booleans())
def test_circle_pose_is_invariant_to_conic_scale_and_sign(circle, scale: float, negate: bool) -> None:
    center, normal, radius = circle
    Q = circle_to_normalized_conic(center, normal, radius)
    reference = circle_poses_from_conic(Q, radius)
    scaled = circle_poses_from_conic((-1 if negate else 1) * scale * Q, radius)
    for solution in scaled:
        assert min(np.linalg.norm(solution.center - r.center) + np.linalg.norm(solution.normal - r.normal) for r in reference) < 1e-9 * np.linalg.norm(center)


@SETTINGS
@given(circles(min_tilt=0.0, max_tilt=1e-3))
def test_nearly_fronto_parallel_circle(circle) -> None:
    """Near zero tilt both solutions merge; the normal is then only determined to ~sqrt(eps)."""
    center, normal, radius = circle
    solutions = circle_poses_from_conic(circle_to_normalized_conic(center, normal, radius), radius)
    center_error, normal_error = _best_match(solutions, center, normal)
    assert center_error < 1e-9 and normal_error < 1e-7


@st.composite
def marker_pairs(draw):
    """Two coplanar markers on a bird 2-20 m in front of the camera, tilted up to 40 deg."""
    z = draw(st.floats(2.0, 20.0))
    middle = np.array([draw(st.floats(-0.5, 0.5)) * z, draw(st.floats(-0.35, 0.35)) * z, z])
    axis = _unit(np.array([np.cos(draw(st.floats(0, 2 * np.pi))), np.sin(draw(st.floats(0, 2 * np.pi))), 0.0]))
    R = so3.exp(np.radians(draw(st.floats(-40.0, 40.0))) * axis) @ so3.exp(np.array([0.0, 0.0, draw(st.floats(0, 2 * np.pi))]))
    separation = draw(st.floats(0.2, 1.0))
    normal = R @ np.array([0.0, 0.0, -1.0])
    offset = R @ np.array([0.5 * separation, 0.0, 0.0])
    radius = draw(st.sampled_from([0.1098, 0.1342, 0.045, 0.055]))
    return middle + offset, middle - offset, normal, radius


@SETTINGS
@given(marker_pairs())
def test_two_marker_disambiguation_picks_the_truth(pair) -> None:
    p1, p2, normal, radius = pair
    first = circle_poses_from_conic(pixel_to_normalized_conic(circle_to_pixel_conic(p1, normal, radius, K), K), radius)
    second = circle_poses_from_conic(pixel_to_normalized_conic(circle_to_pixel_conic(p2, normal, radius, K), K), radius)
    i, j = disambiguate_normals(first, second)
    # When the two solutions of a marker (nearly) coincide either index is right; compare values.
    np.testing.assert_allclose(first[i].normal, normal, atol=1e-8)
    np.testing.assert_allclose(second[j].normal, normal, atol=1e-8)
    np.testing.assert_allclose(first[i].center, p1, atol=1e-8 * np.linalg.norm(p1))
    np.testing.assert_allclose(second[j].center, p2, atol=1e-8 * np.linalg.norm(p2))


def test_circle_pose_rejects_non_circle_images() -> None:
    with pytest.raises(GeometryError):
        circle_poses_from_conic(np.eye(3), 0.1)  # imaginary conic: signature (3, 0)
    with pytest.raises(GeometryError):
        circle_poses_from_conic(np.zeros((3, 3)), 0.1)


# --------------------------------------------------------------------------------------------
# ellipse parameters, patch transform


@st.composite
def ellipses(draw, max_ratio: float = 0.99):
    major = draw(st.floats(2.0, 800.0))
    minor = major * draw(st.floats(0.05, max_ratio))
    return EllipseParameters(
        (draw(st.floats(-500.0, 3000.0)), draw(st.floats(-500.0, 2000.0))), major, minor, draw(st.floats(0.0, np.pi - 1e-9))
    )


def _angle_difference(a: float, b: float) -> float:
    d = (a - b) % np.pi
    return min(d, np.pi - d)


@SETTINGS
@given(ellipses())
def test_conic_ellipse_round_trip(ellipse: EllipseParameters) -> None:
    C = ellipse_to_conic(ellipse)
    assert is_ellipse(C) and abs(np.linalg.norm(C) - 1.0) < 1e-12
    back = conic_to_ellipse(C)
    scale = ellipse.major + np.hypot(*ellipse.center)
    np.testing.assert_allclose(back.center, ellipse.center, atol=1e-9 * scale)
    assert abs(back.major - ellipse.major) < 1e-8 * scale and abs(back.minor - ellipse.minor) < 1e-8 * scale
    assert 0.0 <= back.angle < np.pi
    assert _angle_difference(back.angle, ellipse.angle) < 1e-7 / (1.0 - ellipse.minor / ellipse.major)
    # Points sampled on the ellipse are on the conic (Sampson distance in px).
    points = sample_ellipse(ellipse, np.linspace(0, 2 * np.pi, 37))
    assert sampson_distances(C, points).max() < 1e-7 * scale
    # Coefficients round trip exactly.
    np.testing.assert_array_equal(coefficients_to_matrix(matrix_to_coefficients(C)), C)


@SETTINGS
@given(ellipses(), st.floats(-0.3, 0.3))
def test_sampson_distance_is_first_order_geometric(ellipse: EllipseParameters, fraction: float) -> None:
    """A point moved by delta along the ellipse's normal is at Sampson distance ~|delta|."""
    C = ellipse_to_conic(ellipse)
    theta = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    points = sample_ellipse(ellipse, theta)
    h = np.column_stack([points, np.ones(len(points))])
    normals = (h @ C)[:, :2]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    delta = fraction * ellipse.minor * 0.01
    distances = sampson_distances(C, points + delta * normals)
    np.testing.assert_allclose(distances, abs(delta), rtol=0.05, atol=1e-9 * (ellipse.major + np.hypot(*ellipse.center)))


@SETTINGS
@given(ellipses(), st.floats(-2000.0, 2000.0), st.floats(-2000.0, 2000.0))
def test_patch_transform(ellipse: EllipseParameters, dx: float, dy: float) -> None:
    """A conic fitted in a patch whose (0, 0) is image pixel (dx, dy) moves by (dx, dy)."""
    C_patch = ellipse_to_conic(ellipse)
    C_image = translate_conic(C_patch, dx, dy)
    shifted = conic_to_ellipse(C_image)
    scale = ellipse.major + np.hypot(*ellipse.center) + np.hypot(dx, dy)
    np.testing.assert_allclose(shifted.center, np.add(ellipse.center, (dx, dy)), atol=1e-8 * scale)
    assert abs(shifted.major - ellipse.major) < 1e-7 * scale and abs(shifted.minor - ellipse.minor) < 1e-7 * scale
    points = sample_ellipse(ellipse, np.linspace(0, 2 * np.pi, 19)) + [dx, dy]
    assert sampson_distances(C_image, points).max() < 1e-7 * scale
    np.testing.assert_allclose(translate_conic(C_image, -dx, -dy), C_patch, atol=1e-9 * scale**2)


@SETTINGS
@given(ellipses(), st.floats(1e-6, 1e6), st.booleans())
def test_is_ellipse_sign_and_scale_invariant(ellipse: EllipseParameters, scale: float, negate: bool) -> None:
    C = ellipse_to_conic(ellipse)
    assert is_ellipse((-1 if negate else 1) * scale * C)


def test_is_ellipse_rejects_other_conics() -> None:
    assert not is_ellipse(np.diag([1.0, -1.0, -1.0]))  # hyperbola x^2 - y^2 = 1
    assert not is_ellipse(np.array([[1.0, 0, 0], [0, 0, -0.5], [0, -0.5, 0]]))  # parabola x^2 - y = 0
    assert not is_ellipse(np.diag([1.0, 1.0, 1.0]))  # imaginary ellipse x^2 + y^2 + 1 = 0
    assert not is_ellipse(np.diag([1.0, 1.0, 0.0]))  # a single point
    assert not is_ellipse(np.diag([1.0, 0.0, -1.0]))  # two parallel lines
    assert is_ellipse(np.diag([1.0, 4.0, -1.0])) and is_ellipse(-np.diag([1.0, 4.0, -1.0]))
    with pytest.raises(GeometryError):
        conic_to_ellipse(np.diag([1.0, -1.0, -1.0]))
    with pytest.raises(GeometryError):
        normalize_conic(np.zeros((3, 3)))


# --------------------------------------------------------------------------------------------
# ellipse fitting


def _same_conic(A: np.ndarray, B: np.ndarray) -> float:
    A, B = normalize_conic(A), normalize_conic(B)
    return float(min(np.abs(A - B).max(), np.abs(A + B).max()))


@SETTINGS
@given(ellipses(), st.integers(6, 200), st.floats(np.pi / 2, 2 * np.pi), st.floats(0, 2 * np.pi))
def test_fit_ellipse_exact_on_noiseless_points(ellipse: EllipseParameters, count: int, arc: float, start: float) -> None:
    points = sample_ellipse(ellipse, start + np.linspace(0.0, arc, count))
    C = fit_ellipse(points)
    assert is_ellipse(C)
    scale = ellipse.major + np.hypot(*ellipse.center)
    assert sampson_distances(C, points).max() < 1e-8 * scale
    fitted = conic_to_ellipse(C)
    # Relative to the ellipse's size plus its distance from the pixel origin (the data's scale).
    np.testing.assert_allclose(fitted.center, ellipse.center, atol=1e-8 * scale)
    assert abs(fitted.major - ellipse.major) < 1e-8 * scale and abs(fitted.minor - ellipse.minor) < 1e-8 * scale


def test_fit_ellipse_exact_on_a_typical_ring_image() -> None:
    """A 40x25 px ring image 1000 px from the origin: conic to 1e-9 relative, centre to 1e-9 px."""
    truth = EllipseParameters((1351.5, 759.5), 40.0, 25.0, 0.3)
    points = sample_ellipse(truth, np.linspace(0.0, 2 * np.pi, 50, endpoint=False))
    C = fit_ellipse(points)
    assert _same_conic(C, ellipse_to_conic(truth)) < 1e-9
    np.testing.assert_allclose(conic_to_ellipse(C).center, truth.center, atol=1e-9)


def test_fit_ellipse_is_nearly_unbiased_on_noisy_points() -> None:
    """Monte Carlo, 0.5-px edge noise on 60 points of a 40x25-px ellipse: centre and semi-axes
    errors average out to well below the noise (the direct fit's known shrinkage is ~sigma^2/a)."""
    rng = np.random.default_rng(12)
    truth = EllipseParameters((800.0, 400.0), 40.0, 25.0, 0.7)
    clean = sample_ellipse(truth, np.linspace(0.0, 2 * np.pi, 60, endpoint=False))
    sigma, trials = 0.5, 400
    results = []
    for _ in range(trials):
        fitted = conic_to_ellipse(fit_ellipse(clean + rng.normal(0.0, sigma, clean.shape)))
        results.append([fitted.center[0] - truth.center[0], fitted.center[1] - truth.center[1], fitted.major - truth.major, fitted.minor - truth.minor])
    errors = np.array(results)
    mean, spread = errors.mean(axis=0), errors.std(axis=0)
    assert np.all(spread < 0.3)  # each fit is good to a fraction of a pixel
    assert np.all(np.abs(mean[:2]) < 4 * spread[:2] / np.sqrt(trials) + 1e-3)  # centre unbiased
    assert np.all(np.abs(mean[2:]) < 0.05)  # semi-axes: bias a small fraction of the 0.5-px noise


def test_fit_ellipse_rejects_degenerate_input() -> None:
    with pytest.raises(GeometryError, match="at least 5"):
        fit_ellipse(np.zeros((4, 2)))
    with pytest.raises(GeometryError):
        fit_ellipse(np.column_stack([np.arange(10.0), 2 * np.arange(10.0)]))  # collinear


def _arc_point_sets(rng: np.random.Generator, count: int) -> list[np.ndarray]:
    """Noisy arcs of random ellipses (3-300 points, short arcs to full turns), as the detector fits."""
    sets = []
    for _ in range(count):
        n = int(rng.integers(3, 300))
        start = rng.uniform(0.0, 2 * np.pi)
        angles = start + np.sort(rng.uniform(0.0, rng.uniform(0.3, 2 * np.pi), n))
        axes = np.sort(rng.uniform(2.0, 80.0, 2))
        ellipse = EllipseParameters(tuple(rng.uniform(-50.0, 250.0, 2)), float(axes[1]), float(axes[0]), rng.uniform(0.0, np.pi))
        sets.append(sample_ellipse(ellipse, angles) + rng.normal(0.0, rng.uniform(0.0, 2.0), (n, 2)))
    sets.append(np.column_stack([np.arange(10.0), 2 * np.arange(10.0)]))  # collinear
    sets.append(np.ones((8, 2)))  # one point repeated
    sets.append(np.zeros((4, 2)))  # too few
    return sets


def test_batched_normalization_equals_the_single_one_bit_for_bit() -> None:
    """normalize_conics (the vision refinement's) gives exactly normalize_conic's values and failures,
    on unnormalized, sign-flipped fits, a hyperbola and a zero conic."""
    from fgloc.base.geometry.conics import normalize_conics

    good = []
    for points in _arc_point_sets(np.random.default_rng(5), 150):
        try:
            good.append(fit_ellipse(points))
        except GeometryError:
            continue
    assert len(good) >= 140
    scaled = np.concatenate([np.array(good) * -3.5, [coefficients_to_matrix([1.0, 0.0, -1.0, 0.0, 0.0, -1.0]), np.zeros((3, 3))]])
    normalized, normal_ok = normalize_conics(scaled)
    for C, n, n_ok in zip(scaled, normalized, normal_ok):
        try:
            expected = normalize_conic(C)
        except GeometryError:
            assert not n_ok
            continue
        assert n_ok and np.array_equal(n, expected)
