"""Generic UKF on Lie groups: KF equivalence, SO(3) means, robust Cholesky, gating."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.geometry import so3
from fgloc.estimation.ukf.core import (
    Diagnostics,
    OutputSpace,
    ProductSpace,
    SigmaBatch,
    State,
    UnscentedFilter,
    UnscentedParameters,
    robust_cholesky,
    sigma_weights,
)


def _kalman(x, P, F, G, Q, H, R, y):
    x, P = F @ x, F @ P @ F.T + G @ Q @ G.T
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ (y - H @ x), (np.eye(len(x)) - K @ H) @ P


@pytest.mark.parametrize("alpha,beta,kappa", [(1e-3, 2.0, 0.0), (0.5, 2.0, 1.0), (1.0, 0.0, 3.0)])
def test_linear_gaussian_equals_kalman_filter(alpha, beta, kappa):
    rng = np.random.default_rng(4)
    n, q, m = 4, 2, 2
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    G = rng.normal(size=(n, q))
    H = rng.normal(size=(m, n))
    Q, R = np.diag([0.3, 0.1]), np.diag([0.2, 0.5])
    A = rng.normal(size=(n, n))
    P0 = A @ A.T + np.eye(n)
    x0 = rng.normal(size=n)
    space = ProductSpace(0, n)
    ukf = UnscentedFilter(space, UnscentedParameters(alpha, beta, kappa))
    f = lambda pts, w: SigmaBatch(pts.rotations, pts.vector @ F.T + w @ G.T)  # noqa: E731
    h = lambda pts, v: pts.vector @ H.T + v  # noqa: E731
    state, P = State(np.zeros((0, 3, 3)), x0.copy()), P0.copy()
    x_kf, P_kf = x0.copy(), P0.copy()
    for _ in range(5):
        y = rng.normal(size=m)
        state, P = ukf.propagate(state, P, f, Q)
        state, P, result = ukf.update(state, P, h, y, R)
        assert result.accepted
        x_kf, P_kf = _kalman(x_kf, P_kf, F, G, Q, H, R, y)
        np.testing.assert_allclose(state.vector, x_kf, rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(P, P_kf, rtol=1e-7, atol=1e-8)


def test_weights_sum_to_one():
    for n in (1, 5, 40):
        w = sigma_weights(n, UnscentedParameters(0.1, 2.0, 0.0))
        assert w.wm.sum() == pytest.approx(1.0)
        assert len(w.wm) == 2 * n + 1


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.floats(0.01, 0.5))
def test_so3_weighted_mean_of_symmetric_set(axis, spread):
    center = so3.exp(np.array(axis))
    rng = np.random.default_rng(0)
    offsets = rng.normal(size=(5, 3)) * spread
    rotations = np.array([center @ so3.exp(s * d) for d in offsets for s in (1.0, -1.0)])
    mean = so3.karcher_mean(rotations, np.full(10, 0.1), initial=np.eye(3) if spread < 0.3 else None)
    # Points symmetric in the tangent space at `center`: the Karcher mean is `center` to 2nd order.
    assert np.linalg.norm(so3.log(center.T @ mean)) < 0.05 * spread**2 + 1e-9
    # The first-order optimality condition holds exactly at the returned mean.
    gradient = so3.log(np.einsum("ji,njk->nik", mean, rotations)).mean(axis=0)
    assert np.linalg.norm(gradient) < 1e-9


def test_so3_mean_with_negative_weights_and_vectorized_maps():
    rng = np.random.default_rng(2)
    phi = rng.normal(size=(50, 3)) * np.r_[np.full(25, 1e-6), np.full(25, 2.0)][:, None]
    phi[0] = [np.pi - 1e-5, 0, 0]
    R = so3.exp(phi)
    for k in range(50):
        np.testing.assert_allclose(R[k], so3.exp(phi[k]), atol=1e-12)
        np.testing.assert_allclose(so3.log(R[k][None])[0], so3.log(R[k]), atol=1e-8)
    w = sigma_weights(3, UnscentedParameters(0.5, 2.0, 0.0))
    center = so3.exp(np.array([0.3, -0.2, 1.0]))
    delta = np.vstack([np.zeros(3), 0.2 * np.eye(3), -0.2 * np.eye(3)])
    points = np.array([center @ so3.exp(d) for d in delta])
    assert w.wm[0] < 0
    mean = so3.karcher_mean(points, w.wm)
    assert np.linalg.norm(so3.log(center.T @ mean)) < 1e-9


def test_so3_output_update_matches_small_angle_linear_update():
    """An SO(3)-valued measurement of the rotation itself behaves like a linear KF in the tangent space."""
    space = ProductSpace(1, 0)
    ukf = UnscentedFilter(space)
    truth = so3.exp(np.array([0.1, 0.2, -0.3]))
    P = np.diag([1e-4, 4e-4, 9e-4])
    R = np.diag([1e-4, 1e-4, 1e-4])
    y = truth @ so3.exp(np.array([0.01, -0.01, 0.0]))
    state = State(truth[None].copy(), np.zeros(0))
    h = lambda pts, v: np.einsum("sij,sjk->sik", pts.rotations[:, 0], so3.exp(v))  # noqa: E731
    new, P_new, result = ukf.update(state, P, h, y, R, kind=OutputSpace.SO3)
    K = P @ np.linalg.inv(P + R)
    expected = K @ np.array([0.01, -0.01, 0.0])
    np.testing.assert_allclose(so3.log(truth.T @ new.rotations[0]), expected, atol=2e-6)
    np.testing.assert_allclose(P_new, (np.eye(3) - K) @ P, rtol=1e-3, atol=1e-10)


def test_robust_cholesky_recovers_and_counts():
    diagnostics = Diagnostics()
    good = np.diag([1.0, 2.0, 3.0])
    np.testing.assert_allclose(robust_cholesky(good, diagnostics) @ robust_cholesky(good).T, good)
    assert diagnostics.jitter_repairs == diagnostics.eigen_clips == 0
    singular = np.ones((3, 3))  # rank one: plain Cholesky fails
    L = robust_cholesky(singular, diagnostics)
    assert np.all(np.isfinite(L))
    np.testing.assert_allclose(L @ L.T, singular, atol=1e-5)
    indefinite = np.diag([1.0, -1e-3, 1.0]) + 1e-9  # needs the eigenvalue clip
    L = robust_cholesky(indefinite, diagnostics)
    assert np.all(np.isfinite(L)) and diagnostics.eigen_clips >= 1
    assert np.min(np.linalg.eigvalsh(L @ L.T)) > 0
    assert diagnostics.jitter_repairs >= 1
    asymmetric = np.array([[2.0, 1.0], [0.0, 2.0]])
    L = robust_cholesky(asymmetric)
    np.testing.assert_allclose(L @ L.T, [[2.0, 0.5], [0.5, 2.0]])


def test_gate_rejects_outlier_and_keeps_state():
    space = ProductSpace(0, 2)
    ukf = UnscentedFilter(space)
    state, P = State(np.zeros((0, 3, 3)), np.zeros(2)), np.eye(2)
    h = lambda pts, v: pts.vector + v  # noqa: E731
    same, P_same, result = ukf.update(state, P, h, np.array([30.0, 0.0]), np.eye(2), gate=13.8)
    assert result.gated and not result.accepted and result.nis == pytest.approx(450.0)
    np.testing.assert_array_equal(same.vector, state.vector)
    _, _, result = ukf.update(state, P, h, np.array([1.0, 0.0]), np.eye(2), gate=13.8)
    assert result.accepted and result.nis == pytest.approx(0.5)


def test_block_gating_drops_only_the_outlier_block():
    space = ProductSpace(0, 2)
    ukf = UnscentedFilter(space)
    state, P = State(np.zeros((0, 3, 3)), np.zeros(2)), np.eye(2)
    h = lambda pts, v: np.concatenate([pts.vector, pts.vector], axis=1) + v  # noqa: E731
    y = np.array([0.5, 0.0, 40.0, 0.0])
    new, P_new, result = ukf.update(state, P, h, y, np.eye(4), blocks=[np.array([0, 1]), np.array([2, 3])],
                                    block_gates=[13.8, 13.8])
    assert result.accepted and result.block_gated == (False, True)
    # Same as updating with the first block alone.
    alone, P_alone, _ = ukf.update(state, P, lambda pts, v: pts.vector + v, y[:2], np.eye(2))
    np.testing.assert_allclose(new.vector, alone.vector, atol=1e-12)
    np.testing.assert_allclose(P_new, P_alone, atol=1e-12)
