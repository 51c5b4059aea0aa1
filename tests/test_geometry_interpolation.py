"""Cubic Hermite interpolation of poses (fgloc.base.geometry.interpolation, Trajectory.at MOTION):
exact at the samples, exact for the motions it is built for (a cubic path with its velocities, a
constant angular rate), and sigmas that stay between their neighbours'."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.flight import Interpolation, Trajectory
from fgloc.base.geometry import so3
from fgloc.base.geometry.interpolation import hermite_positions, hermite_rotations

seeds = st.integers(min_value=0, max_value=2**31 - 1)


def uneven_knots(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.cumsum(rng.uniform(0.02, 0.3, n)) + rng.uniform(-5, 5)


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(min_value=2, max_value=30))
def test_a_cubic_path_with_its_velocities_is_reproduced(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    knots = uneven_knots(rng, n)
    c = rng.normal(size=(4, 3))
    path = lambda t: c[0] + t[:, None] * c[1] + t[:, None] ** 2 * c[2] + t[:, None] ** 3 * c[3]  # noqa: E731
    speed = lambda t: c[1] + 2 * t[:, None] * c[2] + 3 * t[:, None] ** 2 * c[3]  # noqa: E731
    queries = rng.uniform(knots[0], knots[-1], 200)
    scale = 1 + np.max(np.abs(path(queries)))
    np.testing.assert_allclose(hermite_positions(knots, path(knots), speed(knots), queries), path(queries), atol=1e-10 * scale)
    np.testing.assert_array_equal(hermite_positions(knots, path(knots), speed(knots), knots[:-1]), path(knots[:-1]))


@settings(max_examples=40, deadline=None)
@given(seeds, st.integers(min_value=2, max_value=30))
def test_a_constant_angular_rate_is_reproduced(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    knots = uneven_knots(rng, n)
    R0 = so3.exp(rng.normal(size=3))
    rate = rng.normal(size=3) * rng.uniform(0.1, 3.0)
    rotation = lambda t: R0 @ so3.exp(t[:, None] * rate)  # noqa: E731
    queries = rng.uniform(knots[0], knots[-1], 200)
    q = hermite_rotations(knots, so3.matrix_to_quaternion(rotation(knots)), queries)
    error = so3.log(np.swapaxes(rotation(queries), -1, -2) @ so3.quaternion_to_matrix(q))
    assert np.max(np.linalg.norm(error, axis=1)) < 1e-9
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    samples = so3.matrix_to_quaternion(rotation(knots))
    np.testing.assert_array_equal(hermite_rotations(knots, samples, knots), samples)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_motion_sigmas_stay_between_their_neighbours(seed: int) -> None:
    rng = np.random.default_rng(seed)
    knots = uneven_knots(rng, 12)
    sigma = rng.uniform(1e-3, 1.0, 12)
    trajectory = Trajectory(knots, rng.normal(size=(12, 3)), so3.matrix_to_quaternion(so3.exp(rng.normal(size=(12, 3)) * 0.1)),
                            velocity=rng.normal(size=(12, 3)), std={"east": sigma})
    queries = rng.uniform(knots[0], knots[-1], 300)
    resampled = trajectory.at(queries, Interpolation.MOTION).std["east"]
    k = np.clip(np.searchsorted(knots, queries, side="right") - 1, 0, 10)
    assert np.all(resampled >= np.minimum(sigma[k], sigma[k + 1]) * (1 - 1e-12))
    assert np.all(resampled <= np.maximum(sigma[k], sigma[k + 1]) * (1 + 1e-12))
