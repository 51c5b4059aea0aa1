"""Shared helpers of the factor tests: random states and numerical Jacobians of gtsam factors."""

from __future__ import annotations

import gtsam
import numpy as np

from fgloc.base.geometry import so3


def random_rotation(rng: np.random.Generator, scale: float = np.pi) -> np.ndarray:
    return so3.exp(rng.uniform(-1.0, 1.0, 3) * scale / np.sqrt(3.0))


def random_pose(rng: np.random.Generator, position_scale: float = 10.0) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(random_rotation(rng)), rng.normal(0.0, position_scale, 3))


def numerical_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values, step: float = 1e-6) -> np.ndarray:
    """Central differences of the factor's whitened error over the retraction of each of its keys,
    stacked in key order (the layout of ``factor.linearize(values).jacobian()[0]``)."""
    blocks = []
    for key in factor.keys():
        dimension = _dimension(values, key)
        block = np.empty((factor.dim(), dimension))
        for j in range(dimension):
            plus, minus = _shifted(values, key, j, step, dimension), _shifted(values, key, j, -step, dimension)
            block[:, j] = (factor.whitenedError(plus) - factor.whitenedError(minus)) / (2.0 * step)
        blocks.append(block)
    return np.hstack(blocks)


def analytic_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> np.ndarray:
    """The whitened Jacobian of the factor's linearization at ``values``."""
    A, _ = factor.linearize(values).jacobian()
    return A


def _dimension(values: gtsam.Values, key: int) -> int:
    zero = values.zeroVectors()
    return len(zero.at(key))


def _shifted(values: gtsam.Values, key: int, index: int, step: float, dimension: int) -> gtsam.Values:
    delta = gtsam.VectorValues()
    for other in values.keys():
        vector = np.zeros(_dimension(values, other))
        if other == key:
            vector[index] = step
        delta.insert(other, vector)
    return values.retract(delta)


def assert_batch_matches_custom_factors(graph, values: gtsam.Values):
    """The sparse batch's linearization at ``values`` (its vectorized factors) against gtsam's of
    the CustomFactor graph: the same error, normal equations and gradient. Returns the problem."""
    from fgloc.estimation.smoothing.sparse_lm import SparseProblem

    problem = SparseProblem(graph, values)
    A, b, error = problem.linearize(values)
    full = graph.full_graph(values)
    assert np.isclose(error, full.error(values), rtol=1e-9)
    i, j, v = full.linearize(values).sparseJacobian_()
    size = problem.layout.size
    dense = np.zeros((int(i.max()), size + 1))
    dense[i.astype(int) - 1, j.astype(int) - 1] = v
    A_gtsam = dense[:, :size][:, np.argsort(problem.layout.permutation)]
    H_gtsam, H = A_gtsam.T @ A_gtsam, (A.T @ A).toarray()
    assert np.abs(H - H_gtsam).max() <= 1e-7 * np.abs(H_gtsam).max()
    g_gtsam = A_gtsam.T @ dense[:, size]
    assert np.abs(A.T @ b - g_gtsam).max() <= 1e-7 * max(np.abs(g_gtsam).max(), 1.0)
    return problem
