"""Jacobian checks of the fiducial-position, rope-length and AHRS rotation factors at random states."""

from __future__ import annotations

import gtsam
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from factor_checks import analytic_jacobians, numerical_jacobians, random_pose, random_rotation
from factors.common import RobustKernel, gaussian, robust, sigmas
from factors.exposure import Exposure
from factors.fiducial import fiducial_position_factor
from factors.gauss_markov import gauss_markov_factor, gauss_markov_parameters
from factors.rope import rope_length_factor
from factors.rotation import ahrs_residual_covariance, ahrs_rotation_factor
from fgloc.base.geometry import so3

X, F, D, L, V, T, E = 1, 2, 3, 4, 5, 6, 7
KEYS = (X, V, F, D, T, E)
seeds = st.integers(0, 2**32 - 1)


def _marker_in_camera(R_GL, p_L, t_LF, dt, R_CG, p_C) -> np.ndarray:
    """The factor's model ``y_p = R_CG (p_L + R_GL t_LF - p_C) + dt`` at zero delay and time offset."""
    return R_CG @ (p_L + R_GL @ t_LF - p_C) + dt


def _values(rng: np.random.Generator) -> gtsam.Values:
    values = gtsam.Values()
    values.insert(X, random_pose(rng))
    values.insert(F, rng.normal(0.0, 0.3, 3))
    values.insert(D, rng.normal(0.0, 0.05, 3))
    values.insert(L, float(rng.uniform(5.0, 9.0)))
    values.insert(V, rng.normal(0.0, 3.0, 3))
    values.insert(T, float(rng.uniform(-0.01, 0.01)))
    values.insert(E, rng.normal(0.0, 0.02, 3))
    return values


def _exposure(rng: np.random.Generator) -> Exposure:
    return Exposure(
        random_rotation(rng), rng.normal(0, 10, 3), float(rng.uniform(-0.02, 0.02)), so3.exp(rng.normal(0.0, 0.01, 3)),
        so3.hat(rng.normal(0, 0.5, 3)) @ random_rotation(rng), rng.normal(0, 5, 3), rng.normal(0.0, 1.0, 3),
    )


@settings(max_examples=25, deadline=None)
@given(seeds)
def test_fiducial_jacobians_match_numerical(seed: int) -> None:
    rng = np.random.default_rng(seed)
    values = _values(rng)
    covariance = np.diag(rng.uniform(0.01, 0.1, 3) ** 2)
    factor = fiducial_position_factor(KEYS, rng.normal(0, 5, 3), _exposure(rng), gaussian(covariance))
    np.testing.assert_allclose(analytic_jacobians(factor, values), numerical_jacobians(factor, values), atol=1e-5, rtol=1e-6)


def test_fiducial_residual_is_zero_at_the_truth() -> None:
    rng = np.random.default_rng(3)
    values = _values(rng)
    values.update(T, 0.0)
    values.update(E, np.zeros(3))
    R_CG, p_C = random_rotation(rng), rng.normal(0, 10, 3)
    pose = values.atPose3(X)
    y = _marker_in_camera(pose.rotation().matrix(), pose.translation(), values.atPoint3(F), values.atPoint3(D), R_CG, p_C)
    factor = fiducial_position_factor(KEYS, y, Exposure(R_CG, p_C), sigmas(0.05, 3))
    assert np.abs(factor.unwhitenedError(values)).max() < 1e-12
    # Seen 10 ms later, the bird has moved by v * 10 ms (and turned by dR).
    dR = so3.exp(np.array([0.0, 0.0, 0.01]))
    late = fiducial_position_factor(KEYS, y, Exposure(R_CG, p_C, 0.01, dR), sigmas(0.05, 3))
    moved = 0.01 * values.atVector(V) + pose.rotation().matrix() @ (dR - np.eye(3)) @ values.atPoint3(F)
    np.testing.assert_allclose(late.unwhitenedError(values), R_CG @ moved, atol=1e-12)
    # A camera time offset tau with a static camera is the same as a delay.
    values.update(T, 0.01)
    offset = fiducial_position_factor(KEYS, y, Exposure(R_CG, p_C, 0.0, dR), sigmas(0.05, 3))
    np.testing.assert_allclose(offset.unwhitenedError(values), R_CG @ moved, atol=1e-12)
    # With the bird's body rate, a time offset also turns it by exp(tau omega) (the exposure's dR
    # covers the delay only).
    omega = np.array([0.1, -0.2, 0.4])
    turning = fiducial_position_factor(KEYS, y, Exposure(R_CG, p_C, 0.0, None, omega=omega), sigmas(0.05, 3))
    turned = 0.01 * values.atVector(V) + pose.rotation().matrix() @ (so3.exp(0.01 * omega) - np.eye(3)) @ values.atPoint3(F)
    np.testing.assert_allclose(turning.unwhitenedError(values), R_CG @ turned, atol=1e-12)
    # A UAV position error e moves the true camera centre to p_C - e.
    values.update(T, 0.0)
    values.update(E, np.array([0.01, -0.02, 0.03]))
    np.testing.assert_allclose(factor.unwhitenedError(values), R_CG @ np.array([0.01, -0.02, 0.03]), atol=1e-12)
    # The camera sees the marker where it is: y is the marker centre in C.
    marker_G = pose.translation() + pose.rotation().matrix() @ values.atPoint3(F)
    np.testing.assert_allclose(R_CG.T @ (y - values.atPoint3(D)) + p_C, marker_G, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seeds)
def test_rope_jacobians_match_numerical(seed: int) -> None:
    rng = np.random.default_rng(seed)
    values = _values(rng)
    p_A = rng.normal(0, 10, 3)
    for factor in (rope_length_factor(X, L, p_A, sigmas(0.05, 1)), rope_length_factor(X, L, p_A, sigmas(0.05, 1), gnss_key=E)):
        np.testing.assert_allclose(analytic_jacobians(factor, values), numerical_jacobians(factor, values), atol=1e-5, rtol=1e-6)
    shifted = rope_length_factor(X, L, p_A, sigmas(0.05, 1), gnss_key=E)
    expected = np.linalg.norm(values.atPose3(X).translation() - p_A + values.atPoint3(E)) - values.atDouble(L)
    assert np.isclose(shifted.unwhitenedError(values)[0], expected)


@settings(max_examples=10, deadline=None)
@given(seeds)
def test_gauss_markov_factor(seed: int) -> None:
    rng = np.random.default_rng(seed)
    values = gtsam.Values()
    values.insert(1, rng.normal(0, 0.02, 3))
    values.insert(2, rng.normal(0, 0.02, 3))
    factor = gauss_markov_factor(1, 2, 0.015, 20.0, 1.0 / 30.0)
    phi, sigma_w = gauss_markov_parameters(0.015, 20.0, 1.0 / 30.0)
    np.testing.assert_allclose(factor.unwhitenedError(values), values.atPoint3(2) - phi * values.atPoint3(1))
    # Stationary: phi^2 sigma^2 + sigma_w^2 = sigma^2.
    assert np.isclose(phi**2 * 0.015**2 + sigma_w**2, 0.015**2)
    np.testing.assert_allclose(analytic_jacobians(factor, values), numerical_jacobians(factor, values), atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(seeds, st.floats(0.0, 2.5))
def test_rotation_jacobians_match_numerical(seed: int, error_angle: float) -> None:
    rng = np.random.default_rng(seed)
    values = _values(rng)
    R_GL = values.atPose3(X).rotation().matrix()
    axis = rng.normal(size=3)
    R_reference = R_GL @ so3.exp(axis / np.linalg.norm(axis) * error_angle)
    noise = gaussian(ahrs_residual_covariance(R_reference, np.radians(0.2), np.radians(1.0)))
    factor = ahrs_rotation_factor(X, R_reference, noise)
    np.testing.assert_allclose(analytic_jacobians(factor, values), numerical_jacobians(factor, values), atol=1e-4, rtol=1e-5)


def test_ahrs_covariance_puts_heading_about_vertical() -> None:
    rng = np.random.default_rng(5)
    R_reference = random_rotation(rng)
    covariance = ahrs_residual_covariance(R_reference, 0.01, 0.1)
    vertical_L = R_reference.T @ np.array([0.0, 0.0, 1.0])
    assert np.isclose(vertical_L @ covariance @ vertical_L, 0.1**2)


def test_robust_kernel_downweights_large_residuals() -> None:
    rng = np.random.default_rng(7)
    values = _values(rng)
    values.update(T, 0.0)
    values.update(E, np.zeros(3))
    R_CG, p_C = random_rotation(rng), rng.normal(0, 10, 3)
    pose = values.atPose3(X)
    y = _marker_in_camera(pose.rotation().matrix(), pose.translation(), values.atPoint3(F), values.atPoint3(D), R_CG, p_C)
    outlier = y + np.array([1.0, 0.0, 0.0])  # 20 sigma
    plain = fiducial_position_factor(KEYS, outlier, Exposure(R_CG, p_C), sigmas(0.05, 3))
    huber = fiducial_position_factor(KEYS, outlier, Exposure(R_CG, p_C), robust(sigmas(0.05, 3), RobustKernel.HUBER, 1.345))
    cauchy = fiducial_position_factor(KEYS, outlier, Exposure(R_CG, p_C), robust(sigmas(0.05, 3), RobustKernel.CAUCHY, 2.0))
    assert cauchy.error(values) < huber.error(values) < plain.error(values)
