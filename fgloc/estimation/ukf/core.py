"""Generic unscented Kalman filter on a product of SO(3) factors and a vector part (paper Alg. 1).

The state is ``chi = (R_1, ..., R_a, x)`` with ``R_j`` in SO(3) and ``x`` in R^b; its uncertainty is
the paper's left-multiplicative concentrated Gaussian ``chi = chi_bar (+) xi``, ``xi ~ N(0, P)``, with
``R (+) xi_R = R exp(xi_R^)`` (the mean multiplies the perturbation from the left) and
``x (+) xi_x = x + xi_x``; ``(-)`` is ``log(R_bar^T R)^v`` and ``x - x_bar``. Tangent vectors are ordered
``[xi_R1, ..., xi_Ra, xi_x]``.

Propagation draws sigma points on ``diag(P, Q)`` (state with process noise), pushes them through
the (vectorized) process model and takes the propagated central point as the mean (Algorithm 1,
``chi_bar_k|k-1 = chi^s0_k``). Its covariance is the unscented transform's (Julier; van der Merwe
2004): with ``eps_i = chi_i (-) chi_bar`` and their weighted mean ``eps_bar = sum W_m eps_i``,
``P = sum W_c (eps_i - eps_bar)(eps_i - eps_bar)^T`` (the central weight carries ``beta``). Taken
about the central point instead, as Algorithm 1 writes it (``covariance=ALGORITHM1``), ``beta``
never acts and the spread of the sigma points' mean away from the central point (second-order
effects of attitude errors on a gravity-compensated acceleration, say) is dropped: the filter
becomes overconfident. Updates
draw sigma points on ``diag(P, R)`` (state with measurement noise); vector outputs use the weighted
mean, SO(3) outputs the weighted Karcher mean (``argmin sum W_m |y_i (-) y_bar|^2``), and the state
is corrected by ``chi_bar (+) xi`` with ``P = P - P_xy K^T`` (Algorithm 1). Weights are Julier/van der
Merwe with configurable ``alpha, beta, kappa``.

A second sigma scheme (``scheme=SEPARATE``) reproduces UKF-M (Brossard, Barrau, Bonnabel, ICRA 2020):
one sigma set on the state (noise at zero) and one on the noise (state at the mean), each of its own
dimension, weights and ``alpha``, their covariances added; ``regularization`` (UKF-M: 1e-9) is added
to ``P`` before each propagation and update (:meth:`UnscentedParameters.ukfm`).

Three departures from Algorithm 1, off by default (:class:`UnscentedParameters`):
``propagated_mean=SIGMA_MEAN`` replaces the central point by the weighted intrinsic mean of the
propagated sigma points (:func:`sigma_mean`: Karcher mean per SO(3) factor, weighted mean of the
vector part), with the covariance taken about it; ``reset=True`` carries the posterior covariance,
which lives in the tangent space at the prior mean, to the tangent space at the corrected mean,
``P <- J P J^T`` with ``J`` = the SO(3) right Jacobian of the correction (:func:`reset_jacobian`),
as error-state filters do. ``iterations > 1`` (vector outputs) re-linearizes an update about its own
result (iterated posterior linearization, :meth:`UnscentedFilter.update`); Algorithm 1 is one pass.

Robustness: covariances are symmetrized; :func:`robust_cholesky` retries with growing jitter and
finally clips eigenvalues, counting and logging each repair in :class:`Diagnostics`; an update whose
result is not finite is rejected (counted) instead of poisoning the state.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Callable

import numpy as np
from numba import njit

from fgloc.base.errors import EstimationError
from fgloc.base.geometry import so3
from fgloc.base.geometry.so3 import exp_into, log_into

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ProductSpace:
    """``SO(3)^n_rot x R^n_vec``; tangent dimension ``3 n_rot + n_vec``."""

    n_rot: int
    n_vec: int

    @property
    def dim(self) -> int:
        return 3 * self.n_rot + self.n_vec


@dataclass
class State:
    """A point of a :class:`ProductSpace`: ``rotations`` (n_rot, 3, 3) and ``vector`` (n_vec,)."""

    rotations: np.ndarray
    vector: np.ndarray

    def copy(self) -> "State":
        return State(self.rotations.copy(), self.vector.copy())


@dataclass
class SigmaBatch:
    """S points of a :class:`ProductSpace`: ``rotations`` (S, n_rot, 3, 3), ``vector`` (S, n_vec)."""

    rotations: np.ndarray
    vector: np.ndarray

    def __len__(self) -> int:
        return len(self.vector)

    def point(self, i: int) -> State:
        return State(self.rotations[i].copy(), self.vector[i].copy())


def retract(state: State, xi: np.ndarray, space: ProductSpace) -> SigmaBatch:
    """``chi (+) xi`` for (S, dim) tangent vectors: ``R exp(xi_R)`` and ``x + xi_x``."""
    xi = np.ascontiguousarray(np.atleast_2d(np.asarray(xi, dtype=float)))
    rotations, vector = _retract_kernel(np.ascontiguousarray(state.rotations, dtype=float),
                                        np.ascontiguousarray(state.vector, dtype=float), xi)
    return SigmaBatch(rotations, vector)


@njit(cache=True)
def _matmul3_into(A, B, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def _retract_kernel(rotations, vector, xi):
    # Compiled: the filter retracts a few dozen points per step, where numpy's per-call overhead
    # dominated. Points whose rotation part is zero keep the mean's rotations exactly.
    S, n_rot, m = xi.shape[0], rotations.shape[0], vector.shape[0]
    nr = 3 * n_rot
    out_R = np.empty((S, n_rot, 3, 3))
    out_x = np.empty((S, m))
    E = np.empty((3, 3))
    for i in range(S):
        for k in range(m):
            out_x[i, k] = vector[k] + xi[i, nr + k]
        moving = False
        for k in range(nr):
            if xi[i, k] != 0.0:
                moving = True
        for j in range(n_rot):
            if moving:
                exp_into(xi[i, 3 * j], xi[i, 3 * j + 1], xi[i, 3 * j + 2], E)
                _matmul3_into(rotations[j], E, out_R[i, j])
            else:
                out_R[i, j] = rotations[j]
    return out_R, out_x


def local(batch: SigmaBatch, mean: State, space: ProductSpace) -> np.ndarray:
    """``chi_i (-) chi_bar`` for a batch: (S, dim) tangent vectors."""
    S = len(batch)
    rotations = np.ascontiguousarray(np.reshape(batch.rotations, (S, space.n_rot, 3, 3)), dtype=float)
    return _local_kernel(rotations, np.ascontiguousarray(batch.vector, dtype=float),
                         np.ascontiguousarray(np.reshape(mean.rotations, (space.n_rot, 3, 3)), dtype=float),
                         np.ascontiguousarray(mean.vector, dtype=float))


@njit(cache=True)
def _local_kernel(rotations, vector, mean_rotations, mean_vector):
    # Compiled like _retract_kernel. Points whose rotations equal the mean's (most of a sigma set)
    # have a zero rotation part.
    S, n_rot, m = vector.shape[0], mean_rotations.shape[0], mean_vector.shape[0]
    nr = 3 * n_rot
    out = np.zeros((S, nr + m))
    relative = np.empty((3, 3))
    for i in range(S):
        for k in range(m):
            out[i, nr + k] = vector[i, k] - mean_vector[k]
        moved = False
        for j in range(n_rot):
            for a in range(3):
                for b in range(3):
                    if rotations[i, j, a, b] != mean_rotations[j, a, b]:
                        moved = True
        if moved:
            for j in range(n_rot):
                for a in range(3):
                    for b in range(3):
                        relative[a, b] = (mean_rotations[j, 0, a] * rotations[i, j, 0, b] + mean_rotations[j, 1, a] * rotations[i, j, 1, b]
                                          + mean_rotations[j, 2, a] * rotations[i, j, 2, b])
                log_into(relative, out[i, 3 * j : 3 * j + 3])
    return out


def retract_state(state: State, xi: np.ndarray, space: ProductSpace) -> State:
    """``chi (+) xi`` for one tangent vector."""
    return retract(state, xi[None, :], space).point(0)


class PropagatedMean(str, Enum):
    """Mean after propagation: ``CENTRAL`` is the propagated central sigma point (paper, Alg. 1);
    ``SIGMA_MEAN`` the weighted intrinsic mean of all propagated sigma points (:func:`sigma_mean`)."""

    CENTRAL = "central"
    SIGMA_MEAN = "sigma-mean"


class PropagatedCovariance(str, Enum):
    """Centre of the propagated covariance: ``UNSCENTED`` the sigma points' weighted mean in the
    tangent space at the propagated mean (the unscented transform; ``beta`` acts); ``ALGORITHM1`` the
    propagated mean itself, as the paper's Algorithm 1 writes it (kept for the comparison)."""

    UNSCENTED = "unscented"
    ALGORITHM1 = "algorithm-1"


class SigmaScheme(str, Enum):
    """``AUGMENTED``: one sigma set on ``diag(P, noise)`` with the weights of dimension ``n + q``;
    ``SEPARATE``: UKF-M's sets, one on the state with the noise at zero and one on the noise with
    the state at its mean, each with the weights of its own dimension, covariances added."""

    AUGMENTED = "augmented"
    SEPARATE = "separate"


@dataclass(frozen=True)
class UnscentedParameters:
    """Scaled unscented transform parameters (Julier 1997 / van der Merwe 2004): spread ``alpha``,
    prior-knowledge ``beta`` (2 is optimal for Gaussians), secondary scaling ``kappa``; the centre of
    the propagated ``covariance``; the sigma ``scheme``, with ``noise_alpha`` (noise sets of
    ``SEPARATE``; None: ``alpha``), ``update_alpha`` (the update's set; None: ``alpha``) and
    ``regularization`` (times I, added to P before each propagation and update); and the optional
    departures from Algorithm 1 (module docstring): ``propagated_mean``, ``reset`` and
    ``iterations`` (passes per vector update; 1 = Algorithm 1; ``AUGMENTED`` only)."""

    alpha: float = 0.1
    beta: float = 2.0
    kappa: float = 0.0
    propagated_mean: PropagatedMean = PropagatedMean.CENTRAL
    reset: bool = False
    iterations: int = 1
    covariance: PropagatedCovariance = PropagatedCovariance.UNSCENTED
    scheme: SigmaScheme = SigmaScheme.AUGMENTED
    noise_alpha: float | None = None
    update_alpha: float | None = None
    regularization: float = 0.0

    @classmethod
    def ukfm(cls, alpha: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)) -> "UnscentedParameters":
        """UKF-M's filter: ``alpha`` of its state (propagation), noise (propagation) and state (update)
        sets, ``beta = 2``, ``kappa = 0``, separate sets, ``1e-9 I`` regularization."""
        return cls(alpha=alpha[0], beta=2.0, kappa=0.0, scheme=SigmaScheme.SEPARATE, noise_alpha=alpha[1],
                   update_alpha=alpha[2], regularization=1e-9)


def sigma_mean(batch: SigmaBatch, weights: np.ndarray, space: ProductSpace, initial: State | None = None,
               iterations: int = 10, tolerance: float = 1e-12) -> State:
    """Weighted intrinsic mean of a sigma batch on ``SO(3)^a x R^b``: for each rotation factor the
    weighted Karcher mean ``argmin_R sum_i w_i |log(R^T R_i)|^2`` (:func:`so3.karcher_mean`, started
    at ``initial``, default the first point), for the vector part ``sum_i w_i x_i``. The product
    metric separates the factors, so these together minimize ``sum_i w_i |chi_i (-) chi_bar|^2``.
    ``weights`` (S,) must sum to one (negative entries, as UKF weights have, are allowed)."""
    weights = np.asarray(weights, dtype=float)
    start = batch.point(0) if initial is None else initial
    rotations = np.empty((space.n_rot, 3, 3))
    for j in range(space.n_rot):
        R_j = batch.rotations[:, j]
        if np.all(R_j == start.rotations[j][None]):
            rotations[j] = start.rotations[j]  # every point agrees: nothing to average
        else:
            rotations[j] = so3.karcher_mean(R_j, weights, initial=start.rotations[j], iterations=iterations,
                                             tolerance=tolerance)
    return State(rotations, weights @ batch.vector)


def reset_jacobian(xi: np.ndarray, space: ProductSpace) -> np.ndarray:
    """Jacobian ``J`` (dim, dim) of the reset after a correction ``chi_bar' = chi_bar (+) xi``: a
    posterior ``chi_bar (+) (xi + d)``, ``d ~ N(0, P)``, equals ``chi_bar' (+) (J d)`` to first order in
    ``d``, so the covariance about the corrected mean is ``J P J^T``. ``J`` is block diagonal: the SO(3)
    right Jacobian ``J_r(xi_Rj)`` (``exp(xi + d) = exp(xi) exp(J_r(xi) d)``) per rotation factor,
    identity on the vector part (``+`` needs no reset)."""
    xi = np.asarray(xi, dtype=float)
    J = np.eye(space.dim)
    if space.n_rot:
        blocks = so3.right_jacobian(xi[: 3 * space.n_rot].reshape(space.n_rot, 3))
        for j in range(space.n_rot):
            J[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] = blocks[j]
    return J


@dataclass(frozen=True)
class Weights:
    """Sigma-point weights for dimension ``n``: mean ``wm`` and covariance ``wc`` (2n+1,), and the
    spread ``gamma = sqrt(n + lambda)``."""

    wm: np.ndarray
    wc: np.ndarray
    gamma: float


def sigma_weights(n: int, parameters: UnscentedParameters) -> Weights:
    """Merwe scaled weights: ``lambda = alpha^2 (n + kappa) - n``, ``W_m0 = lambda / (n + lambda)``,
    ``W_c0 = W_m0 + 1 - alpha^2 + beta``, ``W_i = 1 / (2 (n + lambda))``."""
    a, b, k = parameters.alpha, parameters.beta, parameters.kappa
    lam = a * a * (n + k) - n
    if n + lam <= 0.0:
        raise ValueError(f"unscented parameters give n + lambda = {n + lam} <= 0")
    wm = np.full(2 * n + 1, 0.5 / (n + lam))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = wm[0] + 1.0 - a * a + b
    return Weights(wm, wc, float(np.sqrt(n + lam)))


@dataclass
class Diagnostics:
    """Counts of numerical repairs and rejected updates during a run (also logged)."""

    jitter_repairs: int = 0
    eigen_clips: int = 0
    nonfinite_rejections: int = 0
    messages: list[str] = field(default_factory=list)

    def note(self, message: str) -> None:
        if len(self.messages) < 50:
            self.messages.append(message)
        log.warning(message)


def symmetrize(P: np.ndarray) -> np.ndarray:
    """``(P + P^T) / 2``."""
    return 0.5 * (P + P.T)


def robust_cholesky(P: np.ndarray, diagnostics: Diagnostics | None = None, where: str = "") -> np.ndarray:
    """Lower Cholesky factor of a (nearly) positive semi-definite matrix that never fails on finite
    input: symmetrize, try plain Cholesky, then add jitter ``10^k * 1e-12 * mean(diag)`` for
    k = 0..6, then clip eigenvalues at ``1e-12 * max eigenvalue``. Repairs are counted and logged;
    non-finite input raises :class:`EstimationError` (nothing sensible can be recovered)."""
    P = np.asarray(P, dtype=float)
    # Fast path: the filter keeps its covariances symmetric; a finite factor proves the input.
    L, ok = _cholesky_kernel(P)
    if ok:
        return L
    P = symmetrize(P)
    if not np.all(np.isfinite(P)):
        raise EstimationError(f"covariance is not finite{' in ' + where if where else ''}")
    try:
        return np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        pass
    n = len(P)
    scale = max(float(np.mean(np.abs(np.diag(P)))), 1e-300)
    for k in range(7):
        jitter = scale * 1e-12 * 10.0**k
        try:
            L = np.linalg.cholesky(P + jitter * np.eye(n))
        except np.linalg.LinAlgError:
            continue
        if diagnostics is not None:
            diagnostics.jitter_repairs += 1
            diagnostics.note(f"cholesky repaired with jitter {jitter:.3g}{' in ' + where if where else ''}")
        return L
    w, V = np.linalg.eigh(P)
    floor = max(float(w.max()), scale) * 1e-12
    clipped = np.clip(w, floor, None)
    if diagnostics is not None:
        diagnostics.eigen_clips += 1
        diagnostics.note(f"cholesky: clipped {int(np.sum(w < floor))} eigenvalue(s) (min {w.min():.3g}){' in ' + where if where else ''}")
    repaired = symmetrize((V * clipped) @ V.T)
    try:
        return np.linalg.cholesky(repaired)
    except np.linalg.LinAlgError:
        return V * np.sqrt(clipped)  # a valid square root (not triangular) of the clipped matrix


class OutputSpace(str, Enum):
    """Type of a measurement: vectors average linearly, SO(3) outputs by the Karcher mean."""

    VECTOR = "vector"
    SO3 = "so3"


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one update: ``accepted`` (False when gated or not finite), normalized innovation
    squared ``nis``, innovation (m,) and its covariance (m, m), and ``gated``."""

    accepted: bool
    nis: float
    innovation: np.ndarray
    innovation_covariance: np.ndarray
    gated: bool = False
    block_nis: tuple[float, ...] = ()
    block_gated: tuple[bool, ...] = ()


ProcessModel = Callable[[SigmaBatch, np.ndarray], SigmaBatch]
MeasurementModel = Callable[[SigmaBatch, np.ndarray], np.ndarray]


def _block_factor(P: np.ndarray, N: np.ndarray, diagnostics: Diagnostics | None, where: str) -> np.ndarray:
    """Cholesky factor of ``diag(P, N)`` (blockwise: the blocks are independent). ``N`` may be given
    as a 1-D array of variances (a diagonal covariance)."""
    n = len(P)
    q = len(N)
    if N.ndim == 1:
        L, ok = _block_factor_kernel(np.asarray(P, dtype=float), np.asarray(N, dtype=float))
        if ok:
            return L
    L = np.zeros((n + q, n + q))
    L[:n, :n] = robust_cholesky(P, diagnostics, where + " state")
    if q:
        if N.ndim == 1:
            L[range(n, n + q), range(n, n + q)] = np.sqrt(np.maximum(N, 0.0))
        else:
            L[n:, n:] = robust_cholesky(N, diagnostics, where + " noise")
    return L


def _block_nis(Pyy: np.ndarray, innovation: np.ndarray, blocks: list[np.ndarray]) -> np.ndarray:
    """Marginal NIS ``nu_b^T Pyy_bb^-1 nu_b`` of each block (inf when a block's covariance is singular)."""
    flat = np.concatenate(blocks).astype(np.int64) if blocks else np.zeros(0, np.int64)
    starts = np.zeros(len(blocks) + 1, np.int64)
    starts[1:] = np.cumsum([len(index) for index in blocks])
    return _block_nis_kernel(np.ascontiguousarray(Pyy, dtype=float), np.ascontiguousarray(innovation, dtype=float), flat, starts)


@njit(cache=True)
def _block_nis_kernel(Pyy, innovation, flat, starts):
    # Per block, Gaussian elimination with partial pivoting (LAPACK's gesv in miniature; an exact
    # zero pivot is a singular block, as there).
    B = starts.shape[0] - 1
    values = np.full(B, np.inf)
    for blk in range(B):
        a, k = starts[blk], starts[blk + 1] - starts[blk]
        A = np.empty((k, k))
        x = np.empty(k)
        for i in range(k):
            x[i] = innovation[flat[a + i]]
            for j in range(k):
                A[i, j] = Pyy[flat[a + i], flat[a + j]]
        nu = x.copy()
        singular = False
        for c in range(k):
            pivot = c
            for r in range(c + 1, k):
                if abs(A[r, c]) > abs(A[pivot, c]):
                    pivot = r
            if A[pivot, c] == 0.0:
                singular = True
                break
            if pivot != c:
                for j in range(k):
                    A[c, j], A[pivot, j] = A[pivot, j], A[c, j]
                x[c], x[pivot] = x[pivot], x[c]
            for r in range(c + 1, k):
                f = A[r, c] / A[c, c]
                for j in range(c, k):
                    A[r, j] -= f * A[c, j]
                x[r] -= f * x[c]
        if singular:
            continue
        for c in range(k - 1, -1, -1):
            acc = x[c]
            for j in range(c + 1, k):
                acc -= A[c, j] * x[j]
            x[c] = acc / A[c, c]
        value = 0.0
        for i in range(k):
            value += nu[i] * x[i]
        values[blk] = value
    return values


@njit(cache=True)
def _cholesky_kernel(P):
    """Lower Cholesky factor of an exactly symmetric positive-definite ``P`` and True, or False
    (not symmetric, not positive definite or not finite: the caller repairs). Compiled: LAPACK's
    call overhead exceeded the work on the filter's 19 x 19 covariances."""
    n = P.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i):
            if P[i, j] != P[j, i]:
                return L, False
    for j in range(n):
        d = P[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0 or not np.isfinite(d):
            return L, False
        d = np.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, n):
            acc = P[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / d
            if not np.isfinite(L[i, j]):
                return L, False
    return L, True


@njit(cache=True)
def _block_factor_kernel(P, variances):
    """``diag(chol(P), sqrt(max(variances, 0)))`` and whether ``P``'s factor succeeded."""
    n, q = P.shape[0], variances.shape[0]
    L = np.zeros((n + q, n + q))
    factor, ok = _cholesky_kernel(P)
    if not ok:
        return L, False
    L[:n, :n] = factor
    for k in range(q):
        L[n + k, n + k] = np.sqrt(max(variances[k], 0.0))
    return L, True


@njit(cache=True)
def _all_finite(a):
    for value in a.ravel():
        if not np.isfinite(value):
            return False
    return True


@njit(cache=True)
def _gain_kernel(Pyy, Pxy, innovation, P):
    """Through a Cholesky factor of ``Pyy``: the NIS, the gain ``K = Pxy Pyy^-1``, the correction
    ``xi = K nu`` and ``P - K Pxy^T`` symmetrized; False when ``Pyy`` is not positive definite
    (the caller takes the robust path)."""
    n, m = Pxy.shape
    L, ok = _cholesky_kernel(Pyy)
    K = np.zeros((n, m))
    xi = np.zeros(n)
    P_new = np.zeros((n, n))
    if not ok:
        return ok, 0.0, K, xi, P_new
    # Solve Pyy [X | z] = [Pxy^T | nu]: forward then backward substitution, column by column.
    rhs = np.empty((m, n + 1))
    for i in range(m):
        for j in range(n):
            rhs[i, j] = Pxy[j, i]
        rhs[i, n] = innovation[i]
    for c in range(n + 1):
        for i in range(m):
            acc = rhs[i, c]
            for k in range(i):
                acc -= L[i, k] * rhs[k, c]
            rhs[i, c] = acc / L[i, i]
        for i in range(m - 1, -1, -1):
            acc = rhs[i, c]
            for k in range(i + 1, m):
                acc -= L[k, i] * rhs[k, c]
            rhs[i, c] = acc / L[i, i]
    nis = 0.0
    for i in range(m):
        nis += innovation[i] * rhs[i, n]
    for j in range(n):
        for i in range(m):
            K[j, i] = rhs[i, j]
        acc = 0.0
        for i in range(m):
            acc += K[j, i] * innovation[i]
        xi[j] = acc
    for a in range(n):
        for b in range(n):
            acc = 0.0
            for i in range(m):
                acc += K[a, i] * Pxy[b, i]
            P_new[a, b] = P[a, b] - acc
    for a in range(n):
        for b in range(a + 1, n):
            value = 0.5 * (P_new[a, b] + P_new[b, a])
            P_new[a, b] = value
            P_new[b, a] = value
    return ok, nis, K, xi, P_new


@njit(cache=True)
def _vector_moments(Y, wm, wc, delta, n):
    """Unscented moments of vector outputs ``Y`` (S, m) of sigma increments ``delta`` (S, N):
    mean ``wm Y``, deviations, ``Pyy`` (symmetrized) and ``Pxy`` over the state part (first ``n``
    columns). Compiled for the per-call overhead, as the other kernels."""
    S, m = Y.shape
    y_bar = np.zeros(m)
    for i in range(S):
        for k in range(m):
            y_bar[k] += wm[i] * Y[i, k]
    eps = np.empty((S, m))
    for i in range(S):
        for k in range(m):
            eps[i, k] = Y[i, k] - y_bar[k]
    Pyy = np.zeros((m, m))
    for i in range(S):
        for a in range(m):
            wa = wc[i] * eps[i, a]
            for b in range(a, m):
                Pyy[a, b] += wa * eps[i, b]
    for a in range(m):
        for b in range(a + 1, m):
            Pyy[b, a] = Pyy[a, b]
    Pxy = np.zeros((n, m))
    for i in range(1, S):
        for a in range(n):
            wa = wc[i] * delta[i, a]
            for b in range(m):
                Pxy[a, b] += wa * eps[i, b]
    return y_bar, eps, Pyy, Pxy


@njit(cache=True)
def _covariance_kernel(eps, wm, wc, centred):
    """``sum W_c (eps_i - eps_bar)(eps_i - eps_bar)^T`` (``eps_bar = sum W_m eps_i`` when
    ``centred``, else zero), exactly symmetric."""
    S, d = eps.shape
    centre = np.zeros(d)
    if centred:
        for i in range(S):
            for k in range(d):
                centre[k] += wm[i] * eps[i, k]
    out = np.zeros((d, d))
    e = np.empty(d)
    for i in range(S):
        for k in range(d):
            e[k] = eps[i, k] - centre[k]
        for a in range(d):
            wa = wc[i] * e[a]
            if wa != 0.0:
                for b in range(a, d):
                    out[a, b] += wa * e[b]
    for a in range(d):
        for b in range(a + 1, d):
            out[b, a] = out[a, b]
    return out


def _finite(*arrays: np.ndarray) -> bool:
    return all(_all_finite(np.ascontiguousarray(a, dtype=float)) for a in arrays)


def _weighted_covariance(eps: np.ndarray, w: Weights, parameters: UnscentedParameters) -> np.ndarray:
    """``sum W_c (eps_i - eps_bar)(eps_i - eps_bar)^T`` of (S, d) deviations, ``eps_bar = sum W_m eps_i``
    (:attr:`PropagatedCovariance.UNSCENTED`), or about zero (``ALGORITHM1``)."""
    return _covariance_kernel(np.ascontiguousarray(eps, dtype=float), w.wm, w.wc,
                              parameters.covariance is PropagatedCovariance.UNSCENTED)


def _output_deviations(Y: np.ndarray, w: Weights, kind: "OutputSpace") -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean of measurement sigma outputs (Karcher mean for SO(3)) and the deviations from it."""
    if kind is OutputSpace.SO3:
        y_bar = so3.karcher_mean(Y, w.wm, initial=Y[0])
        return y_bar, so3.log(np.swapaxes(y_bar, -1, -2)[None] @ Y)
    y_bar = w.wm @ Y
    return y_bar, Y - y_bar


@njit(cache=True)
def _sigma_kernel(rotations, vector, L, gamma, n):
    """Sigma points ``mean (+) delta_i`` with ``delta = [0; gamma L^T; -gamma L^T]`` over the state
    part (the first ``n`` columns; the rest is noise), compiled: numpy's per-call overhead on these
    few dozen points was most of the filter's time. Only rows whose rotation part is non-zero pay
    for exp, and ``exp(-phi) = exp(phi)^T``."""
    N = L.shape[0]
    n_rot, m = rotations.shape[0], vector.shape[0]
    nr = 3 * n_rot
    S = 2 * N + 1
    delta = np.empty((S, N))
    for j in range(N):
        delta[0, j] = 0.0
    for i in range(N):
        for j in range(N):
            value = gamma * L[j, i]
            delta[1 + i, j] = value
            delta[N + 1 + i, j] = -value
    out_R = np.empty((S, n_rot, 3, 3))
    out_x = np.empty((S, m))
    for k in range(m):
        out_x[0, k] = vector[k]
    for j in range(n_rot):
        out_R[0, j] = rotations[j]
    E = np.empty((3, 3))
    Et = np.empty((3, 3))
    for i in range(N):
        for k in range(m):
            out_x[1 + i, k] = vector[k] + delta[1 + i, nr + k]
            out_x[N + 1 + i, k] = vector[k] + delta[N + 1 + i, nr + k]
        moving = False
        for k in range(nr):
            if delta[1 + i, k] != 0.0:
                moving = True
        for j in range(n_rot):
            if moving:
                exp_into(delta[1 + i, 3 * j], delta[1 + i, 3 * j + 1], delta[1 + i, 3 * j + 2], E)
                for a in range(3):
                    for b in range(3):
                        Et[a, b] = E[b, a]
                _matmul3_into(rotations[j], E, out_R[1 + i, j])
                _matmul3_into(rotations[j], Et, out_R[N + 1 + i, j])
            else:
                out_R[1 + i, j] = rotations[j]
                out_R[N + 1 + i, j] = rotations[j]
    return out_R, out_x, delta


class UnscentedFilter:
    """Algorithm 1 of the paper on a :class:`ProductSpace` (see the module docstring)."""

    def __init__(self, space: ProductSpace, parameters: UnscentedParameters = UnscentedParameters(),
                 diagnostics: Diagnostics | None = None):
        if parameters.scheme is SigmaScheme.SEPARATE and parameters.iterations > 1:
            raise ValueError("iterated updates (iterations > 1) are defined for the augmented sigma scheme only")
        self.space = space
        self.parameters = parameters
        self.diagnostics = diagnostics if diagnostics is not None else Diagnostics()
        self._weights: dict[tuple[int, float | None], Weights] = {}

    def weights(self, n: int, alpha: float | None = None) -> Weights:
        """Cached :func:`sigma_weights` for dimension ``n`` (and a set's own ``alpha``)."""
        key = (n, alpha)
        if key not in self._weights:
            parameters = self.parameters if alpha is None else replace(self.parameters, alpha=alpha)
            self._weights[key] = sigma_weights(n, parameters)
        return self._weights[key]

    def _regularized(self, P: np.ndarray) -> np.ndarray:
        r = self.parameters.regularization
        return P + r * np.eye(len(P)) if r else P

    def _sigma(self, mean: State, P: np.ndarray, noise_cov: np.ndarray, where: str, alpha: float | None = None):
        """Weights, increments ``[0; gamma L^T; -gamma L^T]`` on ``diag(P, noise)``, the sigma states
        ``mean (+) increment`` and the noise parts."""
        n, q = len(P), len(noise_cov)
        N = n + q
        w = self.weights(N, alpha)
        L = _block_factor(P, noise_cov, self.diagnostics, where)
        rotations, vector, delta = _sigma_kernel(np.ascontiguousarray(mean.rotations, dtype=float),
                                                 np.ascontiguousarray(mean.vector, dtype=float), L, w.gamma, n)
        points = SigmaBatch(rotations, vector)
        return w, delta, points, delta[:, n:]

    def _state_sigma(self, mean: State, P: np.ndarray, q: int, where: str, alpha: float | None):
        """:attr:`SigmaScheme.SEPARATE`'s state set: :meth:`_sigma` on ``P`` alone, noise at zero (q wide)."""
        w, delta, points, _ = self._sigma(mean, P, np.zeros(0), where, alpha)
        return w, delta, points, np.zeros((len(delta), q))

    def _noise_sigma(self, mean: State, noise_cov: np.ndarray, where: str) -> tuple[Weights, SigmaBatch, np.ndarray]:
        """:attr:`SigmaScheme.SEPARATE`'s noise set: the state at ``mean``, the noise ``[0; +-gamma L^T]``."""
        q = len(noise_cov)
        w = self.weights(q, self.parameters.noise_alpha)
        noise_cov = np.asarray(noise_cov, dtype=float)
        if noise_cov.ndim == 1:
            L = np.diag(np.sqrt(np.maximum(noise_cov, 0.0)))
        else:
            L = robust_cholesky(noise_cov, self.diagnostics, where + " noise")
        noise = np.zeros((2 * q + 1, q))
        noise[1 : q + 1] = w.gamma * L.T
        noise[q + 1 :] = -noise[1 : q + 1]
        points = SigmaBatch(np.broadcast_to(mean.rotations, (2 * q + 1,) + mean.rotations.shape).copy(),
                            np.broadcast_to(mean.vector, (2 * q + 1, len(mean.vector))).copy())
        return w, points, noise

    def propagate(self, mean: State, P: np.ndarray, f: ProcessModel, Q: np.ndarray) -> tuple[State, np.ndarray]:
        """Propagation: sigma points through ``f(points, noise)``; the mean is the propagated central
        point (or, with ``propagated_mean=SIGMA_MEAN``, the weighted intrinsic mean of the propagated
        points), the covariance the unscented transform's about it (module docstring). ``Q`` is a
        covariance matrix or a 1-D array of variances (diagonal)."""
        parameters = self.parameters
        P = self._regularized(P)
        separate = parameters.scheme is SigmaScheme.SEPARATE
        if separate:
            w, _, points, noise = self._state_sigma(mean, P, len(Q), "propagation", parameters.alpha)
        else:
            w, _, points, noise = self._sigma(mean, P, Q, "propagation")
        moved = f(points, noise)
        if parameters.propagated_mean is PropagatedMean.SIGMA_MEAN:
            new_mean = sigma_mean(moved, w.wm, self.space, initial=moved.point(0))
        else:
            new_mean = moved.point(0)
        P_new = _weighted_covariance(local(moved, new_mean, self.space), w, parameters)
        if separate and len(Q):
            wq, points_q, noise_q = self._noise_sigma(mean, Q, "propagation")
            P_new = P_new + _weighted_covariance(local(f(points_q, noise_q), new_mean, self.space), wq, parameters)
        if not _finite(P_new, new_mean.vector, new_mean.rotations):
            raise EstimationError("propagation produced non-finite values")
        return new_mean, P_new

    def update(self, mean: State, P: np.ndarray, h: MeasurementModel, y: np.ndarray, R: np.ndarray,
               kind: OutputSpace = OutputSpace.VECTOR, gate: float | None = None,
               blocks: list[np.ndarray] | None = None, block_gates: list[float | None] | None = None,
               ) -> tuple[State, np.ndarray, UpdateResult]:
        """Update with measurement ``y`` (vector, or a 3x3 rotation for SO(3) outputs) of noise
        covariance ``R``: sigma points on ``diag(P, R)`` through ``h(points, noise)`` (or, with
        ``scheme=SEPARATE``, a set on ``P`` with the noise at zero, whose outputs give the mean and
        the cross covariance, plus a set on ``R`` at the mean, whose output covariance is added and,
        for vectors, whose mean shift ``y_bar_R - h(mean, 0)`` too: for additive noise that set adds
        exactly ``R``, as UKF-M does).

        With ``parameters.iterations = k > 1`` (vector outputs only) the update is repeated k - 1 times
        as an iterated posterior linearization: sigma points are redrawn about the current
        posterior ``(chi_j, P_j)``, ``h`` is statistically linearized there (``H = P_xy^T P_j^-1``,
        residual covariance ``Omega = P_yy - H P_j H^T``, noise included), and the PRIOR, expressed
        in the tangent space at ``chi_j`` (mean ``chi_bar (-) chi_j``, covariance transported by
        ``J_r^-1``), is updated with that linear model. The first pass is exactly Algorithm 1's
        update; for a linear ``h`` the iterations change nothing; for a strongly nonlinear one
        (a heading tens of degrees off) the gain is taken where the posterior is instead of at the
        prior mean. Gating and the reported NIS are those of the first pass.

        Gating: with ``gate``, an update whose normalized innovation squared exceeds it is skipped
        (``gated``). A stacked vector measurement may be split into ``blocks`` (index arrays into
        ``y``) with their own ``block_gates``: blocks whose marginal NIS exceeds their gate are
        dropped and the update uses the others (the sigma outputs are reused: marginalizing the
        unscented transform over dropped outputs is exact)."""
        n = len(P)
        prior_P = P
        P = self._regularized(P)
        separate = self.parameters.scheme is SigmaScheme.SEPARATE
        if separate:
            w, delta, points, noise = self._state_sigma(mean, P, len(R), "update", self.parameters.update_alpha)
        else:
            w, delta, points, noise = self._sigma(mean, P, R, "update", self.parameters.update_alpha)
        if kind is OutputSpace.VECTOR:
            y_bar, eps_y, Pyy, Pxy = _vector_moments(np.ascontiguousarray(h(points, noise), dtype=float), w.wm, w.wc, delta, n)
        else:
            y_bar, eps_y = _output_deviations(h(points, noise), w, kind)
            Pyy = symmetrize((eps_y.T * w.wc) @ eps_y)
            Pxy = (delta[1:, :n].T * w.wc[1:]) @ eps_y[1:]
        if separate and len(R):
            wr, points_r, noise_r = self._noise_sigma(mean, R, "update")
            Y_r = h(points_r, noise_r)
            y_bar_r, eps_r = _output_deviations(Y_r, wr, kind)
            Pyy = Pyy + symmetrize((eps_r.T * wr.wc) @ eps_r)
            if kind is OutputSpace.VECTOR:
                y_bar = y_bar + (y_bar_r - Y_r[0])
        if kind is OutputSpace.SO3:
            innovation = so3.log(y_bar.T @ np.asarray(y))
        else:
            innovation = np.asarray(y, dtype=float) - y_bar
        block_nis: list[float] = []
        block_gated: list[bool] = []
        keep = np.ones(len(innovation), bool)
        if blocks is not None:
            keep[:] = False
            values = _block_nis(Pyy, innovation, blocks)
            for b, index in enumerate(blocks):
                value = float(values[b])
                threshold = None if block_gates is None else block_gates[b]
                rejected = threshold is not None and not value <= threshold
                block_nis.append(value)
                block_gated.append(rejected)
                keep[index] = not rejected
            if not keep.any():
                return mean, prior_P, UpdateResult(False, np.inf, innovation, Pyy, True, tuple(block_nis), tuple(block_gated))
            if not keep.all():
                Pxy, innovation, Pyy = Pxy[:, keep], innovation[keep], Pyy[np.ix_(keep, keep)]
        # One factor of Pyy gives the NIS, the gain and the posterior; a robust factor only if
        # Pyy is not SPD.
        Pxy, innovation = np.ascontiguousarray(Pxy), np.ascontiguousarray(innovation, dtype=float)
        ok, nis, K, xi, P_new = _gain_kernel(np.ascontiguousarray(Pyy), Pxy, innovation, np.ascontiguousarray(P))
        if not ok:
            rhs = np.concatenate([Pxy.T, innovation[:, None]], axis=1)
            try:
                np.linalg.cholesky(Pyy)
                solved = np.linalg.solve(Pyy, rhs)
            except np.linalg.LinAlgError:
                L = robust_cholesky(Pyy, self.diagnostics, "innovation covariance")
                Pyy = L @ L.T
                solved = np.linalg.solve(Pyy, rhs)
            nis = float(innovation @ solved[:, -1])
            K = solved[:, :-1].T
            xi = K @ innovation
            P_new = symmetrize(P - K @ Pxy.T)
        if gate is not None and nis > gate:
            return mean, prior_P, UpdateResult(False, nis, innovation, Pyy, True, tuple(block_nis), tuple(block_gated))
        base = mean  # the posterior is base (+) (xi + d), d ~ N(0, P_new)
        if self.parameters.iterations > 1 and kind is OutputSpace.VECTOR:
            base, xi, P_new = self._iterate(mean, P, h, np.asarray(y, dtype=float)[keep], R, keep, xi, P_new)
        if self.parameters.reset and self.space.n_rot:
            J = reset_jacobian(xi, self.space)
            P_new = symmetrize(J @ P_new @ J.T)
        new_mean = retract_state(base, xi, self.space)
        if not _finite(P_new, new_mean.vector, new_mean.rotations):
            self.diagnostics.nonfinite_rejections += 1
            self.diagnostics.note("update rejected: non-finite result")
            return mean, prior_P, UpdateResult(False, nis, innovation, Pyy, False, tuple(block_nis), tuple(block_gated))
        return new_mean, P_new, UpdateResult(True, nis, innovation, Pyy, False, tuple(block_nis), tuple(block_gated))

    def _iterate(self, prior: State, P: np.ndarray, h: MeasurementModel, y: np.ndarray, R: np.ndarray,
                 keep: np.ndarray, xi: np.ndarray, P_post: np.ndarray) -> tuple[State, np.ndarray, np.ndarray]:
        """The re-linearization passes of :meth:`update` (see there) after a first pass that gave the
        posterior ``prior (+) (xi + d)``, ``d ~ N(0, P_post)``. Returns ``(base, xi, P)`` of the same
        form after the last pass: ``base`` is the last linearization point, the posterior mean is
        ``base (+) xi`` and ``P`` lives in the tangent space at ``base``, as a single pass leaves it
        (the optional reset then moves it to the posterior mean)."""
        n = len(P)
        space = self.space
        base = prior
        for _ in range(self.parameters.iterations - 1):
            chi = retract_state(base, xi, space)
            J = reset_jacobian(xi, space)
            Sigma = symmetrize(J @ P_post @ J.T)  # the current posterior, about chi
            w, delta, points, noise = self._sigma(chi, Sigma, R, "iterated update", self.parameters.update_alpha)
            Y = h(points, noise)[:, keep]
            y_bar = w.wm @ Y
            eps_y = Y - y_bar
            Pyy = symmetrize((eps_y.T * w.wc) @ eps_y)
            Pxy = (delta[1:, :n].T * w.wc[1:]) @ eps_y[1:]
            L = robust_cholesky(Sigma, self.diagnostics, "iterated update")
            H = np.linalg.solve(L.T, np.linalg.solve(L, Pxy)).T  # statistical linearization Pxy^T Sigma^-1
            Omega = symmetrize(Pyy - H @ Pxy)  # what the linear model leaves unexplained (noise included)
            # The prior in chi's tangent space: prior exp(e) = chi exp(mu) exp(e) ~ chi exp(mu + J_r(mu)^-1 e).
            mu = local(SigmaBatch(prior.rotations[None], prior.vector[None]), chi, space)[0]
            A = np.linalg.inv(reset_jacobian(mu, space))
            P_mu = symmetrize(A @ P @ A.T)
            S = symmetrize(H @ P_mu @ H.T + Omega)
            try:
                K = np.linalg.solve(S, H @ P_mu).T
            except np.linalg.LinAlgError:
                break
            d = mu + K @ (y - y_bar - H @ mu)
            P_chi = symmetrize(P_mu - K @ S @ K.T)
            if not _finite(d, P_chi):
                break
            step = float(np.max(np.abs(d)))
            base, xi, P_post = chi, d, P_chi
            if step < 1e-10:
                break
        return base, xi, P_post
