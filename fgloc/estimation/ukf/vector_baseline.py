"""Baseline the paper argues against: the same filter with the attitude as an additive quaternion.

Everything but the attitude parametrization is shared with :mod:`fgloc.estimation.ukf.filter` (schedule,
initialization, measurement models, noise, gating, output). The state is the plain vector
``x = [q(4), p, v, l, dt, tf_1..m]`` in R^(14 + 3m), filtered by filterpy's
``UnscentedKalmanFilter`` with ``MerweScaledSigmaPoints``: sigma points are ``x +- columns`` (a
perturbed quaternion is not a rotation until re-normalized), the mean is the weighted arithmetic
mean (re-normalized afterwards), process noise is additive (gyro noise mapped to quaternion
rates, ``Q_q = T s_g^2 / 4 Xi Xi^T``), and the 4x4 quaternion covariance is singular along ``q``
(a small jitter keeps the Cholesky factor alive). filterpy's update reuses the prediction's sigma
points; here they are redrawn before every update so that sequential updates see the current
posterior, as in the manifold filter.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from filterpy.kalman.unscented_transform import unscented_transform

from fgloc.base.flight import Flight
from fgloc.base.geometry.so3 import matrix_to_quaternion, quaternion_to_matrix
from fgloc.estimation.ukf.core import Diagnostics, SigmaBatch, robust_cholesky
from fgloc.estimation.ukf.filter import (
    FilterMethod,
    FilterOptions,
    FilterResult,
    MeasurementKind,
    _Gate,
    _Tally,
    ahrs_covariance,
    consider_covariance,
    frame_blocks,
    initial_state,
    prepare,
    process_noise,
    trajectory_from_samples,
)
from fgloc.estimation.ukf.slung_load import GRAVITY, StateLayout, ahrs_model, frame_model

_JITTER = 1e-12


def xi_matrix(q: np.ndarray) -> np.ndarray:
    """``Xi(q)`` (4x3) with ``dq/dt = Xi(q) omega / 2`` for a Hamilton quaternion and body rate."""
    w, x, y, z = q
    return np.array([[-x, -y, -z], [w, -z, y], [z, w, -x], [-y, x, w]])


def _normalized(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit quaternion with ``qw >= 0`` and the covariance that goes with it (symmetrized).

    ``q`` and ``-q`` are the same rotation, but the flip is the linear map ``x -> D x`` with
    ``D = diag(-I_4, I)``: the covariance must become ``D P D`` (the cross-covariances of ``q`` with
    everything else change sign). Flipping the mean alone (as before) silently inverts every
    attitude-position/velocity/marker correlation each time the bird's heading crosses 180 deg
    (``qw`` through 0), after which one frame update drove the heading sigma from 0.8 to 0.03 deg
    with the error unchanged (flight3 seed 3, t = 0.75 s)."""
    out = x.copy()
    q = out[:4] / np.linalg.norm(out[:4])
    P = 0.5 * (P + P.T)
    if q[0] < 0.0:
        q = -q
        P = P.copy()
        P[:4, 4:] *= -1.0
        P[4:, :4] *= -1.0
    out[:4] = q
    return out, P


def _batch(x: np.ndarray) -> SigmaBatch:
    """One vector state as a one-point batch of the manifold layout (for the shared models)."""
    R = quaternion_to_matrix(x[:4])
    return SigmaBatch(R[None, None], x[None, 4:])


def _robust_sqrt(diagnostics: Diagnostics) -> Callable[[np.ndarray], np.ndarray]:
    """Upper factor ``U`` with ``U^T U = P`` (filterpy's convention), repaired when needed."""
    return lambda P: robust_cholesky(P + _JITTER * np.eye(len(P)), diagnostics, "vector baseline").T


def run_vector_filter(flight: Flight, options: FilterOptions = FilterOptions(),
                      progress: Callable[[float], None] | None = None) -> FilterResult:
    """The additive-quaternion UKF (filterpy) on the same schedule and measurements as
    :func:`fgloc.estimation.ukf.filter.run_manifold_filter`."""
    started = time.perf_counter()
    fixes, schedule = prepare(flight, options)
    layout = StateLayout(flight.config.marker_ids)
    noise = process_noise(flight, options)
    mean0, P0 = initial_state(flight, schedule, layout, options)
    q0 = matrix_to_quaternion(mean0.rotations[0])
    n_vec = layout.space.n_vec
    dim_x = 4 + n_vec
    # Tangent (theta, vector) -> (q, vector): dq = Xi(q) dtheta / 2.
    J0 = np.zeros((dim_x, layout.dim))
    J0[:4, :3] = 0.5 * xi_matrix(q0)
    J0[4:, 3:] = np.eye(n_vec)
    diagnostics = Diagnostics()
    u = options.unscented
    points = MerweScaledSigmaPoints(dim_x, alpha=u.alpha, beta=u.beta, kappa=u.kappa, sqrt_method=_robust_sqrt(diagnostics))

    def fx(x: np.ndarray, dt: float, dR=None, dv=None, dp=None) -> np.ndarray:
        q = x[:4] / np.linalg.norm(x[:4])
        R = quaternion_to_matrix(q)
        out = x.copy()
        out[:4] = matrix_to_quaternion(R @ dR)
        if out[:4] @ q < 0.0:
            out[:4] = -out[:4]  # stay on the sigma point's hemisphere: the mean is arithmetic
        v = x[7:10]
        out[7:10] = v + GRAVITY * dt + R @ dv
        out[4:7] = x[4:7] + v * dt + 0.5 * GRAVITY * dt * dt + R @ dp
        return out

    ukf = UnscentedKalmanFilter(dim_x=dim_x, dim_z=3, dt=0.0, hx=lambda x: x[4:7], fx=fx, points=points)
    ukf.x = np.concatenate([q0, mean0.vector])
    ukf.P = J0 @ P0 @ J0.T + _JITTER * np.eye(dim_x)

    def process_covariance(q: np.ndarray, T: float) -> np.ndarray:
        Q = np.zeros((dim_x, dim_x))
        Xi = xi_matrix(q)
        Q[:4, :4] = 0.25 * noise.gyro**2 * T * (Xi @ Xi.T)
        a2 = noise.accel**2
        Q[4:7, 4:7] = a2 * T**3 / 3.0 * np.eye(3)
        Q[7:10, 7:10] = a2 * T * np.eye(3)
        Q[4:7, 7:10] = Q[7:10, 4:7] = a2 * T * T / 2.0 * np.eye(3)
        Q[10, 10] = noise.rope**2 * T
        Q[11:14, 11:14] = noise.dt**2 * T * np.eye(3)
        Q[14:, 14:] = noise.tf**2 * T * np.eye(dim_x - 14)
        return Q + _JITTER * np.eye(dim_x)

    def gated_update(hx: Callable[[np.ndarray], np.ndarray], z: np.ndarray, R: np.ndarray,
                     blocks: list[np.ndarray], gates: list[float | None]):
        """Redraw sigma points, gate blocks on their marginal NIS, update with the rest."""
        ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)
        sigmas_h = np.atleast_2d([hx(s) for s in ukf.sigmas_f])
        zp, S = unscented_transform(sigmas_h, points.Wm, points.Wc, R)
        nu = z - zp
        nis_list, rejected_list = [], []
        keep = np.zeros(len(z), bool)
        for index, threshold in zip(blocks, gates):
            value = float(nu[index] @ np.linalg.solve(S[np.ix_(index, index)], nu[index]))
            rejected = threshold is not None and not value <= threshold
            nis_list.append(value)
            rejected_list.append(rejected)
            keep[index] = not rejected
        if keep.any():
            sel = np.flatnonzero(keep)
            ukf._dim_z = len(sel)
            ukf.update(z[sel], R=R[np.ix_(sel, sel)], hx=lambda x: hx(x)[sel])
            ukf.x, ukf.P = _normalized(ukf.x, ukf.P)
        return nis_list, rejected_list, bool(keep.any())

    gate = _Gate(options)
    tally = _Tally(gate)
    n_out = len(schedule.output_t)
    out_R = np.zeros((n_out, 3, 3))
    out_x = np.zeros((n_out, n_vec))
    out_P = np.zeros((n_out, layout.dim, layout.dim))
    pre = schedule.preintegrated
    t_CB = schedule.fix_t_CB[0]
    n_epochs = len(schedule.epochs)
    report_every = max(1, n_epochs // 200)
    for e in range(n_epochs):
        if e > 0:
            T = float(pre.T[e - 1])
            ukf.Q = process_covariance(ukf.x[:4] / np.linalg.norm(ukf.x[:4]), T)
            ukf.predict(dt=T, dR=pre.dR[e - 1], dv=pre.dv[e - 1], dp=pre.dp[e - 1])
            ukf.x, ukf.P = _normalized(ukf.x, ukf.P)
        t = float(schedule.epochs[e])
        for action in schedule.actions[e]:
            if action.kind == "output":
                q = ukf.x[:4] / np.linalg.norm(ukf.x[:4])
                out_R[action.index] = quaternion_to_matrix(q)
                out_x[action.index] = ukf.x[4:]
                J = np.zeros((layout.dim, dim_x))
                J[:3, :4] = 2.0 * xi_matrix(q).T  # dtheta = 2 Xi^T dq
                J[3:, 4:] = np.eye(n_vec)
                out_P[action.index] = J @ ukf.P @ J.T
            elif action.kind == "frame":
                group = schedule.groups[action.index]
                frame = frame_blocks(schedule, group, ukf.x[7:10], ukf.x[4:7], options, gate)
                zero = np.zeros((1, len(frame.y)))
                hx = lambda x, g=group, R_CG=frame.R_CG, p_B=frame.p_B: frame_model(  # noqa: E731
                    _batch(x), zero, g.slots, g.delta, g.E, g.accel, R_CG, t_CB, p_B, g.p_A)[0]
                nis_list, rejected_list, accepted = gated_update(hx, frame.y, frame.R, frame.blocks, frame.gates)
                for stream, kind, nis, rejected in zip(frame.streams, frame.kinds, nis_list, rejected_list):
                    tally.record(t, stream, kind.value, nis, rejected, accepted)
            else:
                R_ref = schedule.ahrs_R[action.index]
                zero = np.zeros((1, 3))
                hx = lambda x, R_ref=R_ref: ahrs_model(_batch(x), zero, R_ref)[0]  # noqa: E731
                R = ahrs_covariance(flight, R_ref, options)
                nis_list, rejected_list, accepted = gated_update(hx, np.zeros(3), R, [np.arange(3)], [gate.threshold("ahrs", 3)])
                tally.record(t, "ahrs", MeasurementKind.AHRS.value, nis_list[0], rejected_list[0], accepted)
        if not np.all(np.isfinite(ukf.x)) or not np.all(np.isfinite(ukf.P)):
            from fgloc.base.errors import EstimationError

            raise EstimationError(f"vector baseline diverged at t = {t:.2f} s")
        if progress is not None and (e % report_every == 0 or e == n_epochs - 1):
            progress((e + 1) / n_epochs)
    consider = consider_covariance(flight, schedule.output_t, out_x[:, 0:3]) if options.master_consider else None
    trajectory, P_pos = trajectory_from_samples(flight, schedule.output_t, out_R, out_x, out_P, consider)
    return FilterResult(
        trajectory=trajectory, method=FilterMethod.UKF_VECTOR, used=tally.used, gated=tally.gated, forced=tally.forced,
        runtime=time.perf_counter() - started, position_covariance=P_pos, diagnostics=diagnostics,
        edge_noise_px=fixes[0].edge_noise_px, updates=tally.updates,
    )
