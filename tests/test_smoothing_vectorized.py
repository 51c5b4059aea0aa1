"""The batch solver's vectorized vision and rope factors agree with the CustomFactors (whose
Jacobians tests/test_factors_*.py check numerically), and its banded marginals with a dense inverse."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.stats import chi2

from factor_checks import assert_batch_matches_custom_factors
from factors.common import RobustKernel
from factors.conic import RingObservation, sampson_residuals
from fgloc.estimation.measurements import conic
from fgloc.sim import load_scenario, simulate
from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, VisionFactor, build_graph, initial_values, run_smoother
from fgloc.estimation.smoothing.graph import FlightGraph
from fgloc.estimation.smoothing.keyframes import build_keyframes
from fgloc.estimation.smoothing.sparse_lm import SparseProblem, _block_triplets, banded_marginals, optimize_sparse
from fgloc.estimation.smoothing.vectorized import gather


@pytest.fixture(scope="module")
def flight():
    return simulate(load_scenario("flight2"), seed=101, duration=2.0).flight


@pytest.mark.parametrize("kind", [VisionFactor.POSITION, VisionFactor.CONIC])
def test_vectorized_linearization_matches_custom_factors(flight, kind) -> None:
    graph = build_graph(flight, SmootherOptions(measurement=kind))
    values = initial_values(graph)
    # A non-zero camera time offset: the bird is carried (moved and turned) over it as well.
    for key in {graph.keys.time_offset(k) for k in range(len(graph))}:
        values.update(key, 0.004)
    # Same error and normal equations as gtsam's linearization of the CustomFactor graph.
    assert_batch_matches_custom_factors(graph, values)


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


def _shift(problem: SparseProblem, key: int, column: int, step: float) -> gtsam.VectorValues:
    delta = gtsam.VectorValues()
    for other in problem.key_list:
        d = np.zeros(problem.layout.dims[other])
        if other == key:
            d[column] = step
        delta.insert(other, d)
    return delta


def _vectorized_residual(problem: SparseProblem, values: gtsam.Values) -> np.ndarray:
    return np.concatenate([b.residual.ravel() for b in problem.vectorized.blocks(gather(problem.graph, values), with_jacobians=False)])


@pytest.mark.parametrize("kind", [VisionFactor.POSITION, VisionFactor.CONIC])
def test_vectorized_jacobians_match_central_differences(flight, kind) -> None:
    """Every key a vision, rope or Gauss-Markov block touches, at a state off the truth (perturbed,
    a non-zero camera time offset and UAV position error): the analytic Jacobian against central
    differences of the block's own residual. Without a robust kernel: its reweighting holds the
    weights fixed per iteration (IRLS), which is not the derivative of the reweighted residual."""
    graph = build_graph(flight, SmootherOptions(measurement=kind, robust=RobustKernel.NONE))
    values = initial_values(graph)
    rng = np.random.default_rng(7)
    problem = SparseProblem(graph, values)
    noise = gtsam.VectorValues()
    for key in problem.key_list:
        noise.insert(key, rng.normal(0.0, 1e-3, problem.layout.dims[key]))
    values = values.retract(noise)
    for k in range(len(graph)):
        values.update(graph.keys.time_offset(k), 0.004)
        values.update(graph.keys.gnss(k), rng.normal(0.0, 0.02, 3))
    rows, columns, entries, row = [], [], [], 0
    for block in problem.vectorized.blocks(gather(graph, values)):
        i, j, v, _, row = _block_triplets(block, problem.layout, row)
        rows.append(i); columns.append(j); entries.append(v)
    A = sp.csr_matrix((np.concatenate(entries), (np.concatenate(rows), np.concatenate(columns))), shape=(row, problem.layout.size)).toarray()
    keys, k = graph.keys, len(graph) // 2
    touched = [keys.pose(k), keys.velocity(k), keys.offset(k), keys.time_offset(k), keys.gnss(k), keys.rope(k)]
    touched += [keys.marker(k, m) for m in keys.marker_ids]
    step = 1e-6
    for key in touched:
        offset = problem.layout.band_offset[key]
        for column in range(problem.layout.dims[key]):
            numerical = (_vectorized_residual(problem, values.retract(_shift(problem, key, column, step)))
                         - _vectorized_residual(problem, values.retract(_shift(problem, key, column, -step)))) / (2.0 * step)
            analytic = A[:, offset + column]
            assert np.abs(numerical).max() > 0.0 or key == keys.rope(k)
            np.testing.assert_allclose(analytic, numerical, atol=1e-6 * max(np.abs(A).max(), 1.0), rtol=1e-4)


def test_conic_covariance_widens_an_observation_its_fix_cannot_explain(flight) -> None:
    """A ring with half its sampled points moved 2 px (as a partial-arc fit does) gets its factor's
    covariance scaled so that the chi-square at its fix equals the gate; a clean observation keeps
    its covariance (edge noise, edge bias, floor), and the gate can be switched off."""
    options = SmootherOptions(measurement=VisionFactor.CONIC)
    graph = build_graph(flight, options)
    ungated = FlightGraph(flight, build_keyframes(flight, options), replace(options, conic_consistency_quantile=None))
    assert graph.edge_bias_px > 0.0
    K = flight.config.camera.model.K
    observations = [obs for kf in graph.keyframes for obs in kf.conics if len(obs.rings) == 2 and obs.view is not None]
    gate = chi2.ppf(options.conic_consistency_quantile, 16)

    def statistic(obs, covariance):
        residual, _ = sampson_residuals(obs.view[0], obs.view[1], obs.rings, K, with_jacobian=False)
        return float(residual @ np.linalg.solve(covariance, residual))

    clean = next(obs for obs in observations if statistic(obs, conic.covariance(ungated, obs)) < gate)
    np.testing.assert_array_equal(conic.covariance(graph, clean), conic.covariance(ungated, clean))
    inner = clean.rings[1]
    moved = inner.points.copy()
    moved[:4] += 2.0 * (moved[:4] - moved.mean(axis=0)) / np.linalg.norm(moved[:4] - moved.mean(axis=0), axis=1, keepdims=True)
    bad = replace(clean, rings=[clean.rings[0], RingObservation(inner.radius, moved)])
    plain = conic.covariance(ungated, bad)
    assert statistic(bad, plain) > 10 * gate
    widened = conic.covariance(graph, bad)
    np.testing.assert_allclose(widened, plain * statistic(bad, plain) / gate, rtol=1e-12)
    assert np.isclose(statistic(bad, widened), gate, rtol=1e-9)


def test_conic_batch_converges_like_the_position_batch() -> None:
    """From the position batch's solution (the warm start of every conic batch) Levenberg-Marquardt
    on the conic graph stops on its relative-decrease test within a few iterations (before the
    edge-bias and consistency terms: 19 iterations on this flight, the cost still falling by ~1e-6
    per iteration at the end, gain ratios around 0.13)."""
    short = simulate(load_scenario("flight2"), duration=10.0).flight
    result = run_smoother(short, SmootherMethod.BATCH, SmootherOptions(measurement=VisionFactor.CONIC, marginals=False))
    assert result.diagnostics["converged"]
    assert result.diagnostics["iterations"] <= 9
