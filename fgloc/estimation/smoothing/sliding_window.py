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
  vision, rope and UAV position-error factors with the batch's vectorized code) are linearized
  once into a dense block over (previous keyframe, this keyframe, parameters);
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
from scipy.linalg.lapack import dpotrf, dpotrs
from threadpoolctl import threadpool_limits

from factors.gauss_markov import gauss_markov_parameters
from fgloc.base.errors import EstimationError
from fgloc.estimation.measurements.registry import smoother_measurements
from fgloc.estimation.smoothing.fixed_lag import predict_keyframe, value_of
from fgloc.estimation.smoothing.graph import FlightGraph, Keys
from fgloc.estimation.smoothing.initialization import InitialStates
from fgloc.estimation.smoothing.options import SmootherResult
from fgloc.estimation.smoothing.output import TrajectoryRows
from fgloc.estimation.smoothing.vectorized import StateArrays, gauss_markov_block

STATE = 18  # tangent of one keyframe: pose (rotation, translation) 6, velocity 3, bias (acc, gyro) 6, UAV position error 3
_POSE, _VELOCITY, _BIAS, _GNSS = slice(0, 6), slice(6, 9), slice(9, 15), slice(15, 18)
_STARTS, _DIMS = (0, 6, 9, 15), (6, 3, 6, 3)  # of a keyframe's pose, velocity, bias and UAV position error
_KINDS = ("x", "v", "b", "g")  # their symbol characters
_DAMPING = 1e-9  # Marquardt damping (relative to the diagonal) tried when the window is not positive definite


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
    gauss_markov: tuple | None  # (phi, sigma, key lists) of the factor from the previous keyframe
    columns: dict[int, int] = field(default_factory=dict)  # key -> column in the block
    dims: dict[int, int] = field(default_factory=dict)  # key -> its tangent's dimension
    E: np.ndarray | None = None  # message into it: information on (this keyframe, parameters) from the older ones
    e: np.ndarray | None = None
    F: np.ndarray | None = None  # E plus its own factors
    f: np.ndarray | None = None
    a: np.ndarray | None = None  # conditional x_i = a + K (x_{i+1}, parameters) + noise of covariance Ainv
    K: np.ndarray | None = None
    Ainv: np.ndarray | None = None
    link_H: np.ndarray | None = None  # factors tying it to the previous keyframe (IMU, UAV error); None once folded
    link_g: np.ndarray | None = None
    local_H: np.ndarray | None = None  # factors on this keyframe and the parameters only (vision, rope, AHRS, priors)
    local_g: np.ndarray | None = None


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


def _cho_factor(A: np.ndarray) -> np.ndarray:
    """``scipy.linalg.cho_factor(A, check_finite=False)``'s factor (upper, not cleaned) from LAPACK's
    dpotrf directly: the same numbers without the wrappers' checks, which cost more than the 18x18
    and 29x29 factorizations themselves."""
    factor, info = dpotrf(A, lower=False, overwrite_a=False, clean=False)
    if info > 0:
        raise LinAlgError(f"{info}-th leading minor of the array is not positive definite")
    return factor


def _cho_solve(factor: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``scipy.linalg.cho_solve((factor, False), B, check_finite=False)`` by LAPACK's dpotrs."""
    solution, info = dpotrs(factor, B, lower=False, overwrite_b=False)
    if info != 0:
        raise ValueError(f"illegal value in {-info}th argument of dpotrs")
    return solution


class SlidingWindow:
    """The window's variables, factors and last factorization (see the module docstring)."""

    def __init__(self, graph: FlightGraph, initial: gtsam.Values):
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
        self.parameter_kinds = {key: _kind(key) for key in self.parameter_keys}
        self._parameters_at: dict | None = None  # the parameters at theta + delta (estimate's cache)
        self.head_delta = np.zeros(STATE)
        self.vectorized_kinds = [m for m in smoother_measurements(graph.options.measurement.kind) if m.vectorized is not None]
        self.solves = 0
        self.marginalized = False  # a keyframe has left: the prior's variables keep their linearization point
        self.relinearized = 0
        self.damped = 0
        self._valid = -1  # slots 0.._valid have F; 0.._valid-1 their conditionals
        self._maps_stale = True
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
        for key in slot_keys:
            self.theta.insert(key, value_of(values, key) if key != keys.pose(k) else values.atPose3(key))
        pose = values.atPose3(keys.pose(k))
        view = _KeyframeView(graph, k)
        gm = None
        if k > 0:
            gnss = graph.flight.config.gnss
            phi, sigma = gauss_markov_parameters(gnss.position_sigma, graph.gnss_correlation_time, graph.keyframes[k].t - graph.keyframes[k - 1].t)
            gm = (np.array([phi]), np.array([sigma]), [np.array([keys.gnss(k - 1)]), np.array([keys.gnss(k)])])
        slot = _Slot(k, graph.keyframes[k].t, slot_keys, pose.rotation().matrix(), np.asarray(pose.translation(), float),
                     np.asarray(values.atVector(keys.velocity(k)), float), np.asarray(values.atPoint3(keys.gnss(k)), float),
                     graph.builtin_factors(k, self.initial), [m.vectorized(view) for m in self.vectorized_kinds], gm)
        previous = self.slots[-1] if self.slots else None
        if previous is not None and previous.k == k - 1:
            for key, start, dim in zip(previous.keys, _STARTS, _DIMS):
                slot.columns[key], slot.dims[key] = start, dim
        for key, start, dim in zip(slot_keys, _STARTS, _DIMS):
            slot.columns[key], slot.dims[key] = STATE + start, dim
        for key, start in self.parameter_columns.items():
            slot.columns[key], slot.dims[key] = 2 * STATE + start, self.parameter_dims[key]
        if not self.slots:
            slot.E, slot.e = self.prior_H, self.prior_g
        self.slots.append(slot)
        self._linearize(len(self.slots) - 1)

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
        for f in range(slot.builtin.size()):
            factor = slot.builtin.at(f)
            index = np.concatenate([columns[key] + np.arange(slot.dims[key]) for key in factor.keys()])
            if folded and index.min() < STATE:
                continue
            A, b = factor.linearize(self.theta).jacobian()
            H, g = link if index.min() < STATE else local
            H[np.ix_(index, index)] += A.T @ A
            g[index] += A.T @ b
        blocks = [(block, local) for m in slot.vectorized for block in m.blocks(self._arrays(slot))]
        if slot.gauss_markov is not None and not folded:
            phi, sigma, key_lists = slot.gauss_markov
            blocks.append((gauss_markov_block(phi, sigma, key_lists, self.slots[i - 1].gnss[None], slot.gnss[None]), link))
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
    # prior). Each conditional is also composed into a map from the newest keyframe's and the
    # parameters' steps to the keyframe's own (``c + X d_k + Q d_p``), so that any keyframe's
    # estimate is one product (its marginal adds what the conditionals in between add).

    def _own(self) -> np.ndarray:
        return np.r_[0:STATE, 2 * STATE : 2 * STATE + self.P]

    def _start(self, i: int) -> None:
        """``F`` of slot i from its incoming message ``E`` and its own factors."""
        slot, own = self.slots[i], np.r_[STATE : 2 * STATE + self.P]
        slot.F = slot.E + slot.local_H[np.ix_(own, own)]
        slot.f = slot.e + slot.local_g[own]

    def _eliminate(self, i: int) -> None:
        """Eliminate slot i into slot i + 1 (its conditional and slot i + 1's ``E``, ``F``)."""
        S, slot, nxt = STATE, self.slots[i], self.slots[i + 1]
        index = self._own()
        H, g = nxt.link_H.copy(), nxt.link_g.copy()
        H[np.ix_(index, index)] += slot.F
        g[index] += slot.f
        A, B = H[:S, :S], H[:S, S:]
        try:
            factor = _cho_factor(A)
        except LinAlgError:  # a keyframe its factors leave unconstrained given the next: Marquardt's damping
            self.damped += 1
            factor = _cho_factor(A + _DAMPING * np.diag(np.maximum(np.diag(A), 1e-12)))
        solved = _cho_solve(factor, np.column_stack([g[:S], B]))
        slot.a, slot.K = solved[:, 0], -solved[:, 1:]
        slot.Ainv = _cho_solve(factor, np.eye(S))
        nxt.E = H[S:, S:] - B.T @ solved[:, 1:]
        nxt.E = 0.5 * (nxt.E + nxt.E.T)
        nxt.e = g[S:] - B.T @ solved[:, 0]
        self._start(i + 1)

    def _rebuild_maps(self) -> None:
        W, S, P = len(self.slots), STATE, self.P
        self.c, self.X, self.Q = np.zeros((W, S)), np.zeros((W, S, S)), np.zeros((W, S, P))
        self.X[-1] = np.eye(S)
        for i in range(W - 2, -1, -1):
            slot = self.slots[i]
            Kx, Kp = slot.K[:, :S], slot.K[:, S:]
            self.c[i] = slot.a + Kx @ self.c[i + 1]
            self.X[i] = Kx @ self.X[i + 1]
            self.Q[i] = Kp + Kx @ self.Q[i + 1]

    def _extend_maps(self, i: int) -> None:
        """The maps after slot i (the previous newest) got its conditional and i + 1 is the newest
        (one matrix product each over the stacked maps)."""
        S, slot = STATE, self.slots[i]
        W = len(self.c)
        X = self.X.reshape(W * S, S)
        self.c = np.vstack([self.c + (X @ slot.a).reshape(W, S), np.zeros((1, S))])
        self.Q = np.concatenate([self.Q + (X @ slot.K[:, S:]).reshape(W, S, self.P), np.zeros((1, S, self.P))])
        self.X = np.concatenate([(X @ slot.K[:, :S]).reshape(W, S, S), np.eye(S)[None]])

    def _conditional_covariance(self, i: int) -> np.ndarray:
        """Covariance that the conditionals of slots i..newest-1 add to slot i's states given the
        newest keyframe and the parameters."""
        S = STATE
        out = np.zeros((S, S))
        for j in range(len(self.slots) - 2, i - 1, -1):
            Kx = self.slots[j].K[:, :S]
            out = self.slots[j].Ainv + Kx @ out @ Kx.T
        return out

    def solve(self) -> None:
        """Bring the elimination up to the newest keyframe and solve it (the window's full solution)."""
        W = len(self.slots)
        if self._valid < 0:  # slot 0 changed: its F again
            self._start(0)
            self._valid, self._maps_stale = 0, True
        if self._valid == 0 and W >= 1 and not hasattr(self, "c"):
            self._maps_stale = True
        while self._valid < W - 1:
            self._eliminate(self._valid)
            if not self._maps_stale:
                self._extend_maps(self._valid)
            self._valid += 1
        if self._maps_stale:
            self._rebuild_maps()
            self._maps_stale = False
        newest = self.slots[-1]
        try:
            factor = _cho_factor(newest.F)
        except LinAlgError:
            self.damped += 1
            factor = _cho_factor(newest.F + _DAMPING * np.diag(np.maximum(np.diag(newest.F), 1e-12)))
        self.head_cov = _cho_solve(factor, np.eye(len(newest.F)))
        head = self.head_cov @ newest.f
        self.head_delta, self.delta_p = head[:STATE], head[STATE:]
        self._parameters_at = None
        self.solves += 1

    @property
    def delta(self) -> np.ndarray:
        """The tangent step of every slot's states (W, 18)."""
        return self.c + self.X @ self.head_delta + self.Q @ self.delta_p

    # -- relinearization -----------------------------------------------------------------------

    def relinearize(self, threshold: float) -> None:
        """Move the variables whose tangent exceeds ``threshold`` to ``theta + delta`` and linearize
        the factors that touch them again. The variables of the marginal prior (the oldest
        keyframe, and the parameters once a keyframe has left) keep their linearization point, as
        ISAM2 keeps the keys of its marginal factors fixed: the prior's Jacobian was taken there."""
        if not self.slots:
            return
        self._parameters_at = None
        dirty: set[int] = set()
        deltas = self.delta
        for i, slot in enumerate(self.slots):
            if i == 0 and self.marginalized:
                continue
            d = deltas[i]
            moved = False
            for key, part in zip(slot.keys, (_POSE, _VELOCITY, _BIAS, _GNSS)):
                if np.max(np.abs(d[part])) > threshold:
                    self.theta.update(key, _retract(self.theta, key, d[part]))
                    d[part] = 0.0
                    moved = True
                    self.relinearized += 1
            if moved:
                pose = self.theta.atPose3(slot.keys[0])
                slot.R, slot.p = pose.rotation().matrix(), np.asarray(pose.translation(), float)
                slot.v = np.asarray(self.theta.atVector(slot.keys[1]), float)
                slot.gnss = np.asarray(self.theta.atPoint3(slot.keys[3]), float)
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
            self._maps_stale = True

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
        self.c, self.X, self.Q = self.c[1:], self.X[1:], self.Q[1:]

    # -- estimates and marginals ---------------------------------------------------------------

    def slot_delta(self, i: int) -> np.ndarray:
        if i == len(self.slots) - 1:
            return self.head_delta
        return self.c[i] + self.X[i] @ self.head_delta + self.Q[i] @ self.delta_p

    def estimate(self, i: int) -> "_Estimate":
        """Slot i's variables and the parameters at ``theta + delta``."""
        out = _Estimate()
        slot, d = self.slots[i], self.slot_delta(i)
        for key, part, kind in zip(slot.keys, (_POSE, _VELOCITY, _BIAS, _GNSS), _KINDS):
            out[key] = _retract(self.theta, key, d[part], kind)
        if self._parameters_at is None:  # the same for every slot until the next solve or relinearization
            self._parameters_at = {key: _retract(self.theta, key, self.delta_p[start : start + self.parameter_dims[key]], self.parameter_kinds[key])
                                   for key, start in self.parameter_columns.items()}
        out.update(self._parameters_at)
        return out

    def covariances_by_key(self, i: int, with_parameters: bool = True) -> dict[int, np.ndarray]:
        """Marginal covariances of slot i's variables (and the parameters')."""
        S = STATE
        if i == len(self.slots) - 1:
            states = self.head_cov[:S, :S]
        else:
            G = np.concatenate([self.X[i], self.Q[i]], axis=1)
            states = self._conditional_covariance(i) + G @ self.head_cov @ G.T
        slot = self.slots[i]
        out = {key: states[part, part] for key, part in zip(slot.keys, (_POSE, _VELOCITY, _BIAS, _GNSS))}
        if with_parameters:
            for key, start in self.parameter_columns.items():
                part = slice(S + start, S + start + self.parameter_dims[key])
                out[key] = self.head_cov[part, part]
        return out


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


def _kind(key: int) -> str:
    """The symbol character of a key (x pose, v velocity, b bias, g UAV error, l rope, d dt, t time offset, m marker)."""
    return chr(gtsam.Symbol(key).chr())


def run_sliding_window(graph: FlightGraph, initial: InitialStates, report=lambda fraction: None) -> SmootherResult:
    """The fixed-lag smoother with the sliding-window solver: the same outputs as
    :func:`fgloc.estimation.smoothing.fixed_lag.run_fixed_lag` (lagged and head estimates, their
    marginals every ``covariance_interval``), the same order of work per keyframe as ISAM2 inside
    gtsam's IncrementalFixedLagSmoother. ``initial``: the initial values as arrays (each keyframe's
    gtsam.Values are made as it enters); the outputs are filled row by row, so what the run holds
    beyond the flight and its keyframes is bounded by the window."""
    # The flight, its keyframes and the graph are many small Python objects that the cyclic garbage
    # collector scanned again at every full collection, so the run grew quadratically with the
    # flight (measured on flight2 seed 20, 60 s: solver 26.4 s of CPU, 7.3 s frozen); frozen for
    # the run, they are left alone (nothing of the run refers back to them in cycles).
    gc.freeze()
    try:
        return _run(graph, initial, report)
    finally:
        gc.unfreeze()


def _run(graph: FlightGraph, initial: InitialStates, report) -> SmootherResult:
    options, keys = graph.options, graph.keys
    times = np.array([kf.t for kf in graph.keyframes])
    lagged = TrajectoryRows(times, keys.marker_ids, options.marginals)
    head = TrajectoryRows(times, keys.marker_ids, options.head_covariance)
    held: dict[int, np.ndarray] = {}  # the lagged marginals last computed, held until the next (hold_covariances' rule)
    held_k = -1
    skip = max(int(options.relinearize_skip), 1)
    last_covariance_time = -np.inf
    updates = 0
    first = initial.keyframe(0)
    with threadpool_limits(limits=1, user_api="blas"):  # small factorizations: BLAS threads only spin
        window = SlidingWindow(graph, first)
        estimate = _Estimate()

        def retire(i: int) -> None:
            nonlocal last_covariance_time, held, held_k
            j = window.slots[i].k
            if options.marginals and times[j] - last_covariance_time >= options.covariance_interval - 1e-9:
                held, held_k = window.covariances_by_key(i), j
                last_covariance_time = times[j]
            covariances = None
            if options.marginals and held_k >= 0:
                covariances = {now: held[then] for then, now in zip(keys.of_keyframe(held_k), keys.of_keyframe(j)) if then in held}
            lagged.set(j, window.estimate(i), keys, j, covariances)

        for k in range(len(graph)):
            leaving = sum(1 for slot in window.slots if slot.t < times[k] - options.lag)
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
            covariances = None
            if options.head_covariance:
                covariances = window.covariances_by_key(newest, with_parameters=False)
                covariances = {key: covariances[key] for key in (keys.pose(k), keys.velocity(k))}
            head.set(k, estimate, keys, k, covariances)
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
