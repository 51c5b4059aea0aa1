"""The direct conic factor: zero residual at the truth, Sampson distance semantics, Jacobians."""

from __future__ import annotations

import gtsam
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from factor_checks import analytic_jacobians, numerical_jacobians
from factors.common import sigmas
from factors.exposure import Exposure
from factors.conic import (
    RingObservation,
    conic_factor,
    marker_in_camera,
    point_sigmas,
    point_weights,
    ring_bias_covariance,
    sample_measured_ellipse,
    sampson_residuals,
)
from fgloc.base.geometry import so3
from fgloc.base.geometry.camera import intrinsics_from_fov
from fgloc.base.geometry.conics import circle_to_pixel_conic, sampson_distances

X, F, D, V, T, E = 1, 2, 3, 4, 5, 6
KEYS = (X, V, F, D, T, E)
K = intrinsics_from_fov(2704, 1520, np.radians(90.0))
RADII = (0.1342, 0.055)


def _scene(rng: np.random.Generator) -> tuple[gtsam.Values, np.ndarray, np.ndarray]:
    """A camera looking down (OpenCV axes: z down) at a bird about 7 m below, tilted randomly."""
    R_GC = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]) @ so3.exp(rng.normal(0, 0.15, 3))
    p_C = rng.normal(0, 20, 3)
    R_GL = so3.exp(np.array([*rng.normal(0, 0.2, 2), rng.uniform(-np.pi, np.pi)]))
    p_L = p_C + np.array([*rng.normal(0, 1.0, 2), -rng.uniform(5.0, 9.0)])
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(gtsam.Rot3(R_GL), p_L))
    values.insert(F, np.array([*rng.normal(0, 0.3, 2), 0.05]))
    values.insert(D, rng.normal(0.0, 0.03, 3))
    values.insert(V, rng.normal(0.0, 3.0, 3))
    values.insert(T, 0.0)
    values.insert(E, np.zeros(3))
    return values, R_GC.T, p_C


def _true_rings(values: gtsam.Values, R_CG: np.ndarray, p_C: np.ndarray, count: int = 8) -> list[RingObservation]:
    pose = values.atPose3(X)
    c, n = marker_in_camera(pose.rotation().matrix(), pose.translation(), values.atPoint3(F), values.atPoint3(D), R_CG, p_C)
    return [RingObservation(r, sample_measured_ellipse(circle_to_pixel_conic(c, n, r, K), count)) for r in RADII]


def test_residual_vanishes_at_the_true_state() -> None:
    values, R_CG, p_C = _scene(np.random.default_rng(1))
    factor = conic_factor(KEYS, _true_rings(values, R_CG, p_C), Exposure(R_CG, p_C), K, sigmas(0.5, 16))
    assert np.abs(factor.unwhitenedError(values)).max() < 1e-6


def test_residual_is_the_sampson_distance() -> None:
    rng = np.random.default_rng(2)
    values, R_CG, p_C = _scene(rng)
    rings = [RingObservation(r.radius, r.points + rng.normal(0, 2.0, r.points.shape)) for r in _true_rings(values, R_CG, p_C)]
    pose = values.atPose3(X)
    c, n = marker_in_camera(pose.rotation().matrix(), pose.translation(), values.atPoint3(F), values.atPoint3(D), R_CG, p_C)
    residual, _ = sampson_residuals(c, n, rings, K, with_jacobian=False)
    expected = np.concatenate([sampson_distances(circle_to_pixel_conic(c, n, r.radius, K), r.points) for r in rings])
    np.testing.assert_allclose(np.abs(residual), expected, rtol=1e-8)
    # Points 2 px off the curve are about 2 px away (Sampson is first-order geometric).
    assert 0.5 < np.sqrt(np.mean(residual**2)) < 4.0


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_conic_jacobians_match_numerical(seed: int) -> None:
    rng = np.random.default_rng(seed)
    values, R_CG, p_C = _scene(rng)
    rings = [RingObservation(r.radius, r.points + rng.normal(0, 1.0, r.points.shape)) for r in _true_rings(values, R_CG, p_C)]
    values.update(T, float(rng.uniform(-0.01, 0.01)))
    values.update(E, rng.normal(0.0, 0.02, 3))
    exposure = Exposure(
        R_CG, p_C, float(rng.uniform(-0.02, 0.02)), so3.exp(rng.normal(0.0, 0.01, 3)), so3.hat(rng.normal(0, 0.5, 3)) @ R_CG,
        rng.normal(0, 5, 3),
    )
    factor = conic_factor(KEYS, rings, exposure, K, sigmas(1.0, 16))
    # Step 1e-7: near a ring point whose Sampson gradient is small the residual is strongly curved in
    # tau (seed 112567190: the 1e-6 central difference is 0.14 % off, 1e-8 agrees to 1e-7).
    analytic, numerical = analytic_jacobians(factor, values), numerical_jacobians(factor, values, step=1e-7)
    scale = np.abs(numerical).max()
    np.testing.assert_allclose(analytic, numerical, atol=1e-5 * scale, rtol=1e-4)


def test_single_ring_observation() -> None:
    values, R_CG, p_C = _scene(np.random.default_rng(4))
    rings = _true_rings(values, R_CG, p_C, count=6)[:1]
    factor = conic_factor(KEYS, rings, Exposure(R_CG, p_C), K, sigmas(1.0, 6))
    assert factor.dim() == 6
    shifted = values.retract(_pose_shift(values, np.array([0, 0, 0, 0.02, 0.0, 0.0])))
    assert np.abs(factor.unwhitenedError(shifted)).max() > 0.5  # 2 cm at 7 m is several pixels


def _pose_shift(values: gtsam.Values, xi: np.ndarray) -> gtsam.VectorValues:
    delta = gtsam.VectorValues()
    delta.insert(X, xi)
    delta.insert(F, np.zeros(3))
    delta.insert(D, np.zeros(3))
    delta.insert(V, np.zeros(3))
    delta.insert(T, np.zeros(1))
    delta.insert(E, np.zeros(3))
    return delta


def test_point_sigmas_carry_the_fit_information() -> None:
    values, R_CG, p_C = _scene(np.random.default_rng(6))
    dense = _true_rings(values, R_CG, p_C, count=64)
    sparse = _true_rings(values, R_CG, p_C, count=8)
    for ring_dense, ring_sparse in zip(dense, sparse):
        perimeter = point_weights(ring_dense.points).sum()
        # Information sum(1 / sigma^2) equals the perimeter's edge points / noise^2 at any sampling.
        for ring in (ring_dense, ring_sparse):
            information = np.sum(1.0 / point_sigmas([ring], 0.5) ** 2)
            assert np.isclose(information, perimeter / 0.25, rtol=0.05)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.01, 0.3), st.sampled_from([-1.0, 1.0]))
def test_ring_bias_covariance_is_a_common_shift_of_the_rings_residuals(seed: int, size: float, sign: float) -> None:
    """A radial edge bias b (every edge point of one ring moved by b along the curve's normal)
    moves each of that ring's residuals by about b and leaves the other ring's alone: the
    covariance ring_bias_covariance models, b^2 in that ring's block."""
    rng = np.random.default_rng(seed)
    bias = sign * size
    values, R_CG, p_C = _scene(rng)
    rings = _true_rings(values, R_CG, p_C)
    pose = values.atPose3(X)
    c, n = marker_in_camera(pose.rotation().matrix(), pose.translation(), values.atPoint3(F), values.atPoint3(D), R_CG, p_C)
    C = circle_to_pixel_conic(c, n, rings[0].radius, K)
    x = np.column_stack([rings[0].points, np.ones(len(rings[0].points))])
    normals = (x @ C)[:, :2]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    shifted = [RingObservation(rings[0].radius, rings[0].points + bias * normals), rings[1]]
    residual, _ = sampson_residuals(c, n, shifted, K, with_jacobian=False)
    np.testing.assert_allclose(np.abs(residual[:8]), abs(bias), rtol=0.05, atol=1e-6)
    assert np.abs(residual[8:]).max() < 1e-6
    assert np.ptp(np.sign(residual[:8])) == 0  # one common sign
    covariance = ring_bias_covariance(shifted, 0.08)
    np.testing.assert_allclose(covariance[:8, :8], 0.0064)
    np.testing.assert_allclose(covariance[8:, 8:], 0.0064)
    assert not covariance[:8, 8:].any()
