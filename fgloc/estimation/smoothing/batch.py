"""Batch optimization of a whole flight's graph, and marginal covariances.

The choice of optimizer sits behind :func:`solve_batch`. Measured on this machine (gtsam 4.3.0):
gtsam's C++ optimizers hand the whole Values to every Python CustomFactor call by copy, so each
call costs more as the graph grows (4 ms per call at 20,000 values); ``graph.linearize(values)``
called from Python passes the Values by reference (about 7 us per trivial CustomFactor call, flat
in the graph's size), but the vision factors' own Python bodies cost 100-200 us each. Three solvers:

* ``SPARSE_LM`` (default, :mod:`fgloc.estimation.smoothing.sparse_lm`): gtsam linearizes only the built-in
  factors; vision and rope factors are linearized for the whole flight at once with numpy; the
  damped normal equations are banded along time and solved by LAPACK's banded Cholesky.
  20 s of flight2: 1.7 s (against 11 s for PYTHON_LM), same minimum to 1e-8 relative.
* ``PYTHON_LM``: a Levenberg-Marquardt loop driven from Python over the CustomFactor graph:
  linearize, add Marquardt damping (``lambda diag(H)`` as JacobianFactors), solve with gtsam's
  multifrontal Cholesky along the time ordering, retract, accept or reject.
* ``GTSAM_LM``: gtsam's LevenbergMarquardtOptimizer (the Values copy makes it quadratic in the
  flight's length; for small graphs and cross-checks only).
"""

from __future__ import annotations

import time

import gtsam
import numpy as np

from fgloc.estimation.smoothing.options import BatchSolver
from fgloc.estimation.smoothing.report import BatchReport
from fgloc.estimation.smoothing.sparse_lm import optimize_sparse

_LAMBDA_INITIAL = 1e-4
_LAMBDA_MIN, _LAMBDA_MAX = 1e-10, 1e10


def optimize_batch(
    graph: gtsam.NonlinearFactorGraph,
    initial: gtsam.Values,
    ordering: gtsam.Ordering,
    solver: BatchSolver = BatchSolver.PYTHON_LM,
    max_iterations: int = 30,
    relative_tolerance: float = 1e-6,
) -> tuple[gtsam.Values, BatchReport]:
    """Minimize the graph's error from ``initial``; the one entry point for every batch solver."""
    start = time.perf_counter()
    if solver is BatchSolver.GTSAM_LM:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_iterations)
        params.setRelativeErrorTol(relative_tolerance)
        params.setOrdering(ordering)
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
        values = optimizer.optimize()
        report = BatchReport(optimizer.iterations(), graph.error(initial), graph.error(values), True, solver.value)
    else:
        values, report = _python_levenberg_marquardt(graph, initial, ordering, max_iterations, relative_tolerance)
    report.seconds = time.perf_counter() - start
    return values, report


def solve_batch(graph, initial: gtsam.Values, options, problem=None) -> tuple[gtsam.Values, BatchReport]:
    """Optimize a :class:`fgloc.estimation.smoothing.graph.FlightGraph` from ``initial`` with the solver of
    ``options.solver`` (see the module docstring): the one place the batch solver is chosen.
    ``problem``: the sparse solver's :class:`fgloc.estimation.smoothing.sparse_lm.SparseProblem` to
    solve in (it keeps the final linearization for the marginals)."""
    solver = BatchSolver(options.solver)
    if solver is BatchSolver.SPARSE_LM:
        return optimize_sparse(graph, initial, options.max_iterations, options.relative_tolerance, problem)
    return optimize_batch(graph.full_graph(initial), initial, graph.ordering(), solver, options.max_iterations, options.relative_tolerance)


def _dimensions(values: gtsam.Values) -> dict[int, int]:
    zero = values.zeroVectors()
    return {key: len(zero.at(key)) for key in values.keys()}


def _python_levenberg_marquardt(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ordering: gtsam.Ordering, max_iterations: int, tolerance: float
) -> tuple[gtsam.Values, BatchReport]:
    dims = _dimensions(values)
    error = graph.error(values)
    report = BatchReport(initial_error=error, solver=BatchSolver.PYTHON_LM.value, errors=[error])
    damping = _LAMBDA_INITIAL
    for iteration in range(max_iterations):
        linear = graph.linearize(values)
        hessian_diagonal = _hessian_diagonal(linear, dims)
        improved = False
        while damping <= _LAMBDA_MAX:
            damped = linear.clone()
            for key, diagonal in hessian_diagonal.items():
                # Marquardt's scaling lambda * diag(H), floored so unconstrained directions stay solvable.
                weight = np.sqrt(damping * np.maximum(diagonal, 1e-6))
                damped.add(gtsam.JacobianFactor(key, np.diag(weight), np.zeros(dims[key]), gtsam.noiseModel.Unit.Create(dims[key])))
            try:
                delta = damped.optimize(ordering)
            except RuntimeError:
                damping *= 10.0
                continue
            candidate = values.retract(delta)
            candidate_error = graph.error(candidate)
            if np.isfinite(candidate_error) and candidate_error <= error:
                improved = True
                decrease = (error - candidate_error) / max(error, 1e-300)
                values, error = candidate, candidate_error
                damping = max(damping / 10.0, _LAMBDA_MIN)
                break
            damping *= 10.0
        report.iterations = iteration + 1
        report.errors.append(error)
        if not improved:
            report.converged = True  # no step lowers the error: at a (local) minimum
            break
        if decrease < tolerance:
            report.converged = True
            break
    report.final_error = error
    return values, report


def _hessian_diagonal(linear: gtsam.GaussianFactorGraph, dims: dict[int, int]) -> dict[int, np.ndarray]:
    """Diagonal of ``A^T A`` per key (the Gauss-Newton Hessian's), from each factor's Jacobian."""
    diagonal = {key: np.zeros(d) for key, d in dims.items()}
    for i in range(linear.size()):
        factor = linear.at(i)
        if factor is None:
            continue
        A, _ = factor.jacobian()
        column = 0
        squares = np.sum(A * A, axis=0)
        for key in factor.keys():
            d = dims[key]
            diagonal[key] += squares[column : column + d]
            column += d
    return diagonal


def marginal_covariances(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ordering: gtsam.Ordering, keys: list[int]
) -> dict[int, np.ndarray]:
    """Marginal covariances of ``keys`` (tangent space at ``values``), from one multifrontal
    elimination of the graph linearized at ``values``: Cholesky, and QR when Cholesky reports an
    indeterminate system (it squares the condition number, and the graph mixes metre-level states
    with sub-millimetre random walks). Raises RuntimeError (gtsam's IndeterminantLinearSystem)
    when even QR finds the system singular."""
    linear = graph.linearize(values)
    try:
        bayes_tree = linear.eliminateMultifrontal(ordering)
    except RuntimeError as error:
        if "ndetermina" not in str(error):
            raise
        bayes_tree = linear.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    return {key: bayes_tree.marginalCovariance(key) for key in keys}


def first_line(error: BaseException) -> str:
    """The first non-empty line of an error message (gtsam's run over many lines)."""
    return next((line.strip() for line in str(error).splitlines() if line.strip()), type(error).__name__)
