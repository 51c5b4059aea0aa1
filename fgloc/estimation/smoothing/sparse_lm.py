"""Levenberg-Marquardt over a whole flight with a banded normal-equation solve.

Per iteration: gtsam linearizes the built-in factors (IMU, priors, random walks, AHRS) in C++ and
hands them over as one sparse matrix (``sparseJacobian_``); the vision and rope factors are
linearized for all measurements at once with numpy (:mod:`fgloc.estimation.smoothing.vectorized`). With the
columns ordered keyframe by keyframe the normal equations are banded (a keyframe couples only to
its neighbours), so each damped solve is one banded Cholesky (LAPACK), linear in the flight's
length. Measured on this machine: see benchmarks/bench_smoothing.py.
"""

from __future__ import annotations

import time

import gtsam
import numpy as np
import scipy.sparse as sp
from numba import njit
from threadpoolctl import threadpool_limits
from scipy.linalg import LinAlgError, cho_solve_banded, cholesky_banded, solve_triangular

from fgloc.estimation.smoothing.report import BatchReport
from fgloc.estimation.smoothing.graph import FlightGraph
from fgloc.estimation.measurements.arrays import Block
from fgloc.estimation.smoothing.vectorized import VectorizedFactors, gather

_LAMBDA_INITIAL = 1e-6
_LAMBDA_MAX = 1e8


class _Layout:
    """Column offsets of every key: gtsam's (sorted keys) and the banded solver's (by keyframe)."""

    def __init__(self, graph: FlightGraph, values: gtsam.Values):
        self.dims = {int(key): int(d) for key, d in values.dims().items()}  # one C++ call, not one per key
        self.sorted_keys = sorted(self.dims)
        self.gtsam_offset, offset = {}, 0
        for key in self.sorted_keys:
            self.gtsam_offset[key] = offset
            offset += self.dims[key]
        self.size = offset
        self.band_offset, offset = {}, 0
        for k in range(len(graph)):
            for key in graph.keys.of_keyframe(k):
                self.band_offset[key] = offset
                offset += self.dims[key]
        # gtsam column -> banded column (one repeat per key, not one slice assignment)
        dims = np.array([self.dims[key] for key in self.sorted_keys], dtype=np.int64)
        band = np.array([self.band_offset[key] for key in self.sorted_keys], dtype=np.int64)
        within = np.arange(self.size, dtype=np.int64) - np.repeat(np.cumsum(dims) - dims, dims)
        self.permutation = np.repeat(band, dims) + within
        self.offset_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _block_triplets(block: Block, layout: _Layout, row0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    n, d = block.residual.shape
    rows = row0 + np.arange(n * d).reshape(n, d)
    I, J, V = [], [], []
    for jac, keys in zip(block.jacobians, block.keys):
        width = jac.shape[2]
        cached = layout.offset_cache.get(id(keys))
        if cached is None or cached[0] is not keys:  # key arrays are built once per block
            cached = (keys, np.array([layout.band_offset[int(key)] for key in keys]))
            layout.offset_cache[id(keys)] = cached
        offsets = cached[1]
        cols = offsets[:, None, None] + np.arange(width)[None, None, :]
        # int32 indices: half the memory of the triplets (a 30-minute flight has ~17 million).
        I.append(np.broadcast_to(rows[:, :, None], (n, d, width)).astype(np.int32).ravel())
        J.append(np.broadcast_to(cols, (n, d, width)).astype(np.int32).ravel())
        V.append(jac.ravel())
    return np.concatenate(I), np.concatenate(J), np.concatenate(V), -block.residual.ravel(), row0 + n * d


_PRIORS_BY_TYPE = (
    ("atPose3", gtsam.PriorFactorPose3),
    ("atPoint3", gtsam.PriorFactorPoint3),
    ("atConstantBias", gtsam.PriorFactorConstantBias),
    ("atDouble", gtsam.PriorFactorDouble),
    ("atVector", gtsam.PriorFactorVector),
)


def _negligible_prior(key: int, values: gtsam.Values, dim: int) -> gtsam.NonlinearFactor:
    """A prior of no weight at the key's current value, of the key's own type: a variable that no
    built-in factor touches (a pose inside an IMU gap is held by vectorized factors only) still
    needs its columns in gtsam's Jacobian."""
    noise = gtsam.noiseModel.Isotropic.Sigma(dim, 1e6)
    for getter, prior in _PRIORS_BY_TYPE:
        try:
            value = getattr(values, getter)(key)
        except RuntimeError:
            continue
        return prior(key, value, noise)
    raise TypeError(f"no prior for the value type of key {gtsam.DefaultKeyFormatter(key)}")


class SparseProblem:
    """The batch problem in a form the banded solver can linearize quickly."""

    def __init__(self, graph: FlightGraph, values: gtsam.Values):
        self.graph = graph
        self.builtin = graph.builtin_graph(values)
        self.vectorized = VectorizedFactors(graph)
        self.layout = _Layout(graph, values)
        missing = set(self.layout.dims) - set(self.builtin.keys())
        for key in sorted(missing):  # keep gtsam's column numbering complete (negligible information)
            self.builtin.add(_negligible_prior(key, values, self.layout.dims[key]))
        self.key_list = list(self.layout.dims)
        self._slices = [(key, slice(self.layout.band_offset[key], self.layout.band_offset[key] + self.layout.dims[key]))
                        for key in self.key_list]
        # The state arrays of the Values last evaluated (a step's error, then its linearization when
        # accepted, read the same Values) and the last linearization (the marginals reuse the
        # optimizer's final one): gtsam value reads cost a Python call per variable.
        self._state: tuple[gtsam.Values, object] | None = None
        self._linearization: tuple[gtsam.Values, tuple[sp.csr_matrix, np.ndarray, float]] | None = None

    def state(self, values: gtsam.Values):
        """:func:`gather` of ``values``, kept for the next call with the same Values object."""
        if self._state is None or self._state[0] is not values:
            self._state = (values, gather(self.graph, values))
        return self._state[1]

    def error(self, values: gtsam.Values) -> float:
        s = self.state(values)
        return float(self.builtin.error(values) + sum(block.loss.sum() for block in self.vectorized.blocks(s, with_jacobians=False)))

    def linearize(self, values: gtsam.Values) -> tuple[sp.csr_matrix, np.ndarray, float]:
        """Whitened Jacobian (banded column order), right-hand side ``-r`` and the error (the
        previous call's when ``values`` is the Values object it linearized)."""
        if self._linearization is not None and self._linearization[0] is values:
            return self._linearization[1]
        linear = self.builtin.linearize(values)
        triplets = linear.sparseJacobian_()
        i = triplets[0].astype(np.int64) - 1
        j = triplets[1].astype(np.int64) - 1
        v = triplets[2]
        rhs_column = j == self.layout.size
        rows_builtin = int(i.max()) + 1 if len(i) else 0
        b = np.zeros(rows_builtin)
        b[i[rhs_column]] = v[rhs_column]
        keep = ~rhs_column
        I, J, V, B = [i[keep].astype(np.int32)], [self.layout.permutation[j[keep]].astype(np.int32)], [v[keep]], [b]
        error = 0.5 * float(b @ b)
        row = rows_builtin
        for block in self.vectorized.blocks(self.state(values)):
            bi, bj, bv, bb, row = _block_triplets(block, self.layout, row)
            I.append(bi); J.append(bj); V.append(bv); B.append(bb)
            error += float(block.loss.sum())
        A = sp.csr_matrix((np.concatenate(V), (np.concatenate(I), np.concatenate(J))), shape=(row, self.layout.size))
        self._linearization = None  # the previous A is no longer needed: free it before the next is kept
        self._linearization = (values, (A, np.concatenate(B), error))
        return self._linearization[1]

    def release(self) -> None:
        """Drop the kept linearization and state (the largest arrays of a solve)."""
        self._linearization = self._state = None

    def retract(self, values: gtsam.Values, delta_banded: np.ndarray) -> gtsam.Values:
        delta = gtsam.VectorValues()
        insert = delta.insert
        for key, part in self._slices:
            insert(key, delta_banded[part])
        return values.retract(delta)


def _bandwidth(A: sp.csr_matrix) -> int:
    """Upper bandwidth of ``A^T A``: the widest column span of any row of ``A`` (two columns are
    coupled exactly when some row holds both)."""
    lengths = np.diff(A.indptr)
    rows = np.flatnonzero(lengths)
    if len(rows) == 0:
        return 0
    starts = A.indptr[rows]
    return int((np.maximum.reduceat(A.indices, starts) - np.minimum.reduceat(A.indices, starts)).max())


@njit(cache=True)
def _accumulate_band(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, u: int, ab: np.ndarray) -> None:
    """``ab[u + i - j, j] += A[r, i] A[r, j]`` for every row r and column pair i <= j of its
    entries (a repeated column in a row counts its cross product twice, as in ``(x + y)^2``)."""
    for r in range(len(indptr) - 1):
        end = indptr[r + 1]
        for a in range(indptr[r], end):
            ja, va = indices[a], data[a]
            ab[u, ja] += va * va
            for b in range(a + 1, end):
                jb = indices[b]
                w = va * data[b]
                if ja == jb:
                    ab[u, ja] += 2.0 * w
                elif ja < jb:
                    ab[u + ja - jb, jb] += w
                else:
                    ab[u + jb - ja, ja] += w


def _normal_band(A: sp.csr_matrix) -> tuple[np.ndarray, int]:
    """The upper band of ``H = A^T A`` in LAPACK's layout (``ab[u + i - j, j] = H[i, j]``), summed
    row by row of ``A`` into the band (compiled): ``H`` is never held as a sparse matrix (at 30
    minutes of flight it has ~50 million entries), and no partial products are formed (measured:
    the scipy products of row chunks were 12 % of a 180 s window's batch)."""
    u = _bandwidth(A)
    ab = np.zeros((u + 1, A.shape[1]), order="F")
    _accumulate_band(A.indptr.astype(np.int64), A.indices.astype(np.int64), A.data.astype(np.float64), u, ab)
    return ab, u


def optimize_sparse(graph: FlightGraph, values: gtsam.Values, max_iterations: int = 50, tolerance: float = 1e-7,
                    problem: SparseProblem | None = None) -> tuple[gtsam.Values, BatchReport]:
    """Levenberg-Marquardt (Marquardt's diagonal scaling) on the whole flight (see the module
    docstring). ``problem``: a :class:`SparseProblem` of ``graph`` to solve in (it keeps the final
    linearization, which :func:`banded_marginals` can reuse); a new one when None."""
    # One BLAS thread: the banded factorizations are small per call, and OpenBLAS's threads spin
    # against each other on a shared machine (measured: 6.8 s instead of 0.02 s for one solve).
    with threadpool_limits(limits=1, user_api="blas"):
        return _optimize_sparse(problem or SparseProblem(graph, values), values, max_iterations, tolerance)


def _optimize_sparse(problem: SparseProblem, values: gtsam.Values, max_iterations: int, tolerance: float) -> tuple[gtsam.Values, BatchReport]:
    start = time.perf_counter()
    report = BatchReport(solver="sparse-lm")
    damping = _LAMBDA_INITIAL
    A, b, error = problem.linearize(values)
    report.initial_error = error
    report.errors.append(error)
    work = None
    for iteration in range(max_iterations):
        g = A.T @ b
        ab, u = _normal_band(A)
        diagonal = np.maximum(ab[u].copy(), 1e-9)
        if work is None or work.shape != ab.shape:
            work = np.empty_like(ab, order="F")
        improved = False
        while damping <= _LAMBDA_MAX:
            # The damped matrix is factored in place in one buffer reused by every attempt: the
            # band is the solver's largest array (0.5 GB at 30 minutes of flight).
            np.copyto(work, ab)
            work[u] += damping * diagonal
            try:
                factor = cholesky_banded(work, lower=False, overwrite_ab=True, check_finite=False)
                step = cho_solve_banded((factor, False), g, check_finite=False)
            except LinAlgError:
                damping *= 10.0
                continue
            candidate = problem.retract(values, step)
            candidate_error = problem.error(candidate)
            if np.isfinite(candidate_error) and candidate_error < error:
                decrease = (error - candidate_error) / max(error, 1e-300)
                values, improved = candidate, True
                damping = max(damping / 10.0, 1e-12)
                break
            damping *= 10.0
        del ab
        report.iterations = iteration + 1
        if not improved:
            report.converged = True
            break
        A, b, error = problem.linearize(values)
        report.errors.append(error)
        if decrease < tolerance:
            report.converged = True
            break
    report.final_error = error
    report.seconds = time.perf_counter() - start
    return values, report


def selected_inverse(factor: np.ndarray) -> np.ndarray:
    """Band of ``H^-1`` from the upper banded Cholesky factor of ``H = U^T U`` (LAPACK layout
    ``factor[u + i - j, j] = U[i, j]``): the Takahashi recursion in blocks of ``u`` columns, from the
    last block back. With blocks that wide ``U`` is block upper bidiagonal (diagonal blocks ``D_I``,
    couplings ``C_I`` to the next block), and ``U S = U^-T`` gives ``S_I,I+1 = -D_I^-1 C_I S_I+1,I+1``
    and ``S_I,I = D_I^-1 (D_I^-T - C_I S_I+1,I)``: a few dense triangular solves per block instead of
    one Python step per column (30x fewer steps at the smoothers' u = 37). Only entries inside the band
    are ever needed. Returns ``band[i - j, j] = S[i, j]`` for ``0 <= i - j <= u``."""
    u = factor.shape[0] - 1
    n = factor.shape[1]
    band = np.zeros((u + 1, n))
    b = max(u, 1)
    starts = list(range(0, n, b))
    rows = np.arange(b)[:, None]
    cols = np.arange(2 * b)[None, :]
    inside = (cols - rows >= 0) & (cols - rows <= u)
    diagonal_offsets = np.clip(u + rows - cols, 0, u)
    following = None  # S of the next block (dense, symmetric)
    for start in reversed(starts):
        size = min(b, n - start)
        width = min(2 * b, n - start)
        columns = start + np.arange(width)
        U = np.where(inside[:size, :width], factor[diagonal_offsets[:size, :width], columns[None, :]], 0.0)
        D, C = U[:, :size], U[:, size:width]
        D_inverse = solve_triangular(D, np.eye(size), lower=False, check_finite=False)
        if following is None:
            S = D_inverse @ D_inverse.T
            coupling = np.zeros((0, size))
        else:
            upper = -D_inverse @ (C @ following)  # S_I,I+1
            S = D_inverse @ D_inverse.T - D_inverse @ (C @ upper.T)
            coupling = upper.T  # S_I+1,I
        S = 0.5 * (S + S.T)
        # band[d, start + j] = S[start + j + d, start + j], from [S_II; S_I+1,I].
        stacked = np.vstack([S, coupling])
        d = np.arange(u + 1)[:, None]
        j = np.arange(size)[None, :]
        valid = j + d < len(stacked)
        band[:, start : start + size] = np.where(valid, stacked[np.minimum(j + d, len(stacked) - 1), j], 0.0)
        following = S
    return band


def whitened_jacobian(graph: FlightGraph, values: gtsam.Values) -> tuple[sp.csr_matrix, _Layout]:
    """The whole flight's whitened Jacobian at ``values`` (columns keyframe by keyframe, the
    layout's ``band_offset``): its Gram matrix is the Fisher information of the graph."""
    problem = SparseProblem(graph, values)
    A, _, _ = problem.linearize(values)
    return A, problem.layout


def banded_cholesky(H: sp.spmatrix) -> np.ndarray:
    """Upper banded Cholesky factor (LAPACK layout) of a banded symmetric positive definite matrix;
    raises LinAlgError when it is not positive definite."""
    upper = sp.triu(H, format="coo")
    u = int((upper.col - upper.row).max()) if upper.nnz else 0
    ab = np.zeros((u + 1, H.shape[0]), order="F")
    ab[u + upper.row - upper.col, upper.col] = upper.data
    return cholesky_banded(ab, lower=False, overwrite_ab=True, check_finite=False)


def banded_marginals(graph: FlightGraph, values: gtsam.Values, problem: SparseProblem | None = None) -> dict[int, np.ndarray]:
    """Marginal covariance of every key at ``values`` (tangent space), from the banded normal
    equations: one LAPACK banded Cholesky and the selected inversion of its band. ``problem``: the
    optimizer's :class:`SparseProblem` (its final linearization at ``values`` is reused). Raises
    LinAlgError when the information matrix is not positive definite."""
    with threadpool_limits(limits=1, user_api="blas"):
        if problem is None:
            A, layout = whitened_jacobian(graph, values)
        else:
            (A, _, _), layout = problem.linearize(values), problem.layout
            problem.release()
        ab, _ = _normal_band(A)
        del A
        factor = cholesky_banded(ab, lower=False, overwrite_ab=True, check_finite=False)
        band = selected_inverse(factor)
    return band_blocks(band, layout)


def band_blocks(band: np.ndarray, layout: _Layout) -> dict[int, np.ndarray]:
    """Every key's covariance block from the selected inverse's band (``band[i - j, j] = S[i, j]``)."""
    out = {}
    by_dimension: dict[int, list[int]] = {}
    for key in layout.band_offset:
        by_dimension.setdefault(layout.dims[key], []).append(key)
    for d, keys in by_dimension.items():  # one fancy index per dimension, not one per key
        r, c = np.meshgrid(np.arange(d), np.arange(d), indexing="ij")
        i, j = np.maximum(r, c), np.minimum(r, c)
        offsets = np.array([layout.band_offset[key] for key in keys])
        blocks = band[(i - j)[None], offsets[:, None, None] + j[None]]
        out.update(zip(keys, blocks))
    return out
