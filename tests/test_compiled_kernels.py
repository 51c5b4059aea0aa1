"""The compiled (numba) kernels of the UKF, SO(3), the track screen and the sliding window give the
numbers of the numpy code they replaced (issue 20: performance only). Each reference below is the
replaced numpy implementation, kept here as the specification."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.geometry import so3
from fgloc.estimation.measurements import temporal
from fgloc.estimation.smoothing.sliding_window import _accumulate
from fgloc.estimation.ukf import core
from fgloc.estimation.ukf.core import ProductSpace, State, UnscentedParameters, sigma_weights

SMALL = so3._SMALL_ANGLE


def _exp_reference(phi):
    x, y, z = phi[..., 0], phi[..., 1], phi[..., 2]
    theta2 = x * x + y * y + z * z
    small = theta2 < SMALL * SMALL
    theta = np.sqrt(np.where(small, 1.0, theta2))
    half = np.sin(0.5 * theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
    b = np.where(small, 0.5 - theta2 / 24.0, 2.0 * half * half / (theta * theta))
    K = so3.hat(phi)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _log_reference(R):
    cos_theta = np.clip(0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    skew = so3.vee(R)
    sin_theta = np.linalg.norm(skew, axis=-1)
    theta = np.arctan2(sin_theta, cos_theta)
    factor = np.where(theta < SMALL, 1.0 + theta * theta / 6.0, theta / np.where(sin_theta > 0.0, sin_theta, 1.0))
    out = skew * factor[..., None]
    for i in np.flatnonzero(theta > np.pi - 1e-3):
        sym = 0.5 * (R[i] + R[i].T) - cos_theta[i] * np.eye(3)
        axis = sym[:, int(np.argmax(np.diag(sym)))]
        axis = axis / np.linalg.norm(axis)
        out[i] = (axis if axis @ skew[i] >= 0.0 else -axis) * theta[i]
    return out


def _rotation_vectors(seed, n):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.choice([1e-9, 1e-5, 1e-3, 0.3, 2.0, np.pi - 1e-4], size=n) * rng.uniform(0.5, 1.0, n)
    return axis * angle[:, None]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**16))
def test_so3_kernels_equal_the_closed_forms(seed):
    phi = _rotation_vectors(seed, 40)
    R = so3.exp(phi)
    np.testing.assert_allclose(R, _exp_reference(phi), rtol=0, atol=2e-15)
    np.testing.assert_allclose(so3.exp(phi[0]), _exp_reference(phi[0]), rtol=0, atol=2e-15)
    np.testing.assert_allclose(so3.log(R), _log_reference(R), rtol=0, atol=1e-13)
    assert so3.exp(phi.reshape(4, 10, 3)).shape == (4, 10, 3, 3) and so3.log(R.reshape(2, 20, 3, 3)).shape == (2, 20, 3)


def _random_state(rng, n_rot, n_vec):
    rotations = so3.exp(rng.normal(size=(n_rot, 3))) if n_rot else np.zeros((0, 3, 3))
    return State(rotations, rng.normal(size=n_vec))


def _spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**16), st.integers(0, 2), st.integers(1, 6))
def test_sigma_points_retract_and_local_equal_numpy(seed, n_rot, n_vec):
    rng = np.random.default_rng(seed)
    space = ProductSpace(n_rot, n_vec)
    mean = _random_state(rng, n_rot, n_vec)
    P, Q = _spd(rng, space.dim, 0.01), rng.uniform(1e-4, 1e-2, 4)
    ukf = core.UnscentedFilter(space, UnscentedParameters(alpha=0.5))
    w, delta, points, noise = ukf._sigma(mean, P, Q, "test")
    # Reference: the numpy construction the kernel replaced.
    N = space.dim + len(Q)
    L = np.zeros((N, N))
    L[: space.dim, : space.dim] = np.linalg.cholesky(P)
    L[space.dim :, space.dim :] = np.diag(np.sqrt(Q))
    ref_delta = np.concatenate([np.zeros((1, N)), w.gamma * L.T, -w.gamma * L.T])
    nr = 3 * n_rot
    ref_R = np.broadcast_to(mean.rotations, (2 * N + 1, n_rot, 3, 3)).copy()
    if nr:
        ref_R = mean.rotations[None] @ so3.exp(ref_delta[:, :nr].reshape(-1, n_rot, 3))
    np.testing.assert_allclose(delta, ref_delta, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(points.rotations, ref_R, rtol=0, atol=1e-14)
    np.testing.assert_allclose(points.vector, mean.vector + ref_delta[:, nr : space.dim], rtol=0, atol=1e-14)
    np.testing.assert_array_equal(noise, delta[:, space.dim :])
    # local is the inverse of retract, and exactly zero on points that share the mean's rotations.
    local = core.local(points, mean, space)
    np.testing.assert_allclose(local, ref_delta[:, : space.dim], rtol=0, atol=1e-12)
    back = core.retract(mean, local, space)
    np.testing.assert_allclose(back.rotations, points.rotations, atol=1e-13)
    same = np.all(points.rotations == mean.rotations[None], axis=(1, 2, 3))
    assert np.all(local[same, :nr] == 0.0)
    if nr:
        reference = so3.log(np.swapaxes(mean.rotations, -1, -2)[None] @ points.rotations).reshape(len(points), nr)
        np.testing.assert_allclose(local[~same, :nr], reference[~same], rtol=0, atol=1e-14)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**16), st.integers(1, 9))
def test_cholesky_block_factor_and_gain_equal_lapack(seed, m):
    rng = np.random.default_rng(seed)
    n = 7
    P, Pyy = _spd(rng, n), _spd(rng, m)
    L, ok = core._cholesky_kernel(P)
    assert ok
    np.testing.assert_allclose(L, np.linalg.cholesky(P), rtol=1e-12, atol=1e-14)
    skewed = P.copy()
    skewed[0, 1] = np.nextafter(P[0, 1], np.inf)  # one ulp off: adding 1e-17 vanished in entries above ~0.1
    assert not core._cholesky_kernel(skewed)[1]  # not exactly symmetric: repaired elsewhere
    assert not core._cholesky_kernel(-P)[1]
    variances = rng.uniform(0, 1, 3)
    B, ok = core._block_factor_kernel(P, variances)
    assert ok and np.allclose(B[:n, :n], L) and np.array_equal(np.diag(B)[n:], np.sqrt(variances)) and not B[n:, :n].any()
    Pxy, nu = rng.normal(size=(n, m)), rng.normal(size=m)
    ok, nis, K, xi, P_new = core._gain_kernel(Pyy, Pxy, nu, P)
    solved = np.linalg.solve(Pyy, np.concatenate([Pxy.T, nu[:, None]], axis=1))
    K_ref = solved[:, :-1].T
    assert ok
    np.testing.assert_allclose(nis, nu @ solved[:, -1], rtol=1e-10)
    np.testing.assert_allclose(K, K_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(xi, K_ref @ nu, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P_new, core.symmetrize(P - K_ref @ Pxy.T), rtol=1e-10, atol=1e-12)
    assert np.array_equal(P_new, P_new.T)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**16))
def test_moments_covariance_and_block_nis_equal_numpy(seed):
    rng = np.random.default_rng(seed)
    n, m, S = 5, 4, 2 * 9 + 1
    w = sigma_weights(9, UnscentedParameters(alpha=0.3))
    Y, delta = rng.normal(size=(S, m)), rng.normal(size=(S, 9))
    y_bar, eps, Pyy, Pxy = core._vector_moments(Y, w.wm, w.wc, delta, n)
    np.testing.assert_allclose(y_bar, w.wm @ Y, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(eps, Y - w.wm @ Y, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(Pyy, core.symmetrize(((Y - y_bar).T * w.wc) @ (Y - y_bar)), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Pxy, (delta[1:, :n].T * w.wc[1:]) @ eps[1:], rtol=1e-10, atol=1e-12)
    for centred in (True, False):
        e = Y - (w.wm @ Y if centred else 0.0)
        np.testing.assert_allclose(core._covariance_kernel(Y, w.wm, w.wc, centred), core.symmetrize((e.T * w.wc) @ e), rtol=1e-10, atol=1e-12)
    C = _spd(rng, 7)
    C[6, :] = C[:, 6] = 0.0  # a singular one-row block: inf, as the LAPACK path gives
    nu = rng.normal(size=7)
    blocks = [np.arange(0, 3), np.arange(3, 6), np.array([6])]
    values = core._block_nis(C, nu, blocks)
    for b, index in enumerate(blocks[:2]):
        np.testing.assert_allclose(values[b], nu[index] @ np.linalg.solve(C[np.ix_(index, index)], nu[index]), rtol=1e-11)
    assert values[2] == np.inf


def _track_reference(t, marker, r, reference, window):
    """The replaced per-fix numpy implementation of track_expectation."""
    def expected(tr, rr, t, window):
        lo, mid_lo = np.searchsorted(tr, [t - window, t], side="left")
        mid_hi, hi = np.searchsorted(tr, [t, t + window], side="right")
        n_before, n_after = mid_lo - lo, hi - mid_hi
        if n_before >= temporal.MIN_SIDE and n_after >= temporal.MIN_SIDE:
            first, second = slice(lo, mid_lo), slice(mid_hi, hi)
        elif n_after >= 2 * temporal.MIN_SIDE:
            first, second = slice(mid_hi, mid_hi + n_after // 2), slice(mid_hi + n_after // 2, hi)
        elif n_before >= 2 * temporal.MIN_SIDE:
            first, second = slice(lo, lo + n_before // 2), slice(lo + n_before // 2, mid_lo)
        else:
            return None
        t0, t1 = np.median(tr[first]), np.median(tr[second])
        r0, r1 = np.median(rr[first], axis=0), np.median(rr[second], axis=0)
        return r0 + (r1 - r0) * (t - t0) / (t1 - t0) if t1 > t0 else 0.5 * (r0 + r1)

    out, used = np.full((len(t), 3), np.nan), np.full(len(t), np.nan)
    for m in np.unique(marker):
        ref = np.flatnonzero((marker == m) & reference)
        ref = ref[np.argsort(t[ref], kind="stable")]
        for i in np.flatnonzero(marker == m):
            for widening in temporal.WIDENINGS:
                guess = expected(t[ref], r[ref], t[i], widening * window)
                if guess is not None:
                    out[i], used[i] = guess, widening * window
                    break
    return out, used


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**16))
def test_track_expectation_equals_the_per_fix_reference(seed):
    rng = np.random.default_rng(seed)
    n = 120
    t = np.sort(rng.uniform(0.0, 4.0, n))
    t[10] = t[11]  # equal stamps (two markers of a frame)
    marker = rng.choice([1, 2], n)
    r = rng.normal(size=(n, 3))
    reference = rng.uniform(size=n) > 0.3
    track = temporal.track_expectation(t, marker, r, reference, 0.2)
    expected, used = _track_reference(t, marker, r, reference, 0.2)
    np.testing.assert_array_equal(track.expected, expected)
    np.testing.assert_array_equal(track.window, used)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**16))
def test_accumulate_equals_the_fancy_indexed_updates(seed):
    rng = np.random.default_rng(seed)
    rows, d, width, size = 6, 3, 5, 12
    J, residual = rng.normal(size=(rows, d, width)), rng.normal(size=(rows, d))
    cols = np.array([rng.choice(size, width, replace=False) for _ in range(rows)])
    H, g = rng.normal(size=(size, size)), rng.normal(size=size)
    H_ref, g_ref = H.copy(), g.copy()
    for r in range(rows):
        H_ref[np.ix_(cols[r], cols[r])] += J[r].T @ J[r]
        g_ref[cols[r]] -= J[r].T @ residual[r]
    _accumulate(H, g, J, residual, cols)
    np.testing.assert_allclose(H, H_ref, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-13)


def _process_reference(points, noise, layout, dR, dv, dp, T):
    """The replaced numpy body of slung_load.process."""
    from fgloc.estimation.ukf.slung_load import GRAVITY

    R, x, n_theta = points.rotations[:, 0], points.vector, noise[:, 0:3]
    if layout.imu_bias:
        b = layout.bias
        b_g, b_a = x[:, b : b + 3], x[:, b + 3 : b + 6]
        dR, dv, dp = dR[None] @ so3.exp(-b_g * T), dv[None] - b_a * T, dp[None] - 0.5 * b_a * T * T
    RdR = R @ dR
    new_R = RdR.copy()
    turning = np.flatnonzero(np.any(n_theta != 0.0, axis=1))
    if len(turning):
        new_R[turning] = RdR[turning] @ so3.exp(n_theta[turning])
    v, out = x[:, 3:6], x.copy()
    increments = R @ np.stack(np.broadcast_arrays(dv, dp), axis=-1) if layout.imu_bias else R @ np.stack([dv, dp], axis=1)
    kicks = RdR @ np.stack([noise[:, 3:6], 0.5 * T * noise[:, 3:6] + noise[:, 6:9]], axis=2)
    out[:, 3:6] = v + GRAVITY * T + increments[:, :, 0] + kicks[:, :, 0]
    out[:, 0:3] = x[:, 0:3] + v * T + 0.5 * GRAVITY * T * T + increments[:, :, 1] + kicks[:, :, 1]
    out[:, 6:] += noise[:, 9:]
    return new_R, out


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**16), st.booleans())
def test_process_model_equals_numpy(seed, imu_bias):
    from fgloc.estimation.ukf.core import SigmaBatch
    from fgloc.estimation.ukf.slung_load import StateLayout, process

    rng = np.random.default_rng(seed)
    layout = StateLayout((1, 2), imu_bias)
    S = 2 * (layout.dim + layout.noise_dim) + 1
    points = SigmaBatch(so3.exp(rng.normal(size=(S, 1, 3))), rng.normal(size=(S, layout.space.n_vec)))
    noise = rng.normal(size=(S, layout.noise_dim)) * (rng.uniform(size=(S, 1)) > 0.5)
    dR, dv, dp, T = so3.exp(rng.normal(size=3) * 0.01), rng.normal(size=3), rng.normal(size=3), 0.033
    moved = process(points, noise, layout, dR, dv, dp, T)
    R_ref, x_ref = _process_reference(points, noise, layout, dR, dv, dp, T)
    np.testing.assert_allclose(moved.rotations[:, 0], R_ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(moved.vector, x_ref, rtol=1e-13, atol=1e-13)


def _centre_reference(Q, normal, radius):
    """The replaced numpy body of conics.circle_centre_given_normal."""
    from fgloc.base.geometry.conics import tangent_basis

    Q = 0.5 * (Q + np.swapaxes(Q, -1, -2))
    Q = Q / np.linalg.norm(Q, axis=(-2, -1), keepdims=True)
    n = normal / np.linalg.norm(normal, axis=-1, keepdims=True)
    Qin = np.einsum("nij,nj->ni", np.linalg.inv(Q), n)
    q = np.einsum("ni,ni->n", n, Qin)
    sign = np.where(q < 0.0, 1.0, -1.0)
    Q, Qin, q = Q * sign[:, None, None], Qin * sign[:, None], q * sign
    E = np.stack(tangent_basis(n), axis=2)
    det = np.linalg.det(np.swapaxes(E, 1, 2) @ Q @ E)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = radius * np.sqrt(-q * np.sqrt(np.where(det > 0.0, det, np.nan)))
        X0 = (-h / q)[:, None] * Qin
    X0 = X0 * np.where(X0[:, 2:3] < 0.0, -1.0, 1.0)
    X0[~np.all(np.isfinite(X0), axis=1)] = np.nan
    return X0


def _information_reference(theta, spacing_px, samples=64):
    """The replaced numpy body of conics.ellipse_information."""
    A = np.empty((len(theta), 2, 2))
    A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1] = theta[:, 2], theta[:, 3], theta[:, 3], theta[:, 4]
    w, U = np.linalg.eigh(A)
    axes = 1.0 / np.sqrt(np.clip(w, 1e-300, None))
    s = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    local = np.stack([np.cos(s)[None] * axes[:, :1], np.sin(s)[None] * axes[:, 1:]], -1)
    d = np.einsum("nij,nsj->nsi", U, local)
    tangent_local = np.stack([-np.sin(s)[None] * axes[:, :1], np.cos(s)[None] * axes[:, 1:]], -1)
    weight = np.linalg.norm(tangent_local, axis=-1) * (2.0 * np.pi / samples) / spacing_px
    grad = 2.0 * np.einsum("nij,nsj->nsi", A, d)
    dF = np.stack([-grad[..., 0], -grad[..., 1], d[..., 0] ** 2, 2.0 * d[..., 0] * d[..., 1], d[..., 1] ** 2], -1)
    g = dF / np.linalg.norm(grad, axis=-1, keepdims=True)
    return np.swapaxes(g * weight[..., None], 1, 2) @ g


def _ring_conics(rng, n):
    """Normalized-camera conics of circles seen from 5-9 m at up to 40 deg, and their normals."""
    normals, Qs = [], []
    for _ in range(n):
        tilt = rng.uniform(0.0, np.radians(40.0))
        axis = np.array([np.cos(rng.uniform(0, 2 * np.pi)), np.sin(rng.uniform(0, 2 * np.pi)), 0.0])
        R = so3.exp(axis * tilt)
        centre = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(5, 9)])
        # The cone through the circle of radius 0.1 about `centre` in the plane with normal R e_z.
        e1, e2, nz = R[:, 0], R[:, 1], R[:, 2]
        H = np.column_stack([0.1 * e1, 0.1 * e2, centre])  # plane point (u, v) -> camera X
        Hi = np.linalg.inv(H)
        Qs.append(Hi.T @ np.diag([1.0, 1.0, -1.0]) @ Hi)
        normals.append(-nz if nz[2] > 0 else nz)
    return np.array(Qs), np.array(normals)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**16))
def test_conic_geometry_kernels_equal_numpy(seed):
    from fgloc.base.geometry import conics

    rng = np.random.default_rng(seed)
    Q, normal = _ring_conics(rng, 30)
    normal = normal + 1e-3 * rng.normal(size=normal.shape)  # a slightly wrong normal, as from the attitudes
    radius = rng.uniform(0.05, 0.2, 30)
    centre = conics.circle_centre_given_normal(Q, normal, radius)
    assert np.isfinite(centre).all()
    np.testing.assert_allclose(centre, _centre_reference(Q, normal, radius), rtol=1e-10, atol=1e-12)
    theta = np.column_stack([rng.uniform(0, 2000, 30), rng.uniform(0, 1500, 30), np.zeros((30, 3))])
    L = rng.normal(size=(30, 2, 2)) * 0.05
    A = L @ np.swapaxes(L, 1, 2) + 1e-4 * np.eye(2)
    theta[:, 2], theta[:, 3], theta[:, 4] = A[:, 0, 0], A[:, 0, 1], A[:, 1, 1]
    info, reference = conics.ellipse_information(theta, 1.5), _information_reference(theta, 1.5)
    # Entries that vanish by the ellipse's symmetry are rounding noise in both: judged against each
    # matrix's scale.
    scale = np.abs(reference).max(axis=(1, 2))
    assert np.all(np.abs(info - reference).max(axis=(1, 2)) <= 1e-12 * scale)


def _frame_reference(points, noise, slots, delta, E, accel, R_CG, t_CB, p_B, p_A, clock):
    """The replaced numpy body of slung_load.frame_model with fiducial.ukf_fix, ukf_fix_at_offset
    (scipy's rotation vector) and rope.ukf_rope."""
    from scipy.spatial.transform import Rotation

    from fgloc.estimation.ukf.slung_load import GRAVITY

    R, x = points.rotations[:, 0], points.vector
    p, v, dt = x[:, 0:3], x[:, 3:6], x[:, 7:10]
    acc = R @ accel + GRAVITY
    outputs = []
    for i, k in enumerate(slots):
        tf = x[:, 10 + 3 * k : 13 + 3 * k]
        if clock is None:
            d = float(delta[i])
            R_i = R @ E[i] if d != 0.0 else R
            p_i = p + v * d + 0.5 * d * d * acc if d != 0.0 else p
            outputs.append((p_i + (R_i @ tf[:, :, None])[:, :, 0] - p_B[i]) @ R_CG[i].T + t_CB + dt)
        else:
            tau = x[:, clock.tau]
            d = delta[i] + tau
            R_i = R @ Rotation.from_rotvec(d[:, None] * clock.gyro[None]).as_matrix()
            p_i = p + v * d[:, None] + 0.5 * (d * d)[:, None] * acc
            c = (p_i + (R_i @ tf[:, :, None])[:, :, 0] - p_B[i]) @ R_CG[i].T
            outputs.append(c + t_CB - tau[:, None] * (np.cross(clock.omega_C[i], c) + R_CG[i] @ clock.v_B[i]) + dt)
    if p_A is not None:
        outputs.append((np.linalg.norm(p - p_A, axis=1) - x[:, 6])[:, None])
    return np.concatenate(outputs, axis=1) + noise


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**16), st.booleans(), st.booleans(), st.integers(1, 3))
def test_frame_model_equals_numpy(seed, clocked, with_rope, n_fixes):
    from fgloc.estimation.ukf.core import SigmaBatch
    from fgloc.estimation.ukf.slung_load import ClockGeometry, StateLayout, frame_model

    rng = np.random.default_rng(seed)
    layout = StateLayout((1, 2, 3), clock=clocked)
    S = 2 * (layout.dim + 3 * n_fixes + 1) + 1
    x = rng.normal(size=(S, layout.space.n_vec))
    x[:, 0:3] *= 5.0
    if clocked:
        x[:, layout.tau] *= 0.01
    points = SigmaBatch(so3.exp(rng.normal(size=(S, 1, 3))), x)
    slots = rng.integers(0, 3, n_fixes)
    delta = rng.uniform(-0.008, 0.008, n_fixes) * (rng.uniform(size=n_fixes) > 0.2)  # some fixes at the epoch
    gyro = rng.normal(size=3)
    E = so3.exp(gyro[None] * delta[:, None])
    accel, t_CB = rng.normal(size=3) + [0.0, 0.0, 9.8], rng.normal(0.0, 0.2, 3)
    R_CG, p_B = so3.exp(rng.normal(size=(n_fixes, 3))), rng.normal(0.0, 5.0, (n_fixes, 3))
    p_A = rng.normal(0.0, 5.0, 3) if with_rope else None
    clock = ClockGeometry(layout.tau, gyro, rng.normal(size=(n_fixes, 3)), rng.normal(size=(n_fixes, 3))) if clocked else None
    noise = rng.normal(0.0, 0.01, (S, 3 * n_fixes + int(with_rope)))
    got = frame_model(points, noise, slots, delta, E, accel, R_CG, t_CB, p_B, p_A, clock)
    expected = _frame_reference(points, noise, slots, delta, E, accel, R_CG, t_CB, p_B, p_A, clock)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13)


def _group_noise_reference(schedule, index, velocity, position, options, clock_state):
    """The replaced numpy body of noise.group_noise (with the schedule's per-frame master block
    ``R_CG_i S_pB_i R_CG_j^T + J_i S_att J_j^T`` it precomputed)."""
    frames = schedule.frames
    idx = frames.fixes(index)
    n = len(idx)
    has_rope = bool(frames.rope[index])
    R = np.zeros((3 * n + int(has_rope),) * 2)
    for a, i in enumerate(idx):
        for b, j in enumerate(idx):
            R[3 * a : 3 * a + 3, 3 * b : 3 * b + 3] = (schedule.fix_R_CG[i] @ np.diag(schedule.fix_S_pB[i]) @ schedule.fix_R_CG[j].T
                                                       + schedule.fix_J_att[i] @ schedule.S_att @ schedule.fix_J_att[j].T)
    rates = np.empty(3 * n)
    floor = np.diag(schedule.vision_floor**2)
    for a, i in enumerate(idx):
        R[3 * a : 3 * a + 3, 3 * a : 3 * a + 3] += schedule.fix_cov[i] + floor
        w, y = schedule.fix_omega_C[i], schedule.fix_y[i]
        rates[3 * a : 3 * a + 3] = schedule.fix_R_CG[i] @ (velocity - schedule.fix_v_B[i]) - np.array(
            [w[1] * y[2] - w[2] * y[1], w[2] * y[0] - w[0] * y[2], w[0] * y[1] - w[1] * y[0]])
    if options.time_sync_sigma > 0.0 and not clock_state:
        R[: 3 * n, : 3 * n] += options.time_sync_sigma**2 * np.outer(rates, rates)
    if has_rope:
        S_pB = frames.S_pB[index]
        u = position - frames.p_A[index]
        u = u / max(float(np.linalg.norm(u)), 1e-9)
        R[-1, -1] = schedule.rope_sigma**2 + u @ S_pB @ u
        for a, i in enumerate(idx):
            R[3 * a : 3 * a + 3, -1] = R[-1, 3 * a : 3 * a + 3] = schedule.fix_R_CG[i] @ S_pB @ u
    return R


@pytest.fixture(scope="module")
def short_schedule():
    from fgloc.estimation.ukf import FilterOptions
    from fgloc.estimation.ukf.schedule import prepare
    from fgloc.sim import simulate

    flight = simulate("flight2", seed=5, duration=3.0).flight
    options = FilterOptions(vision_floor=(0.001, 0.002, 0.003), time_sync_sigma=0.004, rope_interval=0.1)
    return prepare(flight, options)[1], options


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**16), st.booleans())
def test_group_noise_equals_numpy(short_schedule, seed, clock_state):
    from fgloc.estimation.ukf.noise import group_noise

    schedule, options = short_schedule
    rng = np.random.default_rng(seed)
    index = int(rng.integers(0, len(schedule.frames)))
    velocity, position = rng.normal(size=3), schedule.frames.p_A[index] + rng.normal(0.0, 7.0, 3)
    got = group_noise(schedule, index, velocity, position, options, clock_state)
    expected = _group_noise_reference(schedule, index, velocity, position, options, clock_state)
    np.testing.assert_array_equal(got, got.T)  # exactly symmetric: the Cholesky fast path takes it
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13 * np.abs(expected).max())  # rounding, relative to the scale


def _circle_poses_reference(Q, radius):
    """The replaced numpy body of conics.circle_poses_batch (LAPACK's batched eigh)."""
    Q = 0.5 * (Q + np.swapaxes(Q, -1, -2))
    Q = Q / np.linalg.norm(Q, axis=(-2, -1), keepdims=True)
    w, V = np.linalg.eigh(Q)
    flip = np.sum(w > 0.0, axis=-1) == 1
    w = np.where(flip[:, None], -w[:, ::-1], w)
    V = np.where(flip[:, None, None], V[:, :, ::-1], V)
    valid = (w[:, 2] >= w[:, 1]) & (w[:, 1] > 0.0) & (w[:, 0] < 0.0)
    l1, l2, l3 = w[:, 2], w[:, 1], w[:, 0]
    v1, v3 = V[:, :, 2], V[:, :, 0]
    span = np.where(valid, l1 - l3, 1.0)
    alpha = np.sqrt(np.clip(l1 - l2, 0.0, None) / span)
    beta = np.sqrt(np.clip(l2 - l3, 0.0, None) / span)
    scale = radius / np.sqrt(np.where(valid, -l1 * l3, 1.0))
    centers, normals = np.empty((len(Q), 2, 3)), np.empty((len(Q), 2, 3))
    for k, s2 in enumerate((1.0, -1.0)):
        n = alpha[:, None] * v1 + s2 * beta[:, None] * v3
        p = scale[:, None] * (l3[:, None] * alpha[:, None] * v1 + s2 * l1[:, None] * beta[:, None] * v3)
        toward = np.where(n[:, 2] > 0.0, -1.0, 1.0)[:, None]
        n, p = n * toward, p * toward
        normals[:, k] = n / np.linalg.norm(n, axis=-1, keepdims=True)
        centers[:, k] = p * np.where(p[:, 2] < 0.0, -1.0, 1.0)[:, None]
    centers[~valid], normals[~valid] = np.nan, np.nan
    return centers, normals


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**16))
def test_circle_poses_kernel_equals_lapack(seed):
    """The same two solutions per conic (their order follows the eigenvectors' signs, which LAPACK
    and the Jacobi kernel choose differently), NaN for the same non-circle rows."""
    from fgloc.base.geometry.conics import circle_poses_batch

    rng = np.random.default_rng(seed)
    Q, _ = _ring_conics(rng, 40)
    Q = Q * rng.choice([-1.0, 1.0], size=(40, 1, 1)) * rng.uniform(0.1, 10.0, (40, 1, 1))  # either sign, any scale
    Q[:3] = np.diag([1.0, 1.0, 1.0])  # no real cone: not a circle's image
    radius = rng.uniform(0.05, 0.2, 40)
    centers, normals = circle_poses_batch(Q, radius)
    c_ref, n_ref = _circle_poses_reference(Q, radius)
    np.testing.assert_array_equal(np.isnan(centers), np.isnan(c_ref))
    ok = ~np.isnan(c_ref[:, 0, 0])
    swapped = np.sum(np.abs(normals[:, ::-1] - n_ref), axis=(1, 2)) < np.sum(np.abs(normals - n_ref), axis=(1, 2))
    centers[swapped], normals[swapped] = centers[swapped, ::-1], normals[swapped, ::-1]
    np.testing.assert_allclose(normals[ok], n_ref[ok], rtol=0, atol=1e-12)
    np.testing.assert_allclose(centers[ok], c_ref[ok], rtol=0, atol=1e-9)  # m at 5-9 m: the closed form amplifies eigenvalue rounding


# -- the sliding window's keyframe linearization: compiled rows against the batch's numpy blocks --


class _FakeGraph:
    """What the measurements' array forms read of a FlightGraph: keyframes with fixes, options, keys."""

    def __init__(self, rng, kernel, n_keyframes=3, marker_ids=(1, 4)):
        from types import SimpleNamespace

        from factors.exposure import Exposure
        from fgloc.estimation.smoothing.graph import Keys

        self.keys = Keys(marker_ids)
        self.options = SimpleNamespace(robust=kernel, robust_quantile=0.99)
        self.rope_sigma = 0.004
        self.vision_floor = np.diag(rng.uniform(1e-4, 2e-3, 3) ** 2)
        self.keyframes = []
        for index in range(n_keyframes):
            positions = []
            for marker in rng.permutation(marker_ids)[: rng.integers(0, len(marker_ids) + 1)]:
                exposure = Exposure(so3.exp(rng.normal(size=3)), rng.normal(size=3) * 3, float(rng.uniform(-0.01, 0.01)),
                                    so3.exp(0.01 * rng.normal(size=3)), 0.3 * rng.normal(size=(3, 3)), rng.normal(size=3),
                                    rng.normal(size=3))
                # sigmas of 1 cm to 10 m: whitened residuals far outside the robust kernel's threshold and inside it
                A = rng.normal(size=(3, 3)) * float(rng.choice([0.01, 10.0]))
                positions.append(SimpleNamespace(marker=int(marker), exposure=exposure, position_C=rng.normal(size=3) * 4,
                                                 covariance_C=A @ A.T + 1e-6 * np.eye(3)))
            self.keyframes.append(SimpleNamespace(index=index, positions=positions, p_A=rng.normal(size=3) * 5))

    def __len__(self):
        return len(self.keyframes)


def _state(rng, n_markers, k, n_keyframes):
    from fgloc.estimation.smoothing.vectorized import StateArrays

    def rows(shape, scale=1.0):
        return rng.normal(size=(n_keyframes,) + shape) * scale

    s = StateArrays(so3.exp(rows((3,))), rows((3,), 5), rows((3,)), rng.uniform(6, 8, n_keyframes), rows((3,), 0.05),
                    rows((), 0.02), rows((3,), 0.02), rows((n_markers, 3), 0.3))
    one = StateArrays(*(np.ascontiguousarray(getattr(s, f)[k : k + 1]) for f in ("R", "p", "v", "rope", "offset", "tau", "gnss", "markers")))
    return s, one


def _dense_reference(blocks, columns_of, size, H, g):
    """The replaced path: each block's rows into (H, g) with fancy indexing."""
    for block in blocks:
        for r in range(len(block.residual)):
            J = np.concatenate([jac[r] for jac in block.jacobians], axis=1)
            cols = np.concatenate([columns_of(int(keys[r])) + np.arange(jac.shape[2]) for jac, keys in zip(block.jacobians, block.keys)])
            H[np.ix_(cols, cols)] += J.T @ J
            g[cols] -= J.T @ block.residual[r]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**16), st.sampled_from(["none", "huber", "cauchy"]))
def test_fiducial_and_rope_keyframe_kernels_equal_the_numpy_blocks(seed, kernel):
    from factors.common import RobustKernel
    from fgloc.estimation.measurements.arrays import NormalColumns
    from fgloc.estimation.measurements.fiducial import FiducialBlocks
    from fgloc.estimation.measurements.rope import RopeBlocks

    rng = np.random.default_rng(seed)
    graph = _FakeGraph(rng, RobustKernel(kernel))
    keys, n = graph.keys, len(graph)
    k = int(rng.integers(0, n))
    full, one = _state(rng, len(keys.marker_ids), k, n)
    # columns as the sliding window lays them out: keyframe states, then the parameters
    layout = {keys.pose(k): 18, keys.velocity(k): 24, keys.gnss(k): 33, keys.rope(k): 36, keys.offset(k): 37, keys.time_offset(k): 40}
    layout.update({keys.marker(k, m): 41 + 3 * i for i, m in enumerate(keys.marker_ids)})
    columns = NormalColumns(18, 24, 33, 36, 37, 40, np.array([41 + 3 * i for i in range(len(keys.marker_ids))], dtype=np.int64))
    size = 41 + 3 * len(keys.marker_ids)
    for cls in (FiducialBlocks, RopeBlocks):
        H0, g0 = rng.normal(size=(size, size)), rng.normal(size=size)
        H, g, H_ref, g_ref = H0.copy(), g0.copy(), H0.copy(), g0.copy()
        cls(graph, range(0, n)).accumulate_keyframe(k, one, H, g, columns)
        # reference: the flight's numpy blocks, the rows of keyframe k only
        blocks = []
        for block in cls(graph).blocks(full):
            mine = np.flatnonzero(np.isin(block.keys[0], [keys.pose(k)]))
            blocks.append(type(block)(block.residual[mine], [j[mine] for j in block.jacobians], [kk[mine] for kk in block.keys], block.loss[mine]))
        _dense_reference(blocks, layout.__getitem__, size, H_ref, g_ref)
        np.testing.assert_allclose(H, H_ref, rtol=1e-10, atol=1e-9 * np.max(np.abs(H_ref - H0)) + 1e-12)
        np.testing.assert_allclose(g, g_ref, rtol=1e-10, atol=1e-9 * np.max(np.abs(g_ref - g0)) + 1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**16))
def test_gauss_markov_kernel_equals_the_numpy_block(seed):
    from fgloc.estimation.smoothing.vectorized import accumulate_gauss_markov, gauss_markov_block

    rng = np.random.default_rng(seed)
    phi, sigma = float(rng.uniform(0.5, 1.0)), float(rng.uniform(1e-4, 1e-2))
    previous, current = rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.02
    H0, g0 = rng.normal(size=(12, 12)), rng.normal(size=12)
    H, g, H_ref, g_ref = H0.copy(), g0.copy(), H0.copy(), g0.copy()
    accumulate_gauss_markov(H, g, phi, sigma, previous, current, 2, 7)
    block = gauss_markov_block(np.array([phi]), np.array([sigma]), [np.array([10]), np.array([11])], previous[None], current[None])
    _dense_reference([block], {10: 2, 11: 7}.__getitem__, 12, H_ref, g_ref)
    np.testing.assert_allclose(H, H_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-12)


# -- the sliding window's elimination: compiled steps against the numpy/LAPACK code they replaced --


def _spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + n * np.eye(n))


def _elimination_reference(link_H, link_g, F, f, S, damping):
    from scipy.linalg import cho_factor, cho_solve

    P = len(link_g) - 2 * S
    index = np.r_[0:S, 2 * S : 2 * S + P]
    H, g = link_H.copy(), link_g.copy()
    H[np.ix_(index, index)] += F
    g[index] += f
    A, B = H[:S, :S], H[:S, S:]
    if damping:
        A = A + damping * np.diag(np.maximum(np.diag(A), 1e-12))
    factor = cho_factor(A, lower=False)
    solved = cho_solve(factor, np.column_stack([g[:S], B]))
    E = H[S:, S:] - B.T @ solved[:, 1:]
    return solved[:, 0], -solved[:, 1:], cho_solve(factor, np.eye(S)), 0.5 * (E + E.T), g[S:] - B.T @ solved[:, 0]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**16), st.integers(1, 6), st.integers(1, 5), st.booleans())
def test_elimination_step_equals_lapack(seed, S, P, damped):
    from fgloc.estimation.smoothing.sliding_window import _elimination_step, _head_solve

    rng = np.random.default_rng(seed)
    n, m = 2 * S + P, S + P
    link_H, link_g, F, f = _spd(rng, n), rng.normal(size=n), _spd(rng, m), rng.normal(size=m)
    damping = 1e-3 if damped else 0.0
    a, K, Ainv = np.empty(S), np.empty((S, m)), np.empty((S, S))
    E, e, ok = _elimination_step(link_H, link_g, F, f, S, damping, a, K, Ainv)
    assert ok
    for got, want in zip((a, K, Ainv, E, e), _elimination_reference(link_H, link_g, F, f, S, damping)):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.max(np.abs(want)))
    cov, step, ok = _head_solve(F, f, damping)
    assert ok
    reference = np.linalg.inv(F + damping * np.diag(np.maximum(np.diag(F), 1e-12)))
    np.testing.assert_allclose(cov, reference, rtol=1e-9, atol=1e-12 * np.max(np.abs(reference)))
    np.testing.assert_allclose(step, reference @ f, rtol=1e-9, atol=1e-12 * np.max(np.abs(reference @ f)))
    # not positive definite: reported, as LAPACK's info > 0 was
    indefinite = F.copy()
    indefinite[0, 0] = -1.0
    assert not _head_solve(indefinite, f, 0.0)[2]
    H_bad = link_H.copy()
    H_bad[0, 0] = -1e6
    assert not _elimination_step(H_bad, link_g, F, f, S, 0.0, a, K, Ainv)[2]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**16), st.integers(2, 7), st.integers(0, 9))
def test_back_substitution_and_slot_covariance_equal_the_composed_maps(seed, W, first):
    """The replaced form: maps c, X, Q composed over the conditionals (slot i's step c + X d + Q p)
    and its marginal conditional covariance plus G head_cov G^T."""
    from fgloc.estimation.smoothing.sliding_window import _back_substitute, _slot_covariance

    rng = np.random.default_rng(seed)
    S, P, capacity = 4, 3, 10
    a, K, Ainv = rng.normal(size=(capacity, S)), 0.4 * rng.normal(size=(capacity, S, S + P)), np.empty((capacity, S, S))
    for r in range(capacity):
        Ainv[r] = _spd(rng, S, 0.1)
    head, parameters, head_cov = rng.normal(size=S), rng.normal(size=P), _spd(rng, S + P)
    rows = [(first + i) % capacity for i in range(W)]
    c, X, Q = np.zeros((W, S)), np.zeros((W, S, S)), np.zeros((W, S, P))
    X[-1] = np.eye(S)
    for i in range(W - 2, -1, -1):
        Kx, Kp = K[rows[i], :, :S], K[rows[i], :, S:]
        c[i], X[i], Q[i] = a[rows[i]] + Kx @ c[i + 1], Kx @ X[i + 1], Kp + Kx @ Q[i + 1]
    expected = c + X @ head + Q @ parameters
    np.testing.assert_allclose(_back_substitute(a, K, first, W, head, parameters), expected, rtol=1e-10, atol=1e-10)
    for i in range(W - 1):
        conditional = np.zeros((S, S))
        for j in range(W - 2, i - 1, -1):
            Kx = K[rows[j], :, :S]
            conditional = Ainv[rows[j]] + Kx @ conditional @ Kx.T
        G = np.concatenate([X[i], Q[i]], axis=1)
        reference = conditional + G @ head_cov @ G.T
        np.testing.assert_allclose(_slot_covariance(K, Ainv, rows[i], W - 1 - i, head_cov), reference, rtol=1e-10, atol=1e-10)


def _floor_triples_reference(fixes, t, p_G, accel, R_CG, period):
    """The replaced per-triple loop of measurements.floor.vision_noise_floor (its z, s, wsum)."""
    z, s, wsum = [], [], []
    for marker in np.unique([f.marker for f in fixes]):
        index = np.array([i for i, f in enumerate(fixes) if f.marker == marker])
        for a, b, c in zip(index[:-2], index[1:-1], index[2:]):
            h1, h2 = t[b] - t[a], t[c] - t[b]
            if not (0.2 * period < h1 < 1.6 * period and 0.2 * period < h2 < 1.6 * period):
                continue
            w = np.array([2.0 / (h1 * (h1 + h2)), -2.0 / (h1 * h2), 2.0 / (h2 * (h1 + h2))])
            residual = w[0] * p_G[a] + w[1] * p_G[b] + w[2] * p_G[c] - accel[b]
            R = R_CG[b]
            z.append(R @ residual)
            s.append(sum(w[j] ** 2 * np.diag(R @ R_CG[i].T @ fixes[i].covariance_C @ R_CG[i] @ R.T) for j, i in enumerate((a, b, c))))
            wsum.append(np.sum(w * w))
    return np.array(z), np.array(s), np.array(wsum)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**16))
def test_vision_floor_equals_the_per_triple_loop(seed):
    """The floor's triples formed per marker at once give the loop's floor (dropped frames, both markers)."""
    from types import SimpleNamespace

    from scipy.optimize import brentq

    from fgloc.estimation.measurements import floor

    rng = np.random.default_rng(seed)
    period, n = 1 / 30, 240
    t = np.sort(np.repeat(np.arange(n // 2) * period, 2) + rng.choice([0.0, 0.0, 0.0, period], n))  # some frames dropped
    # a marker moving at constant velocity, seen with 2 mm of white noise its 1 mm covariances miss
    R_CG, p_C = so3.exp(rng.normal(size=(n, 3)) * 0.2), rng.normal(size=(n, 3))
    p_true = np.column_stack([t, 2 * t, 0 * t]) + rng.normal(size=(n, 3)) * 0.002
    accel = np.zeros((n, 3))
    fixes = []
    for i in range(n):
        A = rng.normal(size=(3, 3)) * 6e-4
        fixes.append(SimpleNamespace(t=float(t[i]), marker=int(i % 2) + 1, position_C=R_CG[i] @ (p_true[i] - p_C[i]),
                                     covariance_C=A @ A.T + 1e-8 * np.eye(3)))
    flight = SimpleNamespace(config=SimpleNamespace(camera=SimpleNamespace(fps=30.0)))
    original = floor._imu_acceleration
    floor._imu_acceleration = lambda flight, times: accel
    try:
        got = floor.vision_noise_floor(flight, fixes, R_CG, p_C)
    finally:
        floor._imu_acceleration = original
    p_G = p_C + np.einsum("nji,nj->ni", R_CG, np.array([f.position_C for f in fixes]))
    z, s, wsum = _floor_triples_reference(fixes, t, p_G, accel, R_CG, period)
    expected = np.zeros(3)
    for axis in range(3):
        ratio = lambda variance: np.median(z[:, axis] ** 2 / (s[:, axis] + wsum * variance)) - floor._CHI2_1_MEDIAN  # noqa: E731
        if ratio(0.0) <= 0.0:
            continue
        high = 1e-6
        while ratio(high) > 0.0 and high < 1.0:
            high *= 10.0
        expected[axis] = np.sqrt(brentq(ratio, 0.0, high, xtol=1e-14))
    assert np.any(expected > 0)  # the case where the floor is measured, not only the zero branch
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**16), st.booleans(), st.integers(1, 3))
def test_output_rows_equal_the_covariance_dict_path(seed, full, n_markers):
    """TrajectoryRows.set_state/set_std (the sliding window's outputs, sigmas by the compiled
    ``_std_row``) against values_to_trajectory with key -> covariance dicts (the replaced path, still
    the batch's and ISAM2's)."""
    import gtsam

    from fgloc.estimation.smoothing.graph import Keys
    from fgloc.estimation.smoothing.output import TrajectoryRows, values_to_trajectory

    rng = np.random.default_rng(seed)
    keys = Keys(tuple(range(1, n_markers + 1)))
    P = 5 + 3 * n_markers
    R, p, v = so3.exp(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3)
    accel, gyro, gnss, offset = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    rope, tau, markers = float(rng.uniform(6, 8)), float(rng.normal() * 1e-3), rng.normal(size=(n_markers, 3))
    A, B = rng.normal(size=(18, 18)), rng.normal(size=(P, P))
    states, parameters = A @ A.T, B @ B.T
    rows = TrajectoryRows(np.array([0.5]), keys.marker_ids, True)
    rows.set_state(0, R, p, v, accel, gyro, gnss, rope, tau, offset, markers)
    rows.set_std(0, R, states if full else states[:9, :9], parameters if full else None)
    got = rows.trajectory()
    values = gtsam.Values()
    values.insert(keys.pose(0), gtsam.Pose3(gtsam.Rot3(R), p))
    values.insert(keys.velocity(0), v)
    values.insert(keys.bias(0), gtsam.imuBias.ConstantBias(accel, gyro))
    values.insert(keys.rope(0), rope)
    values.insert(keys.offset(0), offset)
    values.insert(keys.time_offset(0), tau)
    values.insert(keys.gnss(0), gnss)
    for j, m in enumerate(keys.marker_ids):
        values.insert(keys.marker(0, m), markers[j])
    covariances = {keys.pose(0): states[:6, :6], keys.velocity(0): states[6:9, 6:9]}
    if full:
        covariances.update({keys.bias(0): states[9:15, 9:15], keys.gnss(0): states[15:18, 15:18], keys.rope(0): parameters[:1, :1],
                            keys.offset(0): parameters[1:4, 1:4], keys.time_offset(0): parameters[4:5, 4:5]})
        covariances.update({keys.marker(0, m): parameters[5 + 3 * j : 8 + 3 * j, 5 + 3 * j : 8 + 3 * j] for j, m in enumerate(keys.marker_ids)})
    expected = values_to_trajectory(np.array([0.5]), [0], values, keys, covariances)
    np.testing.assert_allclose(got.position, expected.position, rtol=0, atol=0)
    np.testing.assert_allclose(got.quaternion, expected.quaternion, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(got.velocity, expected.velocity)
    assert list(got.columns) == list(expected.columns) and list(got.std) == list(expected.std)
    for name in expected.columns:
        np.testing.assert_array_equal(got.columns[name], expected.columns[name])
    for name in expected.std:
        np.testing.assert_allclose(got.std[name], expected.std[name], rtol=1e-12, atol=0, equal_nan=True)
