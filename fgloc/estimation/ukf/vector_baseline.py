"""Baseline the paper argues against: the same filter with the attitude as an additive quaternion.

Everything but the attitude parametrization is shared with the manifold filter: it is the other driver
of the run loop (:mod:`fgloc.estimation.ukf.loop`: schedule, initialization, measurement models, noise,
gating, output). The state is the plain vector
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

from typing import Callable

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from filterpy.kalman.unscented_transform import unscented_transform

from fgloc.base.errors import EstimationError
from fgloc.base.flight import Flight
from fgloc.estimation.measurements import FiducialFix
from fgloc.base.geometry.so3 import matrix_to_quaternion, quaternion_to_matrix
from fgloc.estimation.ukf.core import Diagnostics, SigmaBatch, robust_cholesky
from fgloc.estimation.ukf.initialization import initial_state
from fgloc.estimation.ukf.loop import UpdateOutcome, run_loop
from fgloc.estimation.ukf.noise import gap_process_noise, process_noise
from fgloc.estimation.ukf.options import FilterMethod, FilterOptions, FilterResult
from fgloc.estimation.ukf.schedule import Schedule
from fgloc.estimation.ukf.slung_load import GRAVITY, ProcessNoise, StateLayout
from fgloc.estimation.ukf.updates import Update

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


class VectorDriver:
    """The additive-quaternion state ``x = [q, p, v, l, dt, tf...]`` in filterpy's
    ``UnscentedKalmanFilter``; read out in the manifold layout (``dtheta = 2 Xi^T dq``)."""

    def __init__(self, flight: Flight, schedule: Schedule, options: FilterOptions):
        if options.radius_scale_state is True:  # the default (None) leaves the baseline its state
            raise EstimationError("radius_scale_state: the vector baseline keeps the paper's state (use the UKF on Lie groups)")
        self.layout = layout = StateLayout(flight.config.marker_ids)
        self.noise = process_noise(flight, options)
        self.gap_noise = gap_process_noise(self.noise, options)
        mean0, P0 = initial_state(flight, schedule, layout, options)
        q0 = matrix_to_quaternion(mean0.rotations[0])
        self.n_vec = n_vec = layout.space.n_vec
        self.dim_x = dim_x = 4 + n_vec
        # Tangent (theta, vector) -> (q, vector): dq = Xi(q) dtheta / 2.
        J0 = np.zeros((dim_x, layout.dim))
        J0[:4, :3] = 0.5 * xi_matrix(q0)
        J0[4:, 3:] = np.eye(n_vec)
        self.diagnostics = Diagnostics()
        u = options.unscented
        self.points = MerweScaledSigmaPoints(dim_x, alpha=u.alpha, beta=u.beta, kappa=u.kappa,
                                             sqrt_method=_robust_sqrt(self.diagnostics))
        self.ukf = UnscentedKalmanFilter(dim_x=dim_x, dim_z=3, dt=0.0, hx=lambda x: x[4:7], fx=_fx, points=self.points)
        self.ukf.x = np.concatenate([q0, mean0.vector])
        self.ukf.P = J0 @ P0 @ J0.T + _JITTER * np.eye(dim_x)

    def process_covariance(self, q: np.ndarray, T: float, noise: ProcessNoise) -> np.ndarray:
        dim_x = self.dim_x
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

    def propagate(self, T: float, dR: np.ndarray, dv: np.ndarray, dp: np.ndarray, bridged: bool = False) -> None:
        ukf = self.ukf
        ukf.Q = self.process_covariance(ukf.x[:4] / np.linalg.norm(ukf.x[:4]), T, self.gap_noise if bridged else self.noise)
        ukf.predict(dt=T, dR=dR, dv=dv, dp=dp)
        ukf.x, ukf.P = _normalized(ukf.x, ukf.P)

    def vector(self) -> np.ndarray:
        return self.ukf.x[4:]

    def update(self, update: Update) -> UpdateOutcome:
        """Redraw sigma points, gate blocks on their marginal NIS, update with the rest."""
        ukf, points = self.ukf, self.points
        z, R = update.y, update.R
        blocks = [np.arange(len(z))] if update.blocks is None else update.blocks
        zero = np.zeros((1, len(z)))
        hx = lambda x: update.model(_batch(x), zero)[0]  # noqa: E731
        ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)
        sigmas_h = np.atleast_2d([hx(s) for s in ukf.sigmas_f])
        zp, S = unscented_transform(sigmas_h, points.Wm, points.Wc, R)
        nu = z - zp
        nis_list, rejected_list = [], []
        keep = np.zeros(len(z), bool)
        for index, threshold in zip(blocks, update.gates):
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
        return UpdateOutcome(nis_list, rejected_list, bool(keep.any()))

    def read_out(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = self.ukf.x
        q = x[:4] / np.linalg.norm(x[:4])
        J = np.zeros((self.layout.dim, self.dim_x))
        J[:3, :4] = 2.0 * xi_matrix(q).T  # dtheta = 2 Xi^T dq
        J[3:, 4:] = np.eye(self.n_vec)
        return quaternion_to_matrix(q), x[4:], J @ self.ukf.P @ J.T

    def check(self, t: float) -> None:
        if not np.all(np.isfinite(self.ukf.x)) or not np.all(np.isfinite(self.ukf.P)):
            raise EstimationError(f"vector baseline diverged at t = {t:.2f} s")


def _fx(x: np.ndarray, dt: float, dR=None, dv=None, dp=None) -> np.ndarray:
    """The IMU process on the additive-quaternion state (filterpy's ``fx``)."""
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


def run_vector_filter(flight: Flight, options: FilterOptions = FilterOptions(),
                      progress: Callable[[float], None] | None = None,
                      fixes: list[FiducialFix] | None = None) -> FilterResult:
    """The additive-quaternion UKF (filterpy) on the same schedule and measurements as
    :func:`fgloc.estimation.ukf.manifold.run_manifold_filter`."""
    return run_loop(flight, options, FilterMethod.UKF_VECTOR, lambda schedule: VectorDriver(flight, schedule, options), progress, fixes)
