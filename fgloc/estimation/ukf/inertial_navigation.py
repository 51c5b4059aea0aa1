"""UKF-M's inertial-navigation problem as a model of fgloc's generic filter (one file of functions).

The peer's example (Brossard, Barrau, Bonnabel, "A Code for Unscented Kalman Filtering on
Manifolds (UKF-M)", ICRA 2020): state ``chi = (C, v, p)``, ``C`` in SO(3) body to world, flat Earth,
IMU input ``(gyro, acc)`` with noise ``w = (w_g, w_a) ~ N(0, Q)``; observations of known landmarks
in the body frame with additive noise ``~ N(0, R)``. It is here to check the filter against the
reference code on a problem that code was written for (``benchmarks/peer_ukfm.py``).

Conventions. The peer's retraction is ``phi(chi, xi) = (Exp(xi_R) C, v + xi_v, p + xi_p)`` (error on
the left); fgloc's generic filter retracts ``R exp(xi_R)`` (on the right). Carrying ``R = C^T``
makes them the same map with the rotation part negated: ``(Exp(xi) C)^T = C^T Exp(-xi)``. With
``D = diag(-I3, I6)`` a peer covariance ``P`` is ``D P D`` here, whose Cholesky factor is ``D L D``:
the sigma sets coincide as sets, so both filters draw the same points. The fgloc state's vector
part is ``[v, p]``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from fgloc.base.geometry import so3
from fgloc.estimation.ukf.core import ProductSpace, SigmaBatch, State, UnscentedFilter, UnscentedParameters

SPACE = ProductSpace(1, 6)
_SIGN = np.r_[-np.ones(3), np.ones(6)]  # the diagonal of D


@dataclass(frozen=True)
class Problem:
    """One run of the peer's problem: inputs ``gyro``, ``acc`` (N-1, 3) [rad/s, m/s^2], observations
    ``ys`` (K, 3L) at the steps where ``one_hot_ys`` (N,) is 1, noise ``Q`` (6, 6), ``R`` (3L, 3L),
    initial estimate ``Rot0``, ``v0``, ``p0`` with covariance ``P0`` (peer convention), step ``dt``
    [s], gravity ``g`` (3,) [m/s^2], ``landmarks`` (L, 3) [m] in the world frame."""

    gyro: np.ndarray
    acc: np.ndarray
    ys: np.ndarray
    one_hot_ys: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P0: np.ndarray
    Rot0: np.ndarray
    v0: np.ndarray
    p0: np.ndarray
    dt: float
    g: np.ndarray
    landmarks: np.ndarray
    alpha: tuple[float, float, float]

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> "Problem":
        """From the fields of the peer's ``seed<s>.npz`` (an ``np.load`` result or any mapping)."""
        get = lambda k: np.asarray(arrays[k], dtype=float)  # noqa: E731
        return cls(get("gyro"), get("acc"), get("ys"), np.asarray(arrays["one_hot_ys"]).astype(int), get("Q"),
                   get("R"), get("P0"), get("Rot0"), get("v0"), get("p0"), float(arrays["dt"]), get("g"),
                   get("ldks"), tuple(float(a) for a in np.asarray(arrays["alpha"]).ravel()))

    @property
    def steps(self) -> int:
        return len(self.gyro) + 1


def state(C: np.ndarray, v: np.ndarray, p: np.ndarray) -> State:
    """The fgloc state of ``(C, v, p)``: rotation ``C^T``, vector ``[v, p]``."""
    return State(np.asarray(C, dtype=float).T[None].copy(), np.concatenate([v, p]).astype(float))


def unpack(x: State) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(C, v, p)`` of an fgloc state."""
    return x.rotations[0].T.copy(), x.vector[:3].copy(), x.vector[3:].copy()


def covariance_to_peer(P: np.ndarray) -> np.ndarray:
    """fgloc tangent covariance to the peer's (``D P D``; its own inverse)."""
    return P * np.outer(_SIGN, _SIGN)


def propagate(points: SigmaBatch, noise: np.ndarray, gyro: np.ndarray, acc: np.ndarray, dt: float,
              g: np.ndarray) -> SigmaBatch:
    """``a = C (acc + w_a) + g``, ``C' = C Exp((gyro + w_g) dt)``, ``v' = v + a dt``,
    ``p' = p + v dt + a dt^2 / 2`` over (S,) sigma points with (S, 6) noise ``[w_g, w_a]``."""
    R = points.rotations[:, 0]  # C^T
    a = np.einsum("sji,sj->si", R, acc[None] + noise[:, 3:]) + g
    R_new = np.swapaxes(so3.exp((gyro[None] + noise[:, :3]) * dt), -1, -2) @ R
    v, p = points.vector[:, :3], points.vector[:, 3:]
    vector = np.concatenate([v + a * dt, p + v * dt + 0.5 * a * dt * dt], axis=1)
    return SigmaBatch(R_new[:, None], vector)


def observe(points: SigmaBatch, noise: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """Landmarks in the body frame, stacked: ``[C^T (l_i - p)]_i + noise``, (S, 3L)."""
    R = points.rotations[:, 0]
    p = points.vector[:, 3:]
    seen = np.einsum("sij,slj->sli", R, landmarks[None] - p[:, None])
    return seen.reshape(len(p), -1) + noise


@dataclass(frozen=True)
class Replay:
    """Estimates at every step in the peer's convention: ``Rots`` (N, 3, 3), ``vs``, ``ps`` (N, 3),
    ``Ps`` (N, 9, 9), and the wall-clock ``seconds_per_step`` of the filter loop."""

    Rots: np.ndarray
    vs: np.ndarray
    ps: np.ndarray
    Ps: np.ndarray
    seconds_per_step: float


def replay(problem: Problem, parameters: UnscentedParameters, steps: int | None = None) -> Replay:
    """Run fgloc's filter over the peer's data as UKF-M's script does: the estimate at step 0 is the
    initial one; at step n >= 1 propagate with input n-1, then update with the observation of step n
    if there is one (row ``cumsum(one_hot_ys)[n] - 1`` of ``ys``). ``steps`` cuts the run."""
    N = problem.steps if steps is None else min(steps, problem.steps)
    ukf = UnscentedFilter(SPACE, parameters)
    x = state(problem.Rot0, problem.v0, problem.p0)
    P = covariance_to_peer(problem.P0)
    rows = np.cumsum(problem.one_hot_ys) - 1
    Rots, vs, ps, Ps = np.empty((N, 3, 3)), np.empty((N, 3)), np.empty((N, 3)), np.empty((N, 9, 9))
    Rots[0], vs[0], ps[0] = unpack(x)
    Ps[0] = covariance_to_peer(P)
    h = lambda pts, v: observe(pts, v, problem.landmarks)  # noqa: E731
    start = time.perf_counter()
    for n in range(1, N):
        gyro, acc = problem.gyro[n - 1], problem.acc[n - 1]
        x, P = ukf.propagate(x, P, lambda pts, w: propagate(pts, w, gyro, acc, problem.dt, problem.g), problem.Q)
        if problem.one_hot_ys[n]:
            x, P, _ = ukf.update(x, P, h, problem.ys[rows[n]], problem.R)
        Rots[n], vs[n], ps[n] = unpack(x)
        Ps[n] = covariance_to_peer(P)
    elapsed = time.perf_counter() - start
    return Replay(Rots, vs, ps, Ps, elapsed / max(N - 1, 1))


def peer_error(Rots_hat: np.ndarray, vs_hat: np.ndarray, ps_hat: np.ndarray, Rots: np.ndarray, vs: np.ndarray,
               ps: np.ndarray) -> np.ndarray:
    """The peer's error ``phi^-1(chi_hat, chi) = (Log(C C_hat^T), v - v_hat, p - p_hat)``, (N, 9)."""
    rotation = so3.log(Rots @ np.swapaxes(Rots_hat, -1, -2))
    return np.concatenate([rotation, vs - vs_hat, ps - ps_hat], axis=1)


def relative_differences(run: Replay, Rots: np.ndarray, vs: np.ndarray, ps: np.ndarray,
                         Ps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per step, against another filter's estimates (UKF-M's ``hRots, hvs, hps, hPs``, cut to the
    run's length): ``|s - s_ref| / |s_ref|`` with ``s = (C flattened, v, p)``, and
    ``|P - P_ref|_F / |P_ref|_F``."""
    N = len(run.vs)
    s = np.concatenate([run.Rots.reshape(N, -1), run.vs, run.ps], axis=1)
    s_ref = np.concatenate([Rots[:N].reshape(N, -1), vs[:N], ps[:N]], axis=1)
    state_diff = np.linalg.norm(s - s_ref, axis=1) / np.linalg.norm(s_ref, axis=1)
    cov_diff = np.linalg.norm(run.Ps - Ps[:N], axis=(1, 2)) / np.linalg.norm(Ps[:N], axis=(1, 2))
    return state_diff, cov_diff


@dataclass(frozen=True)
class Consistency:
    """Errors of a run against the truth in the peer's error (:func:`peer_error`): NEES per axis of
    attitude and position (``e^T P^-1 e / 3`` of each block, averaged over the steps; 1 for a
    consistent filter) and the RMSE over the steps of the attitude error angle [deg] and of the 3D
    position error [m]."""

    nees_attitude: float
    nees_position: float
    rmse_attitude_deg: float
    rmse_position_m: float


def consistency(Rots_hat: np.ndarray, vs_hat: np.ndarray, ps_hat: np.ndarray, Ps: np.ndarray, Rots: np.ndarray,
                vs: np.ndarray, ps: np.ndarray) -> Consistency:
    """:class:`Consistency` of estimates ``(Rots_hat, vs_hat, ps_hat)`` with peer-convention
    covariances ``Ps`` against the truth ``(Rots, vs, ps)`` (all cut to the estimates' length)."""
    N = len(vs_hat)
    e = peer_error(Rots_hat, vs_hat, ps_hat, Rots[:N], vs[:N], ps[:N])

    def nees(block: slice) -> float:
        eb = e[:, block]
        return float(np.mean(np.einsum("ni,ni->n", eb, np.linalg.solve(Ps[:, block, block], eb[..., None])[..., 0])) / 3.0)

    return Consistency(nees(slice(0, 3)), nees(slice(6, 9)),
                       float(np.degrees(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1))))),
                       float(np.sqrt(np.mean(np.sum(e[:, 6:] ** 2, axis=1)))))


def _quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of (w, x, y, z) quaternions."""
    w1, v1, w2, v2 = a[0], a[1:], b[0], b[1:]
    return np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])


def _rotation_quaternion(phi: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(phi))
    if angle < 1e-12:
        return np.concatenate([[1.0], 0.5 * phi])
    return np.concatenate([[np.cos(0.5 * angle)], np.sin(0.5 * angle) * phi / angle])


def _vector_fx(x: np.ndarray, dt: float, gyro: np.ndarray, acc: np.ndarray, g: np.ndarray) -> np.ndarray:
    """:func:`propagate` (noise free) on the additive-quaternion state ``[q(C), v, p]``."""
    from fgloc.base.geometry.so3 import quaternion_to_matrix

    q = x[:4] / np.linalg.norm(x[:4])
    a = quaternion_to_matrix(q) @ acc + g
    v, p = x[4:7], x[7:10]
    return np.concatenate([_quaternion_product(x[:4], _rotation_quaternion(gyro * dt)), v + a * dt, p + v * dt + 0.5 * a * dt * dt])


def replay_vector(problem: Problem, parameters: UnscentedParameters, steps: int | None = None) -> Replay:
    """The vector-space baseline on the same data (:mod:`fgloc.estimation.ukf.vector_baseline`'s
    formulation): filterpy's UKF on ``x = [q(C), v, p]`` with an additive quaternion, Merwe sigma
    points of ``parameters`` (alpha, beta, kappa), additive process noise mapped from the IMU's
    (``dq = Xi(q) w_g dt / 2``, ``dv = C w_a dt``, ``dp = C w_a dt^2 / 2``), the quaternion re-normalized
    after each step. The peer's left error relates to the body-frame one by ``xi = C theta``."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    from fgloc.base.geometry.so3 import matrix_to_quaternion, quaternion_to_matrix
    from fgloc.estimation.ukf.core import Diagnostics
    from fgloc.estimation.ukf.vector_baseline import _normalized, _robust_sqrt, xi_matrix

    def tangent_to_x(q: np.ndarray) -> np.ndarray:  # peer xi (9) -> x (10)
        J = np.zeros((10, 9))
        J[:4, :3] = 0.5 * xi_matrix(q) @ quaternion_to_matrix(q).T
        J[4:, 3:] = np.eye(6)
        return J

    def x_to_tangent(q: np.ndarray) -> np.ndarray:  # x (10) -> peer xi (9)
        J = np.zeros((9, 10))
        J[:3, :4] = quaternion_to_matrix(q) @ (2.0 * xi_matrix(q).T)
        J[3:, 4:] = np.eye(6)
        return J

    N = problem.steps if steps is None else min(steps, problem.steps)
    dt, g, landmarks = problem.dt, problem.g, problem.landmarks
    points = MerweScaledSigmaPoints(10, alpha=parameters.alpha, beta=parameters.beta, kappa=parameters.kappa,
                                    sqrt_method=_robust_sqrt(Diagnostics()))

    def hx(x: np.ndarray) -> np.ndarray:
        C = quaternion_to_matrix(x[:4] / np.linalg.norm(x[:4]))
        return ((landmarks - x[7:10]) @ C).ravel()  # rows C^T (l_i - p)

    ukf = UnscentedKalmanFilter(dim_x=10, dim_z=len(problem.R), dt=dt, hx=hx, fx=_vector_fx, points=points)
    q0 = matrix_to_quaternion(problem.Rot0)
    ukf.x = np.concatenate([q0, problem.v0, problem.p0])
    J0 = tangent_to_x(q0)
    ukf.P = J0 @ problem.P0 @ J0.T + 1e-12 * np.eye(10)
    ukf.R = problem.R
    rows = np.cumsum(problem.one_hot_ys) - 1
    Rots, vs, ps, Ps = np.empty((N, 3, 3)), np.empty((N, 3)), np.empty((N, 3)), np.empty((N, 9, 9))

    def record(n: int) -> None:
        q = ukf.x[:4] / np.linalg.norm(ukf.x[:4])
        Rots[n], vs[n], ps[n] = quaternion_to_matrix(q), ukf.x[4:7], ukf.x[7:10]
        T = x_to_tangent(q)
        Ps[n] = T @ ukf.P @ T.T

    record(0)
    start = time.perf_counter()
    for n in range(1, N):
        q = ukf.x[:4] / np.linalg.norm(ukf.x[:4])
        C = quaternion_to_matrix(q)
        G = np.zeros((10, 6))
        G[:4, :3] = 0.5 * xi_matrix(q) * dt
        G[4:7, 3:] = C * dt
        G[7:10, 3:] = 0.5 * C * dt * dt
        ukf.Q = G @ problem.Q @ G.T + 1e-12 * np.eye(10)
        ukf.predict(dt=dt, gyro=problem.gyro[n - 1], acc=problem.acc[n - 1], g=g)
        ukf.x, ukf.P = _normalized(ukf.x, ukf.P)
        if problem.one_hot_ys[n]:
            ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)  # redrawn about the current prior
            ukf.update(problem.ys[rows[n]])
            ukf.x, ukf.P = _normalized(ukf.x, ukf.P)
        record(n)
    elapsed = time.perf_counter() - start
    return Replay(Rots, vs, ps, Ps, elapsed / max(N - 1, 1))


def with_initial_error(problem: Problem, Rots0: np.ndarray, rotation: np.ndarray, sigma: float) -> Problem:
    """The same data started from another attitude: the estimate ``Exp(-rotation) C_true`` (so that
    the peer's error at step 0 is ``rotation`` [rad]) with attitude sigma ``sigma`` [rad] per axis."""
    P0 = problem.P0.copy()
    P0[:3, :3] = sigma**2 * np.eye(3)
    P0[:3, 3:] = P0[3:, :3] = 0.0
    from dataclasses import replace

    return replace(problem, Rot0=so3.exp(-np.asarray(rotation, float)) @ Rots0, P0=P0)
