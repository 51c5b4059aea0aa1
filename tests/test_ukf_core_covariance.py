"""The propagated covariance is the unscented transform's (about the sigma points' weighted mean);
Algorithm 1's literal covariance (about the central point) and UKF-M's separate sigma sets as options."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.geometry import so3
from fgloc.estimation.ukf.core import (
    PropagatedCovariance,
    ProductSpace,
    SigmaBatch,
    SigmaScheme,
    State,
    UnscentedFilter,
    UnscentedParameters,
    local,
)

_SCHEMES = [UnscentedParameters(0.5, 2.0, 0.0), UnscentedParameters(0.5, 2.0, 0.0, covariance=PropagatedCovariance.ALGORITHM1),
            UnscentedParameters.ukfm((1e-3, 1e-3, 1e-3)), UnscentedParameters.ukfm((0.7, 0.4, 1.0))]


def _linear_problem(seed: int):
    rng = np.random.default_rng(seed)
    n, q, m = 4, 2, 3
    F = np.eye(n) + 0.2 * rng.normal(size=(n, n))
    G = rng.normal(size=(n, q))
    H = rng.normal(size=(m, n))
    A, B = rng.normal(size=(n, n)), rng.normal(size=(q, q))
    return (F, G, H, A @ A.T + 0.1 * np.eye(n), B @ B.T + 0.1 * np.eye(q), np.diag(rng.uniform(0.1, 1.0, m)),
            rng.normal(size=n), rng.normal(size=m))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**16), st.sampled_from(range(len(_SCHEMES))))
def test_linear_gaussian_is_the_kalman_filter_in_every_scheme(seed, which):
    # Linear f and h: the sigma points are symmetric about the central point, so every variant is
    # exactly the Kalman filter (UKF-M's regularization aside, which adds 1e-9 I).
    parameters = _SCHEMES[which]
    F, G, H, P0, Q, R, x0, y = _linear_problem(seed)
    ukf = UnscentedFilter(ProductSpace(0, len(x0)), parameters)
    f = lambda pts, w: SigmaBatch(pts.rotations, pts.vector @ F.T + w @ G.T)  # noqa: E731
    h = lambda pts, v: pts.vector @ H.T + v  # noqa: E731
    reg = parameters.regularization * np.eye(len(x0))
    state, P = ukf.propagate(State(np.zeros((0, 3, 3)), x0), P0, f, Q)
    P_kf = F @ (P0 + reg) @ F.T + G @ Q @ G.T
    np.testing.assert_allclose(state.vector, F @ x0, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P, P_kf, rtol=1e-6, atol=1e-8)
    new, P_new, result = ukf.update(state, P, h, y, R)
    P_kf = P_kf + reg
    S = H @ P_kf @ H.T + R
    K = P_kf @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(new.vector, F @ x0 + K @ (y - H @ F @ x0), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(P_new, P_kf - K @ S @ K.T, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(result.innovation_covariance, S, rtol=1e-6, atol=1e-8)


@settings(max_examples=40, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(0.05, 2.0), st.floats(1e-3, 1.0))
def test_square_of_a_gaussian_has_the_exact_variance(mu, sigma, alpha):
    # y = x^2, x ~ N(mu, s^2): var y = 4 mu^2 s^2 + 2 s^4. With beta = 2 and kappa = 0 the scalar
    # unscented transform gets it exactly for any alpha; about the central point (mu^2 instead of
    # the mean mu^2 + s^2) the 2 s^4 term is short by (2 - alpha^2) s^4.
    f = lambda pts, w: SigmaBatch(pts.rotations, pts.vector**2)  # noqa: E731
    state = State(np.zeros((0, 3, 3)), np.array([mu]))
    exact = 4 * mu**2 * sigma**2 + 2 * sigma**4
    for covariance, expected in ((PropagatedCovariance.UNSCENTED, exact),
                                 (PropagatedCovariance.ALGORITHM1, exact - (2 - alpha**2) * sigma**4)):
        ukf = UnscentedFilter(ProductSpace(0, 1), UnscentedParameters(alpha, 2.0, 0.0, covariance=covariance))
        mean, P = ukf.propagate(state, np.array([[sigma**2]]), f, np.zeros(0))
        assert mean.vector[0] == mu**2  # the mean stays at the propagated central point
        np.testing.assert_allclose(P[0, 0], expected, rtol=1e-6, atol=1e-12)


def _rotating_model(pts: SigmaBatch, w: np.ndarray) -> SigmaBatch:
    """A specific force seen through an uncertain attitude, integrated for 1 s: v' = v + R a + g."""
    a = np.array([0.3, -0.2, 9.81])
    R = pts.rotations[:, 0] @ so3.exp(w[:, :3])
    v = pts.vector + R @ a + w[:, 3:] + np.array([0.0, 0.0, -9.81])
    return SigmaBatch(R, v)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**16), st.floats(0.05, 1.0), st.floats(0.0, 3.0))
def test_unscented_and_algorithm1_covariances_differ_by_beta_times_the_mean_shift(seed, alpha, beta):
    # With the mean at the central point (whose deviation is 0) and W_c = W_m off the centre,
    # sum W_c (e - e_bar)(e - e_bar)^T = sum W_c e e^T + (beta - alpha^2) e_bar e_bar^T.
    rng = np.random.default_rng(seed)
    space = ProductSpace(1, 3)
    A = rng.normal(size=(6, 6))
    P = 0.05 * (A @ A.T / 6 + 0.1 * np.eye(6))
    Q = rng.uniform(1e-4, 1e-2, 6)
    state = State(so3.exp(rng.normal(size=3))[None], rng.normal(size=3))
    unscented = UnscentedFilter(space, UnscentedParameters(alpha, beta, 0.0))
    literal = UnscentedFilter(space, UnscentedParameters(alpha, beta, 0.0, covariance=PropagatedCovariance.ALGORITHM1))
    m1, P1 = unscented.propagate(state, P, _rotating_model, Q)
    m2, P2 = literal.propagate(state, P, _rotating_model, Q)
    np.testing.assert_array_equal(m1.vector, m2.vector)
    w, _, points, noise = unscented._sigma(state, P, Q, "test")
    eps = local(_rotating_model(points, noise), m1, space)
    e_bar = w.wm @ eps
    np.testing.assert_allclose(P1, P2 + (beta - alpha**2) * np.outer(e_bar, e_bar), rtol=1e-7, atol=1e-12)


def test_propagated_covariance_matches_monte_carlo_where_algorithm1_does_not():
    # A 10 deg attitude sigma about a horizontal axis: the gravity-compensated acceleration has a
    # second-order mean shift along up (a_z (cos theta - 1)). With the small spread of UKF-M's alpha
    # the unscented covariance agrees with 200k samples (to the 4th-order terms the UT truncates);
    # about the central point it misses nearly all of the spread along up.
    rng = np.random.default_rng(3)
    space = ProductSpace(1, 3)
    P = np.diag([np.radians(10.0) ** 2, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])
    Q = np.zeros(6)
    state = State(np.eye(3)[None], np.zeros(3))
    n_mc = 200_000
    xi = rng.normal(size=(n_mc, 6)) * np.sqrt(np.diag(P))
    samples = SigmaBatch(so3.exp(xi[:, :3])[:, None], xi[:, 3:])
    central = _rotating_model(SigmaBatch(state.rotations[None], state.vector[None]), np.zeros((1, 6)))
    mc = np.cov(local(_rotating_model(samples, np.zeros((n_mc, 6))), central.point(0), space).T)
    for scheme in (UnscentedParameters(1e-3, 2.0, 0.0), UnscentedParameters.ukfm((1e-3, 1e-3, 1e-3))):
        _, P_u = UnscentedFilter(space, scheme).propagate(state, P, _rotating_model, Q)
        np.testing.assert_allclose(np.diag(P_u), np.diag(mc), rtol=0.06, err_msg=str(scheme.scheme))
    literal = UnscentedParameters(1e-3, 2.0, 0.0, covariance=PropagatedCovariance.ALGORITHM1)
    _, P_a = UnscentedFilter(space, literal).propagate(state, P, _rotating_model, Q)
    assert P_a[5, 5] < 0.1 * mc[5, 5]


def test_separate_scheme_refuses_iterated_updates():
    with pytest.raises(ValueError, match="augmented"):
        UnscentedFilter(ProductSpace(0, 2), UnscentedParameters(iterations=2, scheme=SigmaScheme.SEPARATE))
