"""The paper's slung-load model (section III-C): state layout, IMU process model, measurements.

State ``x = {R_GL; p_L, v_L, l, dt_CB, t_LF_1..m}`` on ``SO(3) x R^(10 + 3m)``; vector layout
``[p(3), v(3), l, dt(3), tf_1(3), ..., tf_m(3)]``, tangent layout ``[theta(3), p, v, l, dt, tf...]``.

Process (bird IMU, no bias states, as in the paper): between two filter epochs the IMU samples are
preintegrated with the simulator's/GTSAM's zero-order-hold convention (sample ``k`` is the mean rate
and specific force over ``[t_k, t_k+1]``)::

    dR = prod exp(w_k dt_k),  dv = sum dR_k a_k dt_k,  dp = sum (dv_k dt_k + dR_k a_k dt_k^2 / 2)

and each sigma point moves exactly with the full-rate IMU (the central point is the full-rate
mean propagation). Process noise over an interval ``T`` enters as the discrete model::

    R' = R dR exp(n_theta),                 n_theta ~ N(0, s_g^2 T I)
    v' = v + g T + R dv + R dR n_v,         n_v     ~ N(0, s_a^2 T I)
    p' = p + v T + g T^2/2 + R dp + R dR (n_v T/2 + n_p),  n_p ~ N(0, s_a^2 T^3/12 I)
    l' = l + n_l,  dt' = dt + n_dt,  tf_i' = tf_i + n_tf   (random walks, densities in FilterOptions)
    tau' = tau + n_tau   (with the camera time-offset state, a random walk too)
    s_i' = phi s_i + n_s,  phi = exp(-T / tau_s),  n_s ~ N(0, sigma_s^2 (1 - phi^2))
                         (with the radius-scale states: first-order Gauss-Markov, stationary)

so angle, velocity and position variances and the v-p correlation match white gyro/accel noise
of densities ``s_g``, ``s_a`` (flight.yaml ``imu``) integrated over ``T``.

Measurements (paper eq. for y_R, y_p, y_l):
* AHRS rotation ``y_R = log(R_bar^T R_GL) + n``, measured 0; noise roll/pitch and heading sigmas
  (flight.yaml ``ahrs``) given about G's axes and rotated into L.
* fiducial ``y_p_i = R_CG (p_L + R_GL t_LF_i - p_B) + t_CB + dt_CB + n`` with the fix's covariance
  (with the time-offset state: at the exposure ``tau`` after the stamp's,
  :func:`fgloc.estimation.measurements.fiducial.ukf_fix_at_offset`); with the radius-scale states
  ``(1 + s_i)`` times that: a marker whose rings look ``s_i`` too small puts its fix ``s_i`` too far
  along the line of sight (the circle pose's range is proportional to the stated radius over the
  apparent one).
* rope ``y_l = |p_L - p_A| - l + n`` measured 0 (``p_A`` the attach point).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from fgloc.base.flight import ImuSeries
from fgloc.base.geometry import so3
from fgloc.base.geometry.so3 import exp_into
from fgloc.estimation.measurements import ahrs, fiducial, rope
from fgloc.estimation.ukf.core import ProductSpace, SigmaBatch

GRAVITY = np.array([0.0, 0.0, -9.80665])


@dataclass(frozen=True)
class StateLayout:
    """Index bookkeeping for ``m`` markers (vector part and tangent offsets). With ``imu_bias``
    (an extension beyond the paper's state) the vector part goes on with the gyro and accel biases
    ``[b_g(3), b_a(3)]``; with ``clock`` (extension) it ends with the residual camera time offset
    ``tau`` (s: true exposure = stamp + tau), which the smoothers estimate too. Without it a
    constant offset of a few ms moves every fix by its rate of change times the offset, the same
    way for the whole flight, and a white time-sync noise lets the filter average that away.
    With ``radius_scale`` (extension) one apparent-radius scale ``s_i`` per marker follows, last: the
    error both rings of a marker share in images (video fixes' range error is a slow process of
    about 0.06 % over about 1 s, benchmarks/radius_error.py; fed as white fix noise it moved dt_x by
    up to 8 sigma in the batch on rendered GoPro video).
    """

    marker_ids: tuple[int, ...]
    imu_bias: bool = False
    clock: bool = False
    radius_scale: bool = False

    @property
    def space(self) -> ProductSpace:
        return ProductSpace(1, self.scale_start + (len(self.marker_ids) if self.radius_scale else 0))

    @property
    def scale_start(self) -> int:
        """Vector-part index of the first marker's radius scale ``s_1`` (``s_k`` at ``+ k``, in
        ``marker_ids`` order); only with ``radius_scale``. They come last, after ``tau``."""
        return 10 + 3 * len(self.marker_ids) + (6 if self.imu_bias else 0) + (1 if self.clock else 0)

    @property
    def scales(self) -> int:
        """How many radius-scale states (one per marker, or none)."""
        return len(self.marker_ids) if self.radius_scale else 0

    @property
    def tau(self) -> int:
        """Vector-part index of the camera time offset; only with ``clock``."""
        return 10 + 3 * len(self.marker_ids) + (6 if self.imu_bias else 0)

    @property
    def bias(self) -> int:
        """Vector-part offset of ``b_g`` (``b_a`` follows); only with ``imu_bias``."""
        return 10 + 3 * len(self.marker_ids)

    @property
    def dim(self) -> int:
        return self.space.dim

    # vector-part slices
    P = slice(0, 3)
    V = slice(3, 6)
    L = 6
    DT = slice(7, 10)

    def tf(self, k: int) -> slice:
        """Vector-part slice of the k-th marker's ``t_LF``."""
        return slice(10 + 3 * k, 13 + 3 * k)

    # tangent offsets = vector offsets + 3 (the rotation comes first)
    @staticmethod
    def tangent(vector_index: int | slice) -> int | slice:
        if isinstance(vector_index, slice):
            return slice(vector_index.start + 3, vector_index.stop + 3)
        return vector_index + 3

    @property
    def noise_dim(self) -> int:
        """Process noise: theta(3), v(3), p(3), l(1), dt(3), tf(3m) [, b_g(3), b_a(3)] [, tau(1)] [, s(m)]."""
        return 3 + self.scale_start + self.scales


@dataclass(frozen=True)
class ProcessNoise:
    """Continuous-time densities: gyro (rad/s/sqrt(Hz)), accel (m/s^2/sqrt(Hz)), rope length,
    lever-arm misalignment and marker-position random walks (m/sqrt(s)), camera time-offset random
    walk ``clock`` (s/sqrt(s)); the radius scales' Gauss-Markov sigma ``scale_sigma`` (relative, the
    stationary level) and correlation time ``scale_time`` (s)."""

    gyro: float
    accel: float
    rope: float
    dt: float
    tf: float
    gyro_bias: float = 0.0
    accel_bias: float = 0.0
    clock: float = 0.0
    scale_sigma: float = 0.0
    scale_time: float = 1.0

    def scale_decay(self, T: float) -> float:
        """``phi = exp(-T / scale_time)`` of the radius scales over ``T`` s."""
        return float(np.exp(-max(T, 0.0) / max(self.scale_time, 1e-9)))

    def variances(self, layout: StateLayout, T: float) -> np.ndarray:
        """Variances (the diagonal) of the discrete process noise over ``T`` s (module docstring)."""
        m = len(layout.marker_ids)
        parts = [
            np.full(3, self.gyro**2),
            np.full(3, self.accel**2),
            np.full(3, self.accel**2 * T * T / 12.0),
            [self.rope**2],
            np.full(3, self.dt**2),
            np.full(3 * m, self.tf**2),
        ]
        if layout.imu_bias:
            parts += [np.full(3, self.gyro_bias**2), np.full(3, self.accel_bias**2)]
        if layout.clock:
            parts += [[self.clock**2]]
        walks = np.concatenate(parts) * T
        if layout.radius_scale:  # not a density: the stationary process's variance over T
            phi = self.scale_decay(T)
            walks = np.concatenate([walks, np.full(layout.scales, self.scale_sigma**2 * (1.0 - phi * phi))])
        return np.maximum(walks, 1e-30)

    def covariance(self, layout: StateLayout, T: float) -> np.ndarray:
        """Diagonal discrete process-noise covariance matrix over ``T`` s."""
        return np.diag(self.variances(layout, T))


@dataclass
class Preintegrated:
    """IMU increments over consecutive epoch intervals: ``dR`` (K, 3, 3), ``dv`` (K, 3), ``dp`` (K, 3),
    interval lengths ``T`` (K,) (s)."""

    dR: np.ndarray
    dv: np.ndarray
    dp: np.ndarray
    T: np.ndarray
    bridged: np.ndarray | None = None  # (K,) bool: the interval lies (partly) in an IMU gap


def epoch_increments(imu: ImuSeries, epochs: np.ndarray, max_gap: float = np.inf) -> Preintegrated:
    """Zero-order-hold IMU increments between consecutive ``epochs`` (sorted, s), vectorized over
    intervals. The sample in force at a time is the last one at or before it (the first before the
    IMU starts). Inside an IMU gap (samples more than ``max_gap`` s apart) holding the last sample's
    rate would spin the bird on for the whole gap: the rate is taken as zero there and the interval
    is marked ``bridged``, so the filter propagates with its gap noise and leans on vision and the
    AHRS until the IMU returns."""
    epochs = np.asarray(epochs, dtype=float)
    inside = imu.t[(imu.t > epochs[0]) & (imu.t < epochs[-1])]
    breaks = np.union1d(epochs, inside)
    start, dt = breaks[:-1], np.diff(breaks)
    sample = np.clip(np.searchsorted(imu.t, start, side="right") - 1, 0, len(imu.t) - 1)
    interval = np.searchsorted(epochs, start, side="right") - 1
    K = len(epochs) - 1
    counts = np.bincount(interval, minlength=K)
    M = int(counts.max()) if len(counts) else 0
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(start)) - first[interval]
    D = np.zeros((K, M))
    W = np.zeros((K, M, 3))
    A = np.zeros((K, M, 3))
    D[interval, slot] = dt
    W[interval, slot] = imu.gyro[sample]
    A[interval, slot] = imu.accel[sample]
    hold = np.diff(imu.t, append=np.inf)[sample]
    in_gap = (hold > max_gap) & (start >= imu.t[sample]) & (start < imu.t[-1])
    W[interval[in_gap], slot[in_gap]] = 0.0
    bridged = np.bincount(interval[in_gap], minlength=K).astype(bool) if K else np.zeros(0, dtype=bool)
    dR = np.tile(np.eye(3), (K, 1, 1))
    dv = np.zeros((K, 3))
    dp = np.zeros((K, 3))
    for j in range(M):
        h = D[:, j]
        acc = np.einsum("kij,kj->ki", dR, A[:, j])
        dp += dv * h[:, None] + 0.5 * acc * (h * h)[:, None]
        dv += acc * h[:, None]
        dR = dR @ so3.exp(W[:, j] * h[:, None])
    return Preintegrated(dR, dv, dp, np.diff(epochs), bridged)


def process(points: SigmaBatch, noise: np.ndarray, layout: StateLayout, dR: np.ndarray, dv: np.ndarray,
            dp: np.ndarray, T: float, decay: float | None = None) -> SigmaBatch:
    """Vectorized discrete process model of the module docstring for one interval (``decay`` the
    radius scales' ``phi`` over it, :meth:`ProcessNoise.scale_decay`; None: they walk). With IMU bias
    states the increments are corrected to first order for each point's biases (constant over the
    interval): ``dR exp(-b_g T)``, ``dv - dR_mid b_a T``, ``dp - dR_mid b_a T^2 / 2`` with ``dR_mid``
    approximated by ``I`` (errors of order ``|w| T |b| T``, negligible for T <= 50 ms)."""
    R = np.ascontiguousarray(points.rotations[:, 0], dtype=float)
    x = np.ascontiguousarray(points.vector, dtype=float)
    if layout.imu_bias:
        b = layout.bias
        b_g, b_a = x[:, b : b + 3], x[:, b + 3 : b + 6]
        dR = dR[None] @ so3.exp(-b_g * T)
        dv = dv[None] - b_a * T
        dp = dp[None] - 0.5 * b_a * T * T
    # One increment for every point, or per point (with biases): (S or 1, 3, 3), (S or 1, 3).
    dR, dv, dp = (np.ascontiguousarray(np.reshape(a, (-1,) + np.shape(a)[-k:]), dtype=float) for a, k in ((dR, 2), (dv, 1), (dp, 1)))
    new_R, out = _process_kernel(R, x, np.ascontiguousarray(noise, dtype=float), dR, dv, dp, float(T), GRAVITY)
    if layout.radius_scale and decay is not None:  # the kernel added the noise as a walk: s' = phi s + n
        scales = slice(layout.scale_start, layout.scale_start + layout.scales)
        out[:, scales] -= (1.0 - decay) * x[:, scales]
    return SigmaBatch(new_R[:, None], out)


@njit(cache=True)
def _process_kernel(R, x, noise, dR, dv, dp, T, gravity):
    """The discrete process model of :func:`process` per sigma point, compiled (numpy's per-call
    overhead on a few dozen points was the largest part of the filter's propagation):
    ``R' = R dR exp(n_theta)`` (exp only for points with gyro noise), ``v' = v + g T + R dv + R dR n_v``,
    ``p' = p + v T + g T^2 / 2 + R dp + R dR (n_v T / 2 + n_p)``, the rest plus its noise."""
    S, m = x.shape
    new_R = np.empty((S, 3, 3))
    out = x.copy()
    RdR = np.empty((3, 3))
    E = np.empty((3, 3))
    for i in range(S):
        j = i if dR.shape[0] > 1 else 0
        for a in range(3):
            for b in range(3):
                RdR[a, b] = R[i, a, 0] * dR[j, 0, b] + R[i, a, 1] * dR[j, 1, b] + R[i, a, 2] * dR[j, 2, b]
        if noise[i, 0] != 0.0 or noise[i, 1] != 0.0 or noise[i, 2] != 0.0:  # only gyro-noise sigma points turn
            exp_into(noise[i, 0], noise[i, 1], noise[i, 2], E)
            for a in range(3):
                for b in range(3):
                    new_R[i, a, b] = RdR[a, 0] * E[0, b] + RdR[a, 1] * E[1, b] + RdR[a, 2] * E[2, b]
        else:
            new_R[i] = RdR
        jv = i if dv.shape[0] > 1 else 0
        jp = i if dp.shape[0] > 1 else 0
        for a in range(3):
            increment_v = R[i, a, 0] * dv[jv, 0] + R[i, a, 1] * dv[jv, 1] + R[i, a, 2] * dv[jv, 2]
            increment_p = R[i, a, 0] * dp[jp, 0] + R[i, a, 1] * dp[jp, 1] + R[i, a, 2] * dp[jp, 2]
            kick_v = RdR[a, 0] * noise[i, 3] + RdR[a, 1] * noise[i, 4] + RdR[a, 2] * noise[i, 5]
            kick_p = (RdR[a, 0] * (0.5 * T * noise[i, 3] + noise[i, 6]) + RdR[a, 1] * (0.5 * T * noise[i, 4] + noise[i, 7])
                      + RdR[a, 2] * (0.5 * T * noise[i, 5] + noise[i, 8]))
            v = x[i, 3 + a]
            out[i, 3 + a] = v + gravity[a] * T + increment_v + kick_v
            out[i, a] = x[i, a] + v * T + 0.5 * gravity[a] * T * T + increment_p + kick_p
        for k in range(6, m):
            out[i, k] += noise[i, k + 3]
    return new_R, out


def fiducial_model(points: SigmaBatch, noise: np.ndarray, k: int, R_CG: np.ndarray, t_CB: np.ndarray,
                   p_B: np.ndarray) -> np.ndarray:
    """Paper's y_p for the k-th marker over a sigma batch, plus additive noise: (S, 3)."""
    R = points.rotations[:, 0]
    x = points.vector
    tf = x[:, 10 + 3 * k : 13 + 3 * k]
    p_F = x[:, 0:3] + (R @ tf[:, :, None])[:, :, 0]
    return (p_F - p_B) @ R_CG.T + t_CB + x[:, 7:10] + noise


def rope_model(points: SigmaBatch, noise: np.ndarray, p_A: np.ndarray) -> np.ndarray:
    """Virtual rope measurement ``|p_L - p_A| - l`` plus noise: (S, 1)."""
    x = points.vector
    return (np.linalg.norm(x[:, 0:3] - p_A, axis=1) - x[:, 6])[:, None] + noise


def ahrs_model(points: SigmaBatch, noise: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """Paper's ``y_R = log(R_bar^T R_GL)`` plus noise: (S, 3)."""
    return ahrs.ukf_ahrs(points.rotations[:, 0], R_ref) + noise


@dataclass(frozen=True)
class ClockGeometry:
    """What a frame's fixes need beyond :func:`frame_model`'s arguments when the time offset is a
    state: its vector index ``tau``, the gyro rate in force at the epoch (rad/s), and per fix the
    camera's angular rate in C (n,3) and the UAV's velocity (n,3)."""

    tau: int
    gyro: np.ndarray
    omega_C: np.ndarray
    v_B: np.ndarray


def frame_model(points: SigmaBatch, noise: np.ndarray, slots: np.ndarray, delta: np.ndarray, E: np.ndarray,
                accel: np.ndarray, R_CG: np.ndarray, t_CB: np.ndarray, p_B: np.ndarray,
                p_A: np.ndarray | None, clock: ClockGeometry | None = None, scale: int = -1) -> np.ndarray:
    """Stacked measurement of one frame over a sigma batch: each fix ``i`` (marker slot ``slots[i]``)
    at its rolling-shutter exposure time ``t + delta_i``, then the rope at ``t`` when ``p_A`` is given.

    The state at the epoch ``t`` is carried to ``t + delta`` with the IMU in force at ``t``:
    ``R(t+d) = R E`` with ``E = exp(gyro d)``, ``p(t+d) = p + v d + (R a + g) d^2 / 2`` (exact for the
    zero-order-hold IMU; ``|d|`` is at most half the readout time). ``R_CG`` (n,3,3) and ``p_B`` (n,3)
    are the master's camera rotation and position at each fix's time. Returns (S, 3n [+1]). The fixes
    are :func:`fgloc.estimation.measurements.fiducial.fix_point_into` (or ``fix_at_offset_point_into``
    with the time-offset state) and the rope :func:`fgloc.estimation.measurements.rope.rope_point`,
    per point in one compiled loop. ``scale`` >= 0: the vector index of the first radius scale
    (:attr:`StateLayout.scale_start`); each fix is then ``(1 + s_slot)`` times the model's."""
    rotations = np.ascontiguousarray(points.rotations, dtype=float)
    x = np.ascontiguousarray(points.vector, dtype=float)
    slots = np.asarray(slots, dtype=np.int64)
    rope_point = _NO_POINT if p_A is None else np.asarray(p_A, dtype=float)
    if clock is None:
        return _frame_kernel(rotations, x, np.ascontiguousarray(noise, dtype=float), slots, delta, E, accel, R_CG, t_CB, p_B,
                             rope_point, p_A is not None, -1, _NO_POINT, _NO_POINTS, _NO_POINTS, GRAVITY, scale)
    return _frame_kernel(rotations, x, np.ascontiguousarray(noise, dtype=float), slots, delta, E, accel, R_CG, t_CB, p_B,
                         rope_point, p_A is not None, clock.tau, clock.gyro, clock.omega_C, clock.v_B, GRAVITY, scale)


_NO_POINT = np.zeros(3)
_NO_POINTS = np.zeros((0, 3))


@njit(cache=True)
def _frame_kernel(rotations, x, noise, slots, delta, E, accel, R_CG, t_CB, p_B, p_A, has_rope, tau, gyro, omega_C, v_B, gravity, scale):
    """:func:`frame_model` per sigma point (``tau`` < 0: no time-offset state; ``scale`` < 0: no
    radius scales)."""
    S, n = x.shape[0], slots.shape[0]
    m = 3 * n + (1 if has_rope else 0)
    out = np.empty((S, m))
    acc = np.empty(3)
    scratch = np.empty((3, 3))
    for i in range(S):
        R = rotations[i, 0]
        for a in range(3):
            acc[a] = (R[a, 0] * accel[0] + R[a, 1] * accel[1] + R[a, 2] * accel[2]) + gravity[a]
        p, v, dt = x[i, 0:3], x[i, 3:6], x[i, 7:10]
        for f in range(n):
            k = 10 + 3 * slots[f]
            if tau >= 0:
                fiducial.fix_at_offset_point_into(R, p, v, dt, x[i, k : k + 3], x[i, tau], delta[f], gyro, acc, R_CG[f], t_CB,
                                                  p_B[f], omega_C[f], v_B[f], scratch, out[i, 3 * f : 3 * f + 3])
            else:
                fiducial.fix_point_into(R, p, v, dt, x[i, k : k + 3], delta[f], E[f], acc, R_CG[f], t_CB, p_B[f],
                                        out[i, 3 * f : 3 * f + 3])
            if scale >= 0:
                grow = 1.0 + x[i, scale + slots[f]]
                for c in range(3):
                    out[i, 3 * f + c] *= grow
        if has_rope:
            out[i, 3 * n] = rope.rope_point(p, x[i, 6], p_A)
        for c in range(m):
            out[i, c] += noise[i, c]
    return out
