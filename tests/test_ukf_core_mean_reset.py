"""UKF on Lie groups: intrinsic mean of propagated sigma points and the covariance reset after a
correction (the two optional departures from the paper's Algorithm 1)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.geometry import so3
from fgloc.base.geometry.so3 import right_jacobian
from fgloc.estimation.ukf.core import (
    OutputSpace,
    ProductSpace,
    PropagatedMean,
    SigmaBatch,
    State,
    UnscentedFilter,
    UnscentedParameters,
    local,
    reset_jacobian,
    sigma_mean,
    sigma_weights,
)

vectors = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)


@settings(max_examples=40, deadline=None)
@given(vectors, vectors, st.floats(0.01, 0.8), st.floats(0.05, 1.0), st.integers(0, 2**16))
def test_sigma_mean_of_symmetric_set_is_its_centre(centre_phi, start_phi, spread, alpha, seed):
    # Points C exp(+-d_k), x +- e_k are symmetric in the tangent space at (C, x): the gradient of
    # sum w |log(C^T R_i)|^2 vanishes exactly there, so the mean is (C, x) whatever the (UKF, with a
    # negative central weight) weights, from a start near it (the filter starts at the central point).
    rng = np.random.default_rng(seed)
    space = ProductSpace(2, 3)
    centres = so3.exp(np.stack([centre_phi, -2.0 * centre_phi]))
    x = rng.normal(size=3)
    # A UKF sigma set: +-gamma (columns of a factor of P), so that sum_i w_i d_i d_i^T = P.
    n = space.dim
    weights = sigma_weights(n, UnscentedParameters(alpha, 2.0, 0.0))
    w = weights.wm
    A = rng.normal(size=(n, n))
    P = spread**2 * (A @ A.T / n + 0.1 * np.eye(n))
    d = weights.gamma * np.linalg.cholesky(P).T
    xi = np.vstack([np.zeros(space.dim), d, -d])
    rotations = np.stack([centres[None, j] @ so3.exp(xi[:, 3 * j : 3 * j + 3]) for j in range(2)], axis=1)
    batch = SigmaBatch(rotations, x[None] + xi[:, 6:])
    start = State(centres @ so3.exp(0.02 * np.stack([start_phi, -start_phi])), x + 0.3)
    # The property is about the fixed point, so iterate to it (the filter's default 10 iterations
    # stop within ~1e-8 for the widest spreads drawn here, where the central weight is most negative).
    mean = sigma_mean(batch, w, space, initial=start, iterations=100)
    for j in range(2):
        assert np.linalg.norm(so3.log(centres[j].T @ mean.rotations[j])) < 1e-8
    np.testing.assert_allclose(mean.vector, x, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(vectors, vectors, st.lists(st.floats(-1.2, 1.2), min_size=5, max_size=5),
       st.lists(st.floats(0.05, 1.0), min_size=5, max_size=5))
def test_sigma_mean_of_rotations_about_one_axis_averages_the_angles(centre_phi, axis, angles, raw_weights):
    # Rotations C exp(theta_i a) about one axis (angles within +-1.2 rad): the Karcher mean is
    # C exp(sum w_i theta_i a), the weighted mean angle.
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 0.0, 1.0])
    a = axis / np.linalg.norm(axis)
    w = np.array(raw_weights) / np.sum(raw_weights)
    theta = np.array(angles)
    C = so3.exp(centre_phi)
    rotations = (C[None] @ so3.exp(theta[:, None] * a[None]))[:, None]
    mean = sigma_mean(SigmaBatch(rotations, np.zeros((5, 0))), w, ProductSpace(1, 0))
    expected = C @ so3.exp(float(w @ theta) * a)
    assert np.linalg.norm(so3.log(expected.T @ mean.rotations[0])) < 1e-8


@settings(max_examples=60, deadline=None)
@given(vectors.map(lambda v: 2.8 * v / max(1.0, np.linalg.norm(v))), st.floats(1e-7, 1.0))
def test_reset_jacobian_matches_a_numerical_one(xi_R, scale):
    # J = d/dd (chi_bar (+) xi)^-1 (chi_bar (+) (xi + d)) at d = 0, by central differences.
    space = ProductSpace(1, 2)
    xi = np.concatenate([xi_R * scale, [0.3, -0.1]])
    J = reset_jacobian(xi, space)
    h = 1e-6
    numerical = np.zeros((space.dim, space.dim))
    corrected = State(so3.exp(xi[None, :3]), xi[3:])
    for k in range(space.dim):
        e = np.zeros(space.dim)
        e[k] = h
        plus = local(SigmaBatch(so3.exp((xi + e)[None, :3])[:, None], (xi + e)[None, 3:]), corrected, space)[0]
        minus = local(SigmaBatch(so3.exp((xi - e)[None, :3])[:, None], (xi - e)[None, 3:]), corrected, space)[0]
        numerical[:, k] = (plus - minus) / (2 * h)
    np.testing.assert_allclose(J, numerical, atol=1e-7)


def test_batched_right_jacobian_equals_the_geometry_one():
    rng = np.random.default_rng(5)
    phi = rng.normal(size=(20, 3)) * np.r_[np.full(10, 1e-6), np.full(10, 1.5)][:, None]
    J = right_jacobian(phi)
    for k in range(20):
        np.testing.assert_allclose(J[k], so3.right_jacobian(phi[k]), atol=1e-12)


def _rotation_problem(parameters: UnscentedParameters):
    space = ProductSpace(1, 0)
    ukf = UnscentedFilter(space, parameters)
    state = State(so3.exp(np.array([0.2, -0.1, 0.4]))[None].copy(), np.zeros(0))
    P = np.diag([0.02, 0.03, 0.6])
    y = state.rotations[0] @ so3.exp(np.array([0.05, 0.1, 0.9]))
    h = lambda pts, v: np.einsum("sij,sjk->sik", pts.rotations[:, 0], so3.exp(v))  # noqa: E731
    return ukf, state, P, y, h


def test_reset_update_carries_the_covariance_to_the_corrected_mean():
    ukf, state, P, y, h = _rotation_problem(UnscentedParameters())
    R = np.diag([0.01, 0.01, 0.05])
    plain_mean, plain_P, _ = ukf.update(state, P, h, y, R, kind=OutputSpace.SO3)
    ukf_r, *_ = _rotation_problem(UnscentedParameters(reset=True))
    reset_mean, reset_P, result = ukf_r.update(state, P, h, y, R, kind=OutputSpace.SO3)
    assert result.accepted
    # Same correction; the covariance differs by J P J^T with J the right Jacobian of it.
    np.testing.assert_allclose(reset_mean.rotations, plain_mean.rotations, atol=1e-14)
    xi = so3.log(state.rotations[0].T @ plain_mean.rotations[0])
    J = so3.right_jacobian(xi)
    np.testing.assert_allclose(reset_P, J @ plain_P @ J.T, atol=1e-14)
    assert np.linalg.norm(xi) > 0.3  # a large correction: the reset is not negligible here
    assert np.max(np.abs(reset_P - plain_P)) > 1e-3 * np.max(np.abs(plain_P))


def test_sigma_mean_propagation_is_the_kalman_prediction_for_linear_models():
    # A linear model: the propagated points are symmetric about the propagated centre, so both
    # means and covariances agree with the Kalman prediction.
    rng = np.random.default_rng(1)
    n = 4
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    A = rng.normal(size=(n, n))
    P = A @ A.T + np.eye(n)
    Q = np.array([0.3, 0.1, 0.2, 0.4])
    x = rng.normal(size=n)
    f = lambda pts, w: SigmaBatch(pts.rotations, pts.vector @ F.T + w)  # noqa: E731
    state = State(np.zeros((0, 3, 3)), x)
    for kind in PropagatedMean:
        ukf = UnscentedFilter(ProductSpace(0, n), UnscentedParameters(0.5, 2.0, 0.0, propagated_mean=kind))
        mean, P_new = ukf.propagate(state, P, f, Q)
        np.testing.assert_allclose(mean.vector, F @ x, atol=1e-10)
        np.testing.assert_allclose(P_new, F @ P @ F.T + np.diag(Q), atol=1e-10)


def test_sigma_mean_propagation_keeps_the_second_order_mean():
    # x' = x + sin(theta)-like term of a rotation: v' = R e_x. With the heading uncertain, the mean
    # of the propagated v shrinks (E[cos] < 1); the central point does not see it, the sigma mean does.
    space = ProductSpace(1, 3)
    sigma = 0.5
    P = np.diag([1e-8, 1e-8, sigma**2, 1e-6, 1e-6, 1e-6])

    def f(pts, w):
        v = pts.rotations[:, 0] @ np.array([1.0, 0.0, 0.0])
        return SigmaBatch(pts.rotations, v)

    state = State(np.eye(3)[None].copy(), np.zeros(3))
    central = UnscentedFilter(space, UnscentedParameters(1.0, 0.0, 0.0))
    averaged = UnscentedFilter(space, UnscentedParameters(1.0, 0.0, 0.0, propagated_mean=PropagatedMean.SIGMA_MEAN))
    m_c, _ = central.propagate(state, P, f, np.zeros(0))
    m_a, P_a = averaged.propagate(state, P, f, np.zeros(0))
    assert m_c.vector[0] == 1.0
    # n = 6, alpha = 1, kappa = 0: central weight 0, twelve points of weight 1/12; the two heading
    # points at +-sqrt(6) sigma give cos(sqrt(6) sigma), the other ten 1.
    expected = (10.0 + 2.0 * np.cos(np.sqrt(6.0) * sigma)) / 12.0
    np.testing.assert_allclose(m_a.vector[0], expected, rtol=1e-7)  # (tiny roll/pitch variances aside)
    assert m_a.vector[0] < 0.95
    assert np.all(np.linalg.eigvalsh(P_a) > -1e-12)


def test_iterated_update_is_the_kalman_update_for_linear_models():
    rng = np.random.default_rng(7)
    n, m = 4, 2
    H = rng.normal(size=(m, n))
    A = rng.normal(size=(n, n))
    P = A @ A.T + np.eye(n)
    R = np.diag([0.2, 0.5])
    x = rng.normal(size=n)
    y = rng.normal(size=m)
    h = lambda pts, v: pts.vector @ H.T + v  # noqa: E731
    state = State(np.zeros((0, 3, 3)), x)
    single = UnscentedFilter(ProductSpace(0, n), UnscentedParameters(0.5, 2.0, 0.0))
    iterated = UnscentedFilter(ProductSpace(0, n), UnscentedParameters(0.5, 2.0, 0.0, iterations=4))
    m1, P1, _ = single.update(state, P, h, y, R)
    m4, P4, _ = iterated.update(state, P, h, y, R)
    np.testing.assert_allclose(m4.vector, m1.vector, atol=1e-9)
    np.testing.assert_allclose(P4, P1, atol=1e-9)


def _two_vector_problem(iterations: int, reset: bool = False):
    # The bird's heading from two body-fixed points seen in G (like two fiducials): y = R t_k. The
    # prior heading is 70 deg off with a 60 deg sigma; the measurement is precise (1 mm on 20 cm).
    space = ProductSpace(1, 0)
    truth = so3.exp(np.array([0.0, 0.0, np.radians(70.0)]))
    t = np.array([[0.2, 0.0, 0.0], [0.0, 0.15, -0.05]])
    y = (truth @ t.T).T.ravel()
    P = np.diag([np.radians(2.0) ** 2, np.radians(2.0) ** 2, np.radians(60.0) ** 2])
    R = np.full(6, 1e-3**2)
    h = lambda pts, v: np.einsum("sij,kj->ski", pts.rotations[:, 0], t).reshape(len(v), 6) + v  # noqa: E731
    ukf = UnscentedFilter(space, UnscentedParameters(iterations=iterations, reset=reset))
    mean, P_new, result = ukf.update(State(np.eye(3)[None].copy(), np.zeros(0)), P, h, y, R)
    error = np.degrees(np.linalg.norm(so3.log(truth.T @ mean.rotations[0])))
    return error, P_new, result


def test_iterated_update_recovers_a_large_heading_error():
    single, P1, r1 = _two_vector_problem(1)
    iterated, P5, r5 = _two_vector_problem(6, reset=True)
    assert r1.accepted and r5.accepted and r1.nis == r5.nis  # gating / NIS from the first pass
    # One pass linearizes at the prior (70 deg off) and stops far from the truth; re-linearizing
    # about the posterior converges to it (the measurement pins the heading to ~0.3 deg).
    assert single > 5.0
    assert iterated < 0.05
    assert np.sqrt(P5[2, 2]) < np.radians(1.0)
    assert np.all(np.linalg.eigvalsh(P5) > 0)
