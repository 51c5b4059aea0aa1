"""Sliding-window fixed-lag solver: the fixed-lag smoother's factors, without ISAM2.

Why: gtsam's IncrementalFixedLagSmoother spends its time in Python CustomFactor callbacks (each
called with a copy of the window's Values), in ISAM2's Bayes-tree bookkeeping and in marginal
recovery (profiled in CHANGELOG.md, 2026-12-18). The window of a fixed-lag smoother is a chain of
keyframes plus a handful of static parameters, so its normal equations are block tridiagonal with
a dense border; this module keeps them as such arrays.

What it does, step for step as ISAM2 inside the IncrementalFixedLagSmoother (so that the two agree;
tests/test_sliding_window.py checks it):

* the estimate is a linearization point ``theta`` plus a tangent ``delta``; every
  ``relinearize_skip``-th solve, the variables whose ``|delta|`` exceeds ``relinearize_threshold``
  are moved to ``theta + delta`` and the factors that touch them are linearized again;
* a new keyframe is predicted from the previous one (IMU preintegration) and its factors (those
  :meth:`FlightGraph.keyframe_factors` would give: gtsam's built-in ones linearized in C++, the
  vision, rope and UAV position-error factors by the compiled ``accumulate_keyframe`` beside each
  factor's vectorized form, or that form itself) are linearized once into a dense block over
  (previous keyframe, this keyframe, parameters);
* the window is solved exactly by eliminating it in time order (keyframe by keyframe, onto the
  next keyframe and the static parameters: rope length, lever arm, time offset, marker centres):
  a new keyframe costs one elimination step, not a factorization of the window;
* keyframes older than ``lag`` behind the newest are marginalized by a Schur complement into a
  dense Gaussian prior on the next keyframe's states and the parameters, at the linearization point;
  the prior's variables are not relinearized any more (ISAM2 marks the keys of its marginal
  factors fixed), so the prior stays consistent with its Jacobian (first-estimate Jacobians).

Marginal covariances come from the same elimination: the newest keyframe's and the parameters'
from the last step, any older keyframe's through the composed conditionals (see ``solve``).
Needs one parameter variable for the flight (``fixed_lag_parameter_segment`` inf, the default).
"""

from __future__ import annotations

import gc
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np
from numba import njit
from scipy.linalg import LinAlgError
from threadpoolctl import threadpool_limits

from factors.gauss_markov import gauss_markov_parameters
from fgloc.base.errors import EstimationError
from fgloc.estimation.measurements.registry import smoother_measurements
from fgloc.estimation.smoothing.fixed_lag import predict_keyframe, value_of
from fgloc.estimation.smoothing.graph import FlightGraph, Keys
from fgloc.estimation.smoothing.initialization import InitialStates
from fgloc.estimation.smoothing.options import SmootherResult
from fgloc.estimation.smoothing.output import TrajectoryRows
from fgloc.estimation.measurements.arrays import NormalColumns
from fgloc.estimation.smoothing.vectorized import StateArrays, accumulate_gauss_markov

STATE = 18  # tangent of one keyframe: pose (rotation, translation) 6, velocity 3, bias (acc, gyro) 6, UAV position error 3
_POSE, _VELOCITY, _BIAS, _GNSS = slice(0, 6), slice(6, 9), slice(9, 15), slice(15, 18)
_STARTS, _DIMS = (0, 6, 9, 15), (6, 3, 6, 3)  # of a keyframe's pose, velocity, bias and UAV position error
_DAMPING = 1e-9  # Marquardt damping (relative to the diagonal) tried when the window is not positive definite
_CHUNK = 64  # keyframes per chunk of the measurements' arrays (built as keyframes enter, dropped as they leave)
_RING = 64  # first capacity of the conditionals' ring arrays (doubled when the window outgrows it)


class _OffsetKeys:
    """The graph's keys with keyframe indices shifted by ``offset``: a one-keyframe view's index 0
    is the flight's keyframe ``offset``."""

    def __init__(self, keys: Keys, offset: int):
        self._keys, self._offset = keys, offset
        self.marker_ids = keys.marker_ids
        self.radius_scale = keys.radius_scale  # a field, not a key maker (the window has no scales)

    def __getattr__(self, name):
        method = getattr(self._keys, name)
        return lambda k, *rest: method(k + self._offset, *rest)


class _KeyframeView:
    """A one-keyframe view of a :class:`FlightGraph` for the vectorized measurement forms (they
    evaluate every row of their graph; here the rows of one keyframe)."""

    def __init__(self, graph: FlightGraph, k: int):
        self._graph = graph
        self.keyframes = [replace(graph.keyframes[k], index=0)]
        self.keys = _OffsetKeys(graph.keys, k)
        self._k = k

    def vision_keys(self, k: int, marker_id: int):
        return self._graph.vision_keys(k + self._k, marker_id)

    def __getattr__(self, name):
        return getattr(self._graph, name)


@dataclass(eq=False)
class _Slot:
    """One keyframe in the window: its linearization point, the factors whose newest keyframe it is
    (gtsam built-ins and vectorized forms) and their linearized blocks over (previous keyframe,
    this keyframe, parameters), split as gtsam's marginalization splits them: the factors that
    touch the previous keyframe are folded into the prior with it, the others stay nonlinear until
    their own keyframe leaves."""

    k: int
    t: float
    keys: tuple[int, int, int, int]  # pose, velocity, bias, UAV position error
    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    gnss: np.ndarray
    builtin: gtsam.NonlinearFactorGraph
    vectorized: list
    gauss_markov: tuple[float, float] | None  # (phi, sigma) of the UAV error's factor from the previous keyframe
    columns: dict[int, int] = field(default_factory=dict)  # key -> column in the block
    dims: dict[int, int] = field(default_factory=dict)  # key -> its tangent's dimension
    E: np.ndarray | None = None  # message into it: information on (this keyframe, parameters) from the older ones
    e: np.ndarray | None = None
    F: np.ndarray | None = None  # E plus its own factors
    f: np.ndarray | None = None
    link_H: np.ndarray | None = None  # factors tying it to the previous keyframe (IMU, UAV error); None once folded
    link_g: np.ndarray | None = None
    local_H: np.ndarray | None = None  # factors on this keyframe and the parameters only (vision, rope, AHRS, priors)
    local_g: np.ndarray | None = None
    bias: np.ndarray | None = None  # the linearization point's IMU bias (accelerometer, gyroscope)
    row: int = -1  # its conditional's row in the window's arrays (SlidingWindow._a, _K, _Ainv)
    builtin_parts: list = field(default_factory=list)  # (factor, its block's np.ix_, its columns, touches the previous keyframe)


@njit(cache=True)
def _accumulate(H, g, J, residual, cols):
    """``H[c, c] += J_r^T J_r`` and ``g[c] -= J_r^T r_r`` for each row ``r`` of a vectorized block
    (``J`` (rows, d, width), ``cols`` (rows, width) distinct columns per row): one compiled pass
    instead of a fancy-indexed update per factor."""
    rows, d, width = J.shape
    for r in range(rows):
        for a in range(width):
            ca = cols[r, a]
            acc = 0.0
            for k in range(d):
                acc += J[r, k, a] * residual[r, k]
            g[ca] -= acc
            for b in range(width):
                acc = 0.0
                for k in range(d):
                    acc += J[r, k, a] * J[r, k, b]
                H[ca, cols[r, b]] += acc


@njit(cache=True)
def _cholesky_upper(A, U):
    """``A = U^T U`` (upper U, as LAPACK's dpotrf with lower=False); False if A is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= U[k, j] * U[k, j]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        U[j, j] = d
        for i in range(j + 1, n):
            acc = A[j, i]
            for k in range(j):
                acc -= U[k, j] * U[k, i]
            U[j, i] = acc / d
        for i in range(j):
            U[j, i] = 0.0
    return True


@njit(cache=True)
def _damped_cholesky(A, damping, U):
    """``U`` of ``A`` with Marquardt's damping (relative to the diagonal) added in place: the one
    factorization of the elimination step and the head solve (False when not positive definite)."""
    if damping > 0.0:
        for i in range(A.shape[0]):
            A[i, i] += damping * max(A[i, i], 1e-12)
    return _cholesky_upper(A, U)


@njit(cache=True)
def _cholesky_inverse(U):
    """``A^{-1}`` from ``U`` (:func:`_cholesky_solve` on the identity)."""
    n = U.shape[0]
    inverse = np.zeros((n, n))
    for i in range(n):
        inverse[i, i] = 1.0
    _cholesky_solve(U, inverse)
    return inverse


@njit(cache=True)
def _cholesky_solve(U, B):
    """``A^{-1} B`` from ``A = U^T U`` (B (n, c), solved in place; all columns at once, row by row,
    so that the inner loops run along B's rows)."""
    n, c = B.shape
    for i in range(n):  # U^T y = b
        d = U[i, i]
        for col in range(c):
            B[i, col] /= d
        for k in range(i + 1, n):
            w = U[i, k]
            for col in range(c):
                B[k, col] -= w * B[i, col]
    for i in range(n - 1, -1, -1):  # U x = y
        d = U[i, i]
        for col in range(c):
            B[i, col] /= d
        for k in range(i):
            w = U[k, i]
            for col in range(c):
                B[k, col] -= w * B[i, col]


@njit(cache=True)
def _elimination_step(link_H, link_g, F, f, S, damping, a, K, Ainv):
    """Eliminate a keyframe (S states) from its ``F``, ``f`` on (itself, parameters) and the link
    block ``link_H``, ``link_g`` over (it, the next keyframe, parameters): its conditional ``a``,
    ``K`` (``x = a + K (next, parameters)``), ``Ainv`` written in place, the message ``E``, ``e`` on
    (next keyframe, parameters) returned, with False when the keyframe's block is not positive
    definite (``damping`` > 0: Marquardt's, relative to the diagonal). The numpy/LAPACK form it
    replaced is pinned in tests/test_compiled_kernels.py."""
    n = link_H.shape[0]
    m = n - S
    H = link_H.copy()
    g = link_g.copy()
    for r in range(m):  # the keyframe's and the parameters' rows of F go to columns 0..S-1 and 2S..
        ir = r if r < S else r + S
        g[ir] += f[r]
        for c in range(m):
            H[ir, c if c < S else c + S] += F[r, c]
    U = np.zeros((S, S))
    E = np.empty((m, m))
    e = np.empty(m)
    if not _damped_cholesky(H[:S, :S].copy(), damping, U):
        return E, e, False
    X = np.empty((S, 1 + m))
    for i in range(S):
        X[i, 0] = g[i]
        for c in range(m):
            X[i, 1 + c] = H[i, S + c]
    _cholesky_solve(U, X)
    I = _cholesky_inverse(U)
    for i in range(S):
        a[i] = X[i, 0]
        for c in range(m):
            K[i, c] = -X[i, 1 + c]
        for c in range(S):
            Ainv[i, c] = I[i, c]
    for r in range(m):  # E = H_nn - B^T X_B, e = g_n - B^T x_g
        acc = g[S + r]
        for k in range(S):
            acc -= H[k, S + r] * X[k, 0]
        e[r] = acc
        for c in range(m):
            acc = H[S + r, S + c]
            for k in range(S):
                acc -= H[k, S + r] * X[k, 1 + c]
            E[r, c] = acc
    for r in range(m):
        for c in range(r + 1, m):
            mean = 0.5 * (E[r, c] + E[c, r])
            E[r, c] = mean
            E[c, r] = mean
    return E, e, True


@njit(cache=True)
def _head_solve(F, f, damping):
    """The newest keyframe's and the parameters' covariance ``F^{-1}`` and step ``F^{-1} f``
    (False when F is not positive definite; ``damping`` as in :func:`_elimination_step`)."""
    m = F.shape[0]
    U = np.zeros((m, m))
    step = np.zeros(m)
    if not _damped_cholesky(F.copy(), damping, U):
        return np.zeros((m, m)), step, False
    cov = _cholesky_inverse(U)
    for i in range(m):
        acc = 0.0
        for k in range(m):
            acc += cov[i, k] * f[k]
        step[i] = acc
    return cov, step, True


@njit(cache=True)
def _back_substitute(a, K, first, W, head, parameters):
    """Every slot's step (W, S): the newest's ``head``, then ``x_i = a_i + K_i (x_{i+1}, parameters)``
    back to the oldest (slot i's conditional in ring row ``(first + i) % capacity``)."""
    S = head.shape[0]
    P = parameters.shape[0]
    capacity = a.shape[0]
    out = np.empty((W, S))
    out[W - 1] = head
    for i in range(W - 2, -1, -1):
        r = (first + i) % capacity
        for j in range(S):
            acc = a[r, j]
            for k in range(S):
                acc += K[r, j, k] * out[i + 1, k]
            for k in range(P):
                acc += K[r, j, S + k] * parameters[k]
            out[i, j] = acc
    return out


@njit(cache=True)
def _slot_covariance(K, Ainv, row, steps, head_cov):
    """Marginal covariance of a slot's states ``steps`` conditionals before the newest keyframe:
    composing them gives its map ``G = [X, Q]`` from the newest's and the parameters' steps and the
    covariance ``C`` they add, so ``C + G head_cov G^T``."""
    S = K.shape[1]
    m = K.shape[2]
    capacity = K.shape[0]
    G = np.zeros((S, m))  # the newest keyframe's own map: [I, 0]
    for i in range(S):
        G[i, i] = 1.0
    C = np.zeros((S, S))
    T = np.empty((S, m))
    CT = np.empty((S, S))
    for step in range(steps - 1, -1, -1):
        r = (row + step) % capacity
        Kr = K[r]
        for i in range(S):  # G <- [Kx X, Kp + Kx Q] (inner loops along rows: contiguous)
            for c in range(S):
                T[i, c] = 0.0
            for c in range(S, m):
                T[i, c] = Kr[i, c]
            for k in range(S):
                w = Kr[i, k]
                for c in range(m):
                    T[i, c] += w * G[k, c]
        G[:, :] = T
        for i in range(S):  # C <- Ainv + Kx C Kx^T
            for c in range(S):
                CT[i, c] = 0.0
            for k in range(S):
                w = Kr[i, k]
                for c in range(S):
                    CT[i, c] += w * C[k, c]
        for i in range(S):
            for c in range(S):
                acc = Ainv[r, i, c]
                for k in range(S):
                    acc += CT[i, k] * Kr[c, k]
                C[i, c] = acc
    out = C.copy()
    GH = np.zeros((S, m))
    for i in range(S):
        for c in range(m):
            acc = 0.0
            for k in range(m):
                acc += G[i, k] * head_cov[k, c]
            GH[i, c] = acc
    for i in range(S):
        for c in range(S):
            acc = out[i, c]
            for k in range(m):
                acc += GH[i, k] * G[c, k]
            out[i, c] = acc
    return out


class SlidingWindow:
    """The window's variables, factors and last factorization (see the module docstring)."""

    def __init__(self, graph: FlightGraph, initial: gtsam.Values, release_fixes: bool = False):
        keys = graph.keys
        if keys.segments is None or len(set(keys.segments)) != 1:
            raise EstimationError("the sliding-window fixed-lag solver needs one parameter variable for the flight "
                                  "(fixed_lag_parameter_segment = inf); use fixed_lag_solver = isam2 otherwise")
        self.graph, self.initial, self.options = graph, initial, graph.options
        self.parameter_keys = keys.parameters_of(0)
        dims = [1, 3, 1] + [3] * len(keys.marker_ids)
        self.parameter_columns = dict(zip(self.parameter_keys, np.cumsum([0] + dims[:-1]).tolist()))
        self.parameter_dims = dict(zip(self.parameter_keys, dims))
        self.P = int(sum(dims))
        self.theta = gtsam.Values()
        self.slots: list[_Slot] = []
        n = STATE + self.P
        self.prior_H, self.prior_g = np.zeros((n, n)), np.zeros(n)  # marginal prior on (oldest keyframe, parameters)
        self.delta_p = np.zeros(self.P)
        self._parameters_at: dict | None = None  # the parameters at theta + delta (estimate's cache)
        self._parameter_arrays: tuple | None = None  # the same as arrays (write_state's cache)
        self.head_delta = np.zeros(STATE)
        self.vectorized_kinds = [m for m in smoother_measurements(graph.options.measurement.kind) if m.vectorized is not None]
        # Where a keyframe's own variables and the parameters sit in its block, for the measurements
        # that linearize a keyframe's rows straight into it (``accumulate_keyframe``).
        self.normal_columns = NormalColumns(
            STATE + _STARTS[0], STATE + _STARTS[1], STATE + _STARTS[3], 2 * STATE + self.parameter_columns[keys.rope(0)],
            2 * STATE + self.parameter_columns[keys.offset(0)], 2 * STATE + self.parameter_columns[keys.time_offset(0)],
            np.array([2 * STATE + self.parameter_columns[keys.marker(0, m)] for m in keys.marker_ids], dtype=np.int64))
        self._chunks: dict[int, list] = {}  # chunk index -> each vectorized kind's arrays over that chunk's keyframes
        # Drop the keyframes' fix records once their chunk's arrays hold them (~1.5 kB a fix, 160 MB
        # over a 30-minute flight that the window would otherwise carry to its end): a graph run once.
        self.release_fixes = release_fixes
        self._builtin_columns: dict[tuple, tuple] = {}  # a built-in factor's key columns -> (np.ix_, columns, links the previous keyframe)
        self.solves = 0
        self.marginalized = False  # a keyframe has left: the prior's variables keep their linearization point
        self.relinearized = 0
        self.damped = 0
        self._valid = -1  # slots 0.._valid have F; 0.._valid-1 their conditionals
        # The conditionals x_i = a_i + K_i (x_{i+1}, parameters) + noise (covariance Ainv_i) in rows of
        # arrays used as a ring: the window's slots hold consecutive rows (modulo the capacity), so
        # the compiled back substitution and covariance composition read them without stacking.
        self._capacity = 0
        self._next_row = 0
        self._grow(_RING)
        self._deltas: np.ndarray | None = None  # every slot's tangent step (W, 18), made on demand after a solve
        for key in self.parameter_keys:
            self.theta.insert(key, value_of(initial, key))
        self._read_parameters()

    # -- linearization point -----------------------------------------------------------------

    def _read_parameters(self) -> None:
        keys, theta = self.graph.keys, self.theta
        self.rope = theta.atDouble(keys.rope(0))
        self.offset = np.asarray(theta.atPoint3(keys.offset(0)), dtype=float)
        self.tau = theta.atDouble(keys.time_offset(0))
        self.markers = np.array([theta.atPoint3(keys.marker(0, m)) for m in keys.marker_ids]).reshape(-1, 3)

    def add(self, k: int, values: gtsam.Values) -> None:
        """Keyframe k enters at ``values`` (its prediction; the parameters are already in)."""
        graph, keys = self.graph, self.graph.keys
        slot_keys = (keys.pose(k), keys.velocity(k), keys.bias(k), keys.gnss(k))
        insert = self.theta.insert
        # By keyword: pybind then skips the overloads it would otherwise try one by one (a bias's
        # positional insert cost 75 us, by keyword 20).
        insert(slot_keys[0], pose3=values.atPose3(slot_keys[0]))
        insert(slot_keys[1], vector=values.atVector(slot_keys[1]))
        insert(slot_keys[2], constant_bias=values.atConstantBias(slot_keys[2]))
        insert(slot_keys[3], vector=values.atPoint3(slot_keys[3]))
        pose = values.atPose3(keys.pose(k))
        gm = None
        if k > 0:
            gnss = graph.flight.config.gnss
            phi, sigma = gauss_markov_parameters(gnss.position_sigma, graph.gnss_correlation_time, graph.keyframes[k].t - graph.keyframes[k - 1].t)
            gm = (phi, sigma)
        slot = _Slot(k, graph.keyframes[k].t, slot_keys, pose.rotation().matrix(), np.asarray(pose.translation(), float),
                     np.asarray(values.atVector(keys.velocity(k)), float), np.asarray(values.atPoint3(keys.gnss(k)), float),
                     graph.builtin_factors(k, self.initial), self._measurement_arrays(k), gm)
        slot.bias = _bias_vector(values.atConstantBias(keys.bias(k)))
        if len(self.slots) == self._capacity:
            self._grow(2 * self._capacity)
        slot.row, self._next_row = self._next_row, (self._next_row + 1) % self._capacity
        previous = self.slots[-1] if self.slots else None
        if previous is not None and previous.k == k - 1:
            for key, start, dim in zip(previous.keys, _STARTS, _DIMS):
                slot.columns[key], slot.dims[key] = start, dim
        for key, start, dim in zip(slot_keys, _STARTS, _DIMS):
            slot.columns[key], slot.dims[key] = STATE + start, dim
        for key, start in self.parameter_columns.items():
            slot.columns[key], slot.dims[key] = 2 * STATE + start, self.parameter_dims[key]
        # each built-in factor's columns, once: (factor, np.ix_ of its columns, its columns, links to the previous keyframe)
        for f in range(slot.builtin.size()):
            factor = slot.builtin.at(f)
            starts = tuple(slot.columns[key] for key in factor.keys())
            part = self._builtin_columns.get(starts)
            if part is None:  # the same few layouts (IMU, AHRS, priors) at every keyframe
                index = np.concatenate([start + np.arange(slot.dims[key]) for start, key in zip(starts, factor.keys())])
                part = self._builtin_columns[starts] = (np.ix_(index, index), index, bool(index.min() < STATE))
            slot.builtin_parts.append((factor, *part))
        if not self.slots:
            slot.E, slot.e = self.prior_H, self.prior_g
        self.slots.append(slot)
        self._linearize(len(self.slots) - 1)

    def _measurement_arrays(self, k: int) -> list:
        """Each vectorized kind's arrays holding keyframe k's factors: the chunk's (built once for
        ``_CHUNK`` keyframes) where the kind linearizes a keyframe itself, else the one-keyframe view's."""
        chunk = k // _CHUNK
        if chunk not in self._chunks:
            oldest = self.slots[0].k // _CHUNK if self.slots else chunk
            for old in [c for c in self._chunks if c < oldest]:
                del self._chunks[old]
            span = range(chunk * _CHUNK, min((chunk + 1) * _CHUNK, len(self.graph)))
            self._chunks[chunk] = [m.vectorized(self.graph, span) if hasattr(m.vectorized, "accumulate_keyframe") else None
                                   for m in self.vectorized_kinds]
            if self.release_fixes and all(arrays is not None for arrays in self._chunks[chunk]):
                for keyframe in self.graph.keyframes[span.start : span.stop]:
                    keyframe.positions = []
        return [arrays if arrays is not None else m.vectorized(_KeyframeView(self.graph, k))
                for m, arrays in zip(self.vectorized_kinds, self._chunks[chunk])]

    def _arrays(self, slot: _Slot) -> StateArrays:
        return StateArrays(slot.R[None], slot.p[None], slot.v[None], np.array([self.rope]), self.offset[None],
                           np.array([self.tau]), slot.gnss[None], self.markers[None])

    def _linearize(self, i: int) -> None:
        """The blocks (H, g) of slot i's factors at the linearization point."""
        slot = self.slots[i]
        n = 2 * STATE + self.P
        link = (np.zeros((n, n)), np.zeros(n))
        local = (np.zeros((n, n)), np.zeros(n))
        columns = slot.columns
        folded = slot.link_H is None and slot.local_H is not None  # the previous keyframe is gone
        for factor, block, index, linked in slot.builtin_parts:
            if folded and linked:
                continue
            # [A b]^T [A b] of the whitened Jacobian factor, formed in C++: A^T A and A^T b
            information = factor.linearize(self.theta).augmentedInformation()
            H, g = link if linked else local
            H[block] += information[:-1, :-1]
            g[index] += information[:-1, -1]
        state = self._arrays(slot)
        blocks = []
        for m in slot.vectorized:
            if hasattr(m, "accumulate_keyframe"):  # compiled: the keyframe's rows straight into the block
                m.accumulate_keyframe(slot.k, state, local[0], local[1], self.normal_columns)
            else:
                blocks.extend((block, local) for block in m.blocks(state))
        if slot.gauss_markov is not None and not folded:
            phi, sigma = slot.gauss_markov
            accumulate_gauss_markov(link[0], link[1], phi, sigma, self.slots[i - 1].gnss, slot.gnss,
                                    _STARTS[3], STATE + _STARTS[3])
        for block, (H, g) in blocks:
            rows = len(block.residual)
            if rows == 0:
                continue
            J = np.concatenate(block.jacobians, axis=2)  # (rows, d, width): one factor per row, distinct keys
            cols = np.concatenate([np.array([columns[int(key)] for key in key_list])[:, None] + np.arange(jac.shape[2])
                                   for jac, key_list in zip(block.jacobians, block.keys)], axis=1)
            _accumulate(H, g, np.ascontiguousarray(J, dtype=float), np.ascontiguousarray(block.residual, dtype=float),
                        np.ascontiguousarray(cols, dtype=np.int64))
        if not folded:
            slot.link_H, slot.link_g = link
        slot.local_H, slot.local_g = local

    # -- solve ---------------------------------------------------------------------------------
    # The window is eliminated in time order: eliminating keyframe i from what is known up to it
    # (``F`` on (x_i, parameters)) and the factors linking it to i + 1 gives its conditional
    # x_i | (x_{i+1}, parameters) and the message ``E`` into i + 1. A new keyframe costs one such
    # step; the oldest keyframe's message is its marginalization (``E`` of the next one is the new
    # prior). A keyframe's step is the conditionals back-substituted from the newest keyframe's and
    # the parameters' steps; its marginal composes the conditionals in between (both compiled, on
    # demand: once per keyframe for the keyframe that leaves, every covariance_interval for its marginal).

    def _grow(self, capacity: int) -> None:
        """Room for ``capacity`` conditionals; the window's slots move to rows 0..W-1 in order."""
        S, m = STATE, STATE + self.P
        a, K, Ainv = np.zeros((capacity, S)), np.zeros((capacity, S, m)), np.zeros((capacity, S, S))
        for i, slot in enumerate(self.slots):
            if self._capacity:
                a[i], K[i], Ainv[i] = self._a[slot.row], self._K[slot.row], self._Ainv[slot.row]
            slot.row = i
        self._a, self._K, self._Ainv, self._capacity = a, K, Ainv, capacity
        self._next_row = len(self.slots) % capacity

    def _start(self, i: int) -> None:
        """``F`` of slot i from its incoming message ``E`` and its own factors."""
        slot = self.slots[i]
        slot.F = slot.E + slot.local_H[STATE:, STATE:]
        slot.f = slot.e + slot.local_g[STATE:]

    def _eliminate(self, i: int) -> None:
        """Eliminate slot i into slot i + 1 (its conditional and slot i + 1's ``E``, ``F``): one
        compiled step (Cholesky of the 18x18 block, the conditional, the Schur complement)."""
        slot, nxt = self.slots[i], self.slots[i + 1]
        r = slot.row
        E, e, ok = _elimination_step(nxt.link_H, nxt.link_g, slot.F, slot.f, STATE, 0.0, self._a[r], self._K[r], self._Ainv[r])
        if not ok:  # a keyframe its factors leave unconstrained given the next: Marquardt's damping
            self.damped += 1
            E, e, ok = _elimination_step(nxt.link_H, nxt.link_g, slot.F, slot.f, STATE, _DAMPING, self._a[r], self._K[r], self._Ainv[r])
            if not ok:
                raise LinAlgError("the window's keyframe block is not positive definite even with damping")
        nxt.E, nxt.e = E, e
        self._start(i + 1)

    def solve(self) -> None:
        """Bring the elimination up to the newest keyframe and solve it (the window's full solution)."""
        W = len(self.slots)
        if self._valid < 0:  # slot 0 changed: its F again
            self._start(0)
            self._valid = 0
        while self._valid < W - 1:
            self._eliminate(self._valid)
            self._valid += 1
        newest = self.slots[-1]
        cov, head, ok = _head_solve(newest.F, newest.f, 0.0)
        if not ok:
            self.damped += 1
            cov, head, ok = _head_solve(newest.F, newest.f, _DAMPING)
            if not ok:
                raise LinAlgError("the window's newest block is not positive definite even with damping")
        self.head_cov = cov
        self.head_delta, self.delta_p = head[:STATE], head[STATE:]
        self._parameters_at = self._parameter_arrays = None
        self._deltas = None
        self.solves += 1

    @property
    def delta(self) -> np.ndarray:
        """The tangent step of every slot's states (W, 18): the conditionals back-substituted from
        the newest keyframe's and the parameters' steps (compiled; cached until the next solve)."""
        if self._deltas is None:
            self._deltas = _back_substitute(self._a, self._K, self.slots[0].row, len(self.slots), self.head_delta, self.delta_p)
        return self._deltas

    # -- relinearization -----------------------------------------------------------------------

    def relinearize(self, threshold: float) -> None:
        """Move the variables whose tangent exceeds ``threshold`` to ``theta + delta`` and linearize
        the factors that touch them again. The variables of the marginal prior (the oldest
        keyframe, and the parameters once a keyframe has left) keep their linearization point, as
        ISAM2 keeps the keys of its marginal factors fixed: the prior's Jacobian was taken there."""
        if not self.slots:
            return
        self._parameters_at = self._parameter_arrays = None
        dirty: set[int] = set()
        deltas = self.delta.copy()
        self._deltas = None
        # the slots with a block over the threshold, found for all at once
        large = np.abs(deltas) > threshold
        for i in np.flatnonzero(large.any(axis=1)).tolist():
            slot = self.slots[i]
            if i == 0 and self.marginalized:
                continue
            d = deltas[i]
            moved = False
            for key, part in zip(slot.keys, (_POSE, _VELOCITY, _BIAS, _GNSS)):
                if np.max(np.abs(d[part])) > threshold:
                    _update(self.theta, key, _retract(self.theta, key, d[part]))
                    d[part] = 0.0
                    moved = True
                    self.relinearized += 1
            if moved:
                pose = self.theta.atPose3(slot.keys[0])
                slot.R, slot.p = pose.rotation().matrix(), np.asarray(pose.translation(), float)
                slot.v = np.asarray(self.theta.atVector(slot.keys[1]), float)
                slot.gnss = np.asarray(self.theta.atPoint3(slot.keys[3]), float)
                slot.bias = _bias_vector(self.theta.atConstantBias(slot.keys[2]))
                dirty.update((i, i + 1))
        if not self.marginalized:
            moved_parameters = False
            for key, start in self.parameter_columns.items():
                part = slice(start, start + self.parameter_dims[key])
                if np.max(np.abs(self.delta_p[part])) > threshold:
                    self.theta.update(key, _retract(self.theta, key, self.delta_p[part]))
                    self.delta_p[part] = 0.0
                    moved_parameters = True
                    self.relinearized += 1
            if moved_parameters:
                self._read_parameters()
                dirty = set(range(len(self.slots)))
        dirty = {i for i in dirty if i < len(self.slots)}
        for i in sorted(dirty):
            self._linearize(i)
        if dirty:  # eliminate again from the first changed slot (slot i's F holds its own factors)
            first = min(dirty)
            self._valid = min(self._valid, first - 1)

    # -- marginalization -----------------------------------------------------------------------

    def marginalize_oldest(self) -> None:
        """The oldest keyframe leaves: the next one's incoming message (its Schur complement) is the
        new prior on (that keyframe, parameters); its link factors are folded into it."""
        oldest, nxt = self.slots[0], self.slots[1]
        if self._valid < 1:
            self.solve()
        self.prior_H, self.prior_g = nxt.E, nxt.e
        nxt.link_H = nxt.link_g = None
        for key in oldest.keys:
            self.theta.erase(key)
        self.slots.pop(0)
        self.marginalized = True
        self._valid -= 1
        if self._deltas is not None:
            self._deltas = self._deltas[1:]

    # -- estimates and marginals ---------------------------------------------------------------

    def slot_delta(self, i: int) -> np.ndarray:
        if i == len(self.slots) - 1:
            return self.head_delta
        return self.delta[i]

    def estimate(self, i: int) -> "_Estimate":
        """Slot i's variables and the parameters at ``theta + delta``."""
        out = _Estimate()
        slot, d = self.slots[i], self.slot_delta(i)
        pose, velocity, bias, gnss = slot.keys
        # theta's values are the slot's arrays: only the pose goes through gtsam's retraction
        out[pose] = self.theta.atPose3(pose).retract(d[_POSE])
        out[velocity] = slot.v + d[_VELOCITY]
        out[bias] = gtsam.imuBias.ConstantBias(slot.bias[:3] + d[9:12], slot.bias[3:] + d[12:15])
        out[gnss] = slot.gnss + d[_GNSS]
        if self._parameters_at is None:  # the same for every slot until the next solve or relinearization
            rope, tau, offset, markers = self._parameter_values()
            keys = self.graph.keys
            self._parameters_at = {keys.rope(0): rope, keys.offset(0): offset, keys.time_offset(0): tau,
                                   **{keys.marker(0, m): markers[j] for j, m in enumerate(keys.marker_ids)}}
        out.update(self._parameters_at)
        return out

    def _parameter_values(self) -> tuple:
        """The parameters at ``theta + delta``: rope length, time offset, dt, marker centres (m, 3)."""
        if self._parameter_arrays is None:
            P, m = self.delta_p, len(self.markers)
            self._parameter_arrays = (self.rope + float(P[0]), self.tau + float(P[4]), self.offset + P[1:4], self.markers + P[5 : 5 + 3 * m].reshape(m, 3))
        return self._parameter_arrays

    def write_state(self, i: int, rows: TrajectoryRows, row: int, pose: gtsam.Pose3 | None = None) -> None:
        """Slot i's variables and the parameters at ``theta + delta`` as row ``row`` of ``rows``
        (what :meth:`estimate` gives, from the slot's arrays: only the pose goes through gtsam;
        ``pose``: that pose when the estimate has it already)."""
        slot, d = self.slots[i], self.slot_delta(i)
        if pose is None:
            pose = self.theta.atPose3(slot.keys[0]).retract(d[_POSE])
        rope, tau, offset, markers = self._parameter_values()
        rows.set_state(row, pose.rotation().matrix(), pose.translation(), slot.v + d[_VELOCITY], slot.bias[:3] + d[9:12],
                       slot.bias[3:] + d[12:15], slot.gnss + d[_GNSS], rope, tau, offset, markers)

    def covariance_blocks(self, i: int, with_parameters: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Marginal covariance of slot i's states (18x18: pose, velocity, bias, UAV position error)
        and, when asked, the parameters' (P x P)."""
        S = STATE
        if i == len(self.slots) - 1:
            states = self.head_cov[:S, :S]
        else:
            states = _slot_covariance(self._K, self._Ainv, self.slots[i].row, len(self.slots) - 1 - i, self.head_cov)
        return states, (self.head_cov[S:, S:] if with_parameters else None)


class _Estimate(dict):
    """Key -> value with the getters of gtsam.Values that the outputs and the prediction use
    (inserting a bias or a double into gtsam.Values costs ~150 us: pybind tries every overload)."""

    def atPose3(self, key): return self[key]  # noqa: E704
    def atVector(self, key): return self[key]  # noqa: E704
    def atPoint3(self, key): return self[key]  # noqa: E704
    def atDouble(self, key): return self[key]  # noqa: E704
    def atConstantBias(self, key): return self[key]  # noqa: E704
    def exists(self, key): return key in self  # noqa: E704

    def insert(self, key, value) -> None:
        self[key] = value


def _retract(values: gtsam.Values, key: int, delta: np.ndarray, kind: str | None = None):
    """The key's value moved by ``delta`` in gtsam's chart (what Values.retract does); ``kind`` its
    symbol character when known (:func:`_kind`)."""
    kind = kind or _kind(key)
    if kind == "x":
        return values.atPose3(key).retract(delta)
    if kind == "b":
        bias = values.atConstantBias(key)
        return gtsam.imuBias.ConstantBias(bias.accelerometer() + delta[:3], bias.gyroscope() + delta[3:])
    if kind in ("l", "t"):
        return values.atDouble(key) + float(delta[0])
    if kind == "v":
        return values.atVector(key) + delta
    return values.atPoint3(key) + delta


def _update(values: gtsam.Values, key: int, value) -> None:
    """``values.update(key, value)`` for a keyframe's variable, by keyword (see ``add``)."""
    if isinstance(value, gtsam.Pose3):
        values.update(key, pose3=value)
    elif isinstance(value, gtsam.imuBias.ConstantBias):
        values.update(key, constant_bias=value)
    else:
        values.update(key, vector=value)


def _bias_vector(bias: gtsam.imuBias.ConstantBias) -> np.ndarray:
    """A ConstantBias as its tangent's order: accelerometer, then gyroscope."""
    return np.concatenate([bias.accelerometer(), bias.gyroscope()])


def _kind(key: int) -> str:
    """The symbol character of a key (x pose, v velocity, b bias, g UAV error, l rope, d dt, t time offset, m marker)."""
    return chr(gtsam.Symbol(key).chr())


def run_sliding_window(graph: FlightGraph, initial: InitialStates, report=lambda fraction: None, release_fixes: bool = False) -> SmootherResult:
    """The fixed-lag smoother with the sliding-window solver: the same outputs as
    :func:`fgloc.estimation.smoothing.fixed_lag.run_fixed_lag` (lagged and head estimates, their
    marginals every ``covariance_interval``), the same order of work per keyframe as ISAM2 inside
    gtsam's IncrementalFixedLagSmoother. ``initial``: the initial values as arrays (each keyframe's
    gtsam.Values are made as it enters); the outputs are filled row by row, so what the run holds
    beyond the flight and its keyframes is bounded by the window. ``release_fixes``: the keyframes' fix
    records are dropped as the window's arrays take them (for a graph that is not used again)."""
    # The flight, its keyframes and the graph are many small Python objects that the cyclic garbage
    # collector scanned again at every full collection, so the run grew quadratically with the
    # flight (measured on flight2 seed 20, 60 s: solver 26.4 s of CPU, 7.3 s frozen); frozen for
    # the run, they are left alone (nothing of the run refers back to them in cycles).
    gc.freeze()
    try:
        return _run(graph, initial, report, release_fixes)
    finally:
        gc.unfreeze()


def _run(graph: FlightGraph, initial: InitialStates, report, release_fixes: bool) -> SmootherResult:
    options, keys = graph.options, graph.keys
    times = np.array([kf.t for kf in graph.keyframes])
    lagged = TrajectoryRows(times, keys.marker_ids, options.marginals)
    head = TrajectoryRows(times, keys.marker_ids, options.head_covariance)
    held: tuple | None = None  # the lagged marginals last computed, held until the next (hold_covariances' rule)
    skip = max(int(options.relinearize_skip), 1)
    last_covariance_time = -np.inf
    updates = 0
    first = initial.keyframe(0)
    with threadpool_limits(limits=1, user_api="blas"):  # small factorizations: BLAS threads only spin
        window = SlidingWindow(graph, first, release_fixes)
        estimate = _Estimate()

        def retire(i: int) -> None:
            nonlocal last_covariance_time, held
            j = window.slots[i].k
            if options.marginals and times[j] - last_covariance_time >= options.covariance_interval - 1e-9:
                held = window.covariance_blocks(i)
                last_covariance_time = times[j]
            window.write_state(i, lagged, j)
            if held is not None:
                lagged.set_std(j, lagged.rotation[j], *held)

        for k in range(len(graph)):
            leaving, cutoff = 0, times[k] - options.lag  # the slots are in time order: count from the oldest
            while leaving < len(window.slots) and window.slots[leaving].t < cutoff:
                leaving += 1
            for i in range(leaving):
                retire(i)
            values = predict_keyframe(graph, k, estimate, first if k == 0 else _KeyframeInitial(initial, k), _Estimate())
            for iteration in range(max(int(options.fixed_lag_iterations), 1)):
                updates += 1
                if updates % skip == 0:
                    window.relinearize(options.relinearize_threshold)
                if iteration == 0:
                    window.add(k, values)
                window.solve()
            newest = len(window.slots) - 1
            estimate = window.estimate(newest)
            window.write_state(newest, head, k, estimate[keys.pose(k)])
            if options.head_covariance:  # the pose's and velocity's (what ISAM2's run keeps of the head)
                states, _ = window.covariance_blocks(newest, with_parameters=False)
                head.set_std(k, head.rotation[k], states[:9, :9], None)
            for _ in range(leaving):
                window.marginalize_oldest()
            if k % 50 == 0:
                report(0.1 + 0.85 * k / len(graph))
        for i in range(len(window.slots)):
            retire(i)
    diagnostics = {"solver": "sliding-window", "recoveries": [], "lag": options.lag, "solves": window.solves,
                   "relinearized_variables": window.relinearized, "damped_solves": window.damped}
    return SmootherResult(lagged.trajectory(), 0.0, diagnostics, head.trajectory())


class _KeyframeInitial:
    """Keyframe k's initial values, made only if the prediction asks (an IMU gap: no IMU link)."""

    def __init__(self, initial: InitialStates, k: int):
        self._initial, self._k, self._values = initial, k, None

    def __getattr__(self, name):
        if self._values is None:
            self._values = self._initial.keyframe(self._k)
        return getattr(self._values, name)
