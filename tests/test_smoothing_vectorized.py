"""The batch solver's vectorized vision and rope factors agree with the CustomFactors (whose
Jacobians tests/test_factors_*.py check numerically), and its banded marginals with a dense inverse."""

from __future__ import annotations

import numpy as np
import pytest

from fgloc.sim import load_scenario, simulate
from fgloc.smoothing import MeasurementKind, SmootherOptions, build_graph, initial_values
from fgloc.smoothing.sparse_lm import SparseProblem, banded_marginals, optimize_sparse


@pytest.fixture(scope="module")
def flight():
    return simulate(load_scenario("flight2"), seed=101, duration=2.0).flight


@pytest.mark.parametrize("kind", [MeasurementKind.POSITION, MeasurementKind.CONIC])
def test_vectorized_linearization_matches_custom_factors(flight, kind) -> None:
    graph = build_graph(flight, SmootherOptions(measurement=kind))
    values = initial_values(graph)
    # A non-zero camera time offset: the bird is carried (moved and turned) over it as well.
    for key in {graph.keys.time_offset(k) for k in range(len(graph))}:
        values.update(key, 0.004)
    problem = SparseProblem(graph, values)
    A, b, error = problem.linearize(values)
    full = graph.full_graph(values)
    assert np.isclose(error, full.error(values), rtol=1e-9)
    # Same normal equations as gtsam's linearization of the CustomFactor graph.
    linear = full.linearize(values)
    i, j, v = linear.sparseJacobian_()
    size = problem.layout.size
    rows = int(i.max())
    dense = np.zeros((rows, size + 1))
    dense[i.astype(int) - 1, j.astype(int) - 1] = v
    A_gtsam = dense[:, :size][:, np.argsort(problem.layout.permutation)]
    H_gtsam = A_gtsam.T @ A_gtsam
    H = (A.T @ A).toarray()
    assert np.abs(H - H_gtsam).max() <= 1e-7 * np.abs(H_gtsam).max()
    g_gtsam = A_gtsam.T @ dense[:, size]
    assert np.abs(A.T @ b - g_gtsam).max() <= 1e-7 * max(np.abs(g_gtsam).max(), 1.0)


def test_banded_marginals_match_dense_inverse(flight) -> None:
    graph = build_graph(flight, SmootherOptions())
    values, report = optimize_sparse(graph, initial_values(graph), 10)
    assert report.final_error < report.initial_error
    marginals = banded_marginals(graph, values)
    problem = SparseProblem(graph, values)
    A, _, _ = problem.linearize(values)
    inverse = np.linalg.inv((A.T @ A).toarray())
    for key, offset in problem.layout.band_offset.items():
        d = problem.layout.dims[key]
        block = inverse[offset : offset + d, offset : offset + d]
        np.testing.assert_allclose(marginals[key], block, rtol=1e-5, atol=1e-6 * np.abs(block).max())
