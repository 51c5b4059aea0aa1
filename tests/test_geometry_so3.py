"""Properties of fgloc.base.geometry.so3: exp/log, hat/vee, Jacobians, quaternions, means, over stacks."""

from __future__ import annotations

import os

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fgloc.base.geometry import so3

# FGLOC_HYPOTHESIS_EXAMPLES raises the count for a thorough local run; the default keeps CI fast.
SETTINGS = settings(max_examples=int(os.environ.get("FGLOC_HYPOTHESIS_EXAMPLES", 150)), deadline=None)

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
vectors = st.tuples(finite, finite, finite).map(np.array)
units = vectors.filter(lambda v: np.linalg.norm(v) > 1e-3).map(lambda v: v / np.linalg.norm(v))
# Angles covering the Taylor branch (< 1e-4), its edge, the generic range and the approach to pi.
angles = st.one_of(
    st.floats(0.0, 1e-4),
    st.floats(1e-6, 1e-2),
    st.floats(1e-2, np.pi - 1e-2),
    st.floats(np.pi - 1e-2, np.pi - 1e-9),
    st.floats(np.pi - 1e-3, np.pi),
)
rotation_vectors = st.builds(lambda axis, angle: axis * angle, units, angles)
# Below pi - 1e-3 the rotation vector is unique and every Jacobian formula is well conditioned.
moderate = st.builds(lambda axis, angle: axis * angle, units, st.floats(0.0, 3.0))


def _is_rotation(R: np.ndarray) -> bool:
    return np.allclose(R @ R.T, np.eye(3), atol=1e-12) and abs(np.linalg.det(R) - 1.0) < 1e-12


def _rotation_distance(R1: np.ndarray, R2: np.ndarray) -> float:
    return float(np.linalg.norm(Rotation.from_matrix(R1.T @ R2).as_rotvec()))


@SETTINGS
@given(vectors, vectors)
def test_hat_is_cross_product_and_vee_inverts_it(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(so3.hat(a) @ b, np.cross(a, b), atol=1e-12)
    np.testing.assert_array_equal(so3.vee(so3.hat(a)), a)
    np.testing.assert_array_equal(so3.hat(a), -so3.hat(a).T)


@SETTINGS
@given(rotation_vectors)
def test_exp_matches_scipy_and_is_a_rotation(phi: np.ndarray) -> None:
    R = so3.exp(phi)
    assert _is_rotation(R)
    np.testing.assert_allclose(R, Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)


@SETTINGS
@given(rotation_vectors)
def test_log_inverts_exp_including_near_zero_and_pi(phi: np.ndarray) -> None:
    R = so3.exp(phi)
    recovered = so3.log(R)
    theta = np.linalg.norm(phi)
    assert np.linalg.norm(recovered) <= np.pi + 1e-12
    # exp(log(R)) == R to machine precision, everywhere.
    np.testing.assert_allclose(so3.exp(recovered), R, atol=1e-14)
    if theta < np.pi - 1e-6:
        # The vector itself is unique below pi; relative precision holds down to tiny angles.
        assert np.linalg.norm(recovered - phi) <= 1e-9 * theta
    else:
        # At pi, phi and -phi are the same rotation: either is correct.
        error = min(np.linalg.norm(recovered - phi), np.linalg.norm(recovered + phi))
        assert error < 1e-6


def test_log_exactly_at_pi_and_identity() -> None:
    for axis in np.eye(3):
        R = so3.exp(np.pi * axis)
        np.testing.assert_allclose(np.abs(so3.log(R)), np.pi * axis, atol=1e-12)
    diagonal = np.diag([-1.0, -1.0, 1.0])  # exactly pi about z
    np.testing.assert_allclose(np.abs(so3.log(diagonal)), [0.0, 0.0, np.pi], atol=1e-15)
    np.testing.assert_array_equal(so3.log(np.eye(3)), np.zeros(3))


@SETTINGS
@given(rotation_vectors)
def test_exp_of_log_on_random_rotations(phi: np.ndarray) -> None:
    R = Rotation.from_rotvec(phi).as_matrix()
    np.testing.assert_allclose(so3.exp(so3.log(R)), R, atol=1e-14)


def _numerical(function, phi: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Central differences of a map R^3 -> R^3."""
    columns = []
    for k in range(3):
        d = np.zeros(3)
        d[k] = step
        columns.append((function(phi + d) - function(phi - d)) / (2 * step))
    return np.column_stack(columns)


@SETTINGS
@given(moderate)
def test_right_and_left_jacobians_numerically(phi: np.ndarray) -> None:
    R = so3.exp(phi)
    # exp(phi + d) = exp(phi) exp(J_r d)  ->  J_r = d/dd log(exp(phi)^T exp(phi + d)) at 0
    right = _numerical(lambda x: so3.log(R.T @ so3.exp(x)), phi)
    left = _numerical(lambda x: so3.log(so3.exp(x) @ R.T), phi)
    np.testing.assert_allclose(so3.right_jacobian(phi), right, atol=1e-8)
    np.testing.assert_allclose(so3.left_jacobian(phi), left, atol=1e-8)
    np.testing.assert_allclose(so3.left_jacobian(phi), so3.right_jacobian(phi).T, atol=1e-14)


@SETTINGS
@given(moderate)
def test_inverse_jacobians(phi: np.ndarray) -> None:
    np.testing.assert_allclose(so3.right_jacobian_inverse(phi) @ so3.right_jacobian(phi), np.eye(3), atol=1e-11)
    np.testing.assert_allclose(so3.left_jacobian_inverse(phi) @ so3.left_jacobian(phi), np.eye(3), atol=1e-11)
    # The inverse is the derivative of log: log(exp(phi) exp(d)) ~= phi + J_r^-1 d.
    R = so3.exp(phi)
    numerical = _numerical(lambda d: so3.log(R @ so3.exp(d)), np.zeros(3))
    np.testing.assert_allclose(so3.right_jacobian_inverse(phi), numerical, atol=1e-8)


@SETTINGS
@given(st.builds(lambda axis, angle: axis * angle, units, st.floats(0.0, 2e-4)))
def test_jacobians_continuous_across_the_small_angle_branch(phi: np.ndarray) -> None:
    """The Taylor branch below 1e-4 and the closed form above agree (no jump at the switch)."""
    theta = np.linalg.norm(phi)
    assume(theta > 0)
    K = so3.hat(phi)
    exact_b = 0.5 - theta**2 / 24 + theta**4 / 720
    exact_c = 1 / 6 - theta**2 / 120 + theta**4 / 5040
    np.testing.assert_allclose(so3.right_jacobian(phi), np.eye(3) - exact_b * K + exact_c * K @ K, atol=1e-14)
    d = 1 / 12 + theta**2 / 720 + theta**4 / 30240
    np.testing.assert_allclose(so3.right_jacobian_inverse(phi), np.eye(3) + 0.5 * K + d * K @ K, atol=1e-14)


quaternions = st.tuples(finite, finite, finite, finite).filter(lambda q: np.linalg.norm(q) > 1e-3).map(np.array)


@SETTINGS
@given(quaternions)
def test_quaternion_conventions_and_round_trip(q: np.ndarray) -> None:
    R = so3.quaternion_to_matrix(q)
    assert _is_rotation(R)
    unit = q / np.linalg.norm(q)
    # Hamilton scalar first == scipy's scalar-last convention after reordering.
    np.testing.assert_allclose(R, Rotation.from_quat(so3.wxyz_to_xyzw(unit)).as_matrix(), atol=1e-14)
    back = so3.matrix_to_quaternion(R)
    assert back[0] >= 0.0
    assert abs(np.linalg.norm(back) - 1.0) < 1e-14
    # q and -q are the same rotation; with qw = 0 both signs satisfy qw >= 0.
    assert min(np.abs(back - unit).max(), np.abs(back + unit).max()) < 1e-12
    if unit[0] > 1e-9:
        np.testing.assert_allclose(back, unit, atol=1e-12)


@SETTINGS
@given(rotation_vectors)
def test_matrix_to_quaternion_near_pi_and_branches(phi: np.ndarray) -> None:
    R = so3.exp(phi)
    np.testing.assert_allclose(so3.quaternion_to_matrix(so3.matrix_to_quaternion(R)), R, atol=1e-14)


def test_quaternion_of_known_rotations() -> None:
    # 90 deg about z: q = (cos 45, 0, 0, sin 45) maps x to y (R_XY p_Y convention, active rotation).
    R = so3.quaternion_to_matrix(np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]))
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(so3.matrix_to_quaternion(np.diag([1.0, -1.0, -1.0])), [0.0, 1.0, 0.0, 0.0], atol=1e-15)


batches = st.lists(rotation_vectors, min_size=1, max_size=6).map(np.array)


@SETTINGS
@given(batches)
def test_leading_dimensions_agree_with_single_elements(phis: np.ndarray) -> None:
    """Every map over (N, ...) stacks equals the map of each element; (2, N, ...) keeps its shape."""
    Rs = so3.exp(phis)
    # The stacked exp is scipy's Rodrigues, the single one the closed form: equal to the last bits.
    np.testing.assert_allclose(Rs, np.array([so3.exp(p) for p in phis]), atol=1e-15)
    np.testing.assert_array_equal(so3.log(Rs), np.array([so3.log(R) for R in Rs]))
    np.testing.assert_array_equal(so3.hat(phis), np.array([so3.hat(p) for p in phis]))
    np.testing.assert_array_equal(so3.vee(so3.hat(phis)), phis)
    for jacobian in (so3.right_jacobian, so3.left_jacobian, so3.right_jacobian_inverse, so3.left_jacobian_inverse):
        np.testing.assert_array_equal(jacobian(phis), np.array([jacobian(p) for p in phis]))
    q = so3.matrix_to_quaternion(Rs)
    # Stacks are scipy's Shepperd, single matrices the one written out: equal to the last bits.
    np.testing.assert_allclose(q, np.array([so3.matrix_to_quaternion(R) for R in Rs]), atol=1e-15)
    np.testing.assert_array_equal(so3.quaternion_to_matrix(q), np.array([so3.quaternion_to_matrix(x) for x in q]))
    np.testing.assert_array_equal(so3.project_to_so3(Rs), np.array([so3.project_to_so3(R) for R in Rs]))
    grid = phis[None].repeat(2, axis=0)
    R_grid = so3.exp(grid)
    assert R_grid.shape == grid.shape[:-1] + (3, 3)
    np.testing.assert_allclose(R_grid[1], Rs, atol=1e-15)
    np.testing.assert_array_equal(so3.log(R_grid)[1], so3.log(R_grid[1]))
    assert so3.matrix_to_quaternion(R_grid).shape == grid.shape[:-1] + (4,)
    assert so3.right_jacobian(grid).shape == grid.shape[:-1] + (3, 3)


@SETTINGS
@given(batches)
def test_group_laws_over_stacks(phis: np.ndarray) -> None:
    """exp(phi) exp(-phi) = I, log(R^T) = -log(R) and exp(log(R)) = R, element by element."""
    Rs = so3.exp(phis)
    Rt = np.swapaxes(Rs, -1, -2)
    np.testing.assert_allclose(Rs @ so3.exp(-phis), np.broadcast_to(np.eye(3), Rs.shape), atol=1e-14)
    np.testing.assert_allclose(Rs @ Rt, np.broadcast_to(np.eye(3), Rs.shape), atol=1e-14)
    np.testing.assert_allclose(so3.exp(so3.log(Rs)), Rs, atol=1e-14)
    below_pi = np.linalg.norm(phis, axis=-1) < np.pi - 1e-6
    np.testing.assert_allclose(so3.log(Rt)[below_pi], -so3.log(Rs)[below_pi], atol=1e-12)


@SETTINGS
@given(st.lists(quaternions, min_size=1, max_size=6).map(np.array))
def test_scipy_order_helpers(q: np.ndarray) -> None:
    """The scalar-last reordering is the one scipy reads, and the two helpers invert each other."""
    xyzw = so3.wxyz_to_xyzw(q)
    np.testing.assert_array_equal(xyzw[..., 3], q[..., 0])
    np.testing.assert_array_equal(so3.xyzw_to_wxyz(xyzw), q)
    np.testing.assert_array_equal(so3.wxyz_to_xyzw(q[0]), xyzw[0])
    np.testing.assert_allclose(Rotation.from_quat(xyzw).as_matrix(), so3.quaternion_to_matrix(q), atol=1e-14)


@SETTINGS
@given(st.lists(moderate, min_size=2, max_size=6).map(np.array))
def test_karcher_mean_is_stationary(phis: np.ndarray) -> None:
    """The Karcher mean of rotations within 0.3 rad of a centre has a zero mean residual there."""
    centre = so3.exp(np.array([0.3, -0.2, 0.5]))
    rotations = centre[None] @ so3.exp(0.1 * phis / 3.0)
    weights = np.full(len(phis), 1.0 / len(phis))
    mean = so3.karcher_mean(rotations, weights, iterations=50)
    assert _is_rotation(mean)
    residual = weights @ so3.log(np.swapaxes(mean, -1, -2)[None] @ rotations)
    assert np.linalg.norm(residual) < 1e-10


@SETTINGS
@given(rotation_vectors, st.floats(0.0, 1.0))
def test_slerp_matrices_follows_the_geodesic(phi: np.ndarray, fraction: float) -> None:
    R0 = so3.exp(np.array([0.1, -0.2, 0.3]))
    R1 = R0 @ so3.exp(phi)
    R = so3.slerp_matrices(R0, R1, fraction)
    assert _is_rotation(R)
    theta = np.linalg.norm(so3.log(R0.T @ R1))
    assert abs(_rotation_distance(R0, R) - fraction * theta) < 1e-9
    assert abs(_rotation_distance(R, R1) - (1 - fraction) * theta) < 1e-9


@SETTINGS
@given(st.lists(st.tuples(finite, finite, finite), min_size=3, max_size=3), st.floats(-1.0, 1.0))
def test_project_to_so3_and_chordal_mean(rows, noise: float) -> None:
    M = np.array(rows, dtype=float)
    assume(np.linalg.matrix_rank(M, tol=1e-6) == 3)
    R = so3.project_to_so3(M)
    assert _is_rotation(R)
    # The projection of a rotation is itself; the mean of symmetric perturbations is the centre.
    centre = so3.exp(np.array([0.3, 0.2, -0.4]))
    np.testing.assert_allclose(so3.project_to_so3(centre), centre, atol=1e-14)
    delta = so3.exp(np.array([0.0, 0.0, 0.3 * noise]))
    mean = so3.chordal_mean(np.array([centre @ delta, centre @ delta.T]))
    np.testing.assert_allclose(mean, centre, atol=1e-12)
