"""Oracle of UKF-M's filter on its inertial-navigation example, written from the algorithm's
description (Brossard, Barrau, Bonnabel, ICRA 2020; the README of the peer's data): one sigma
point at a time, on ``(C, v, p)`` directly with the peer's left retraction, so it shares neither
the fgloc filter's batching nor its ``R = C^T`` convention (:mod:`fgloc.estimation.ukf.inertial_navigation`).

Weights of a set of dimension ``d`` and spread ``alpha``: ``lambda = (alpha^2 - 1) d``,
``w_j = 1 / (2 (d + lambda))``, ``w_m = lambda / (d + lambda)``, ``w_0 = w_m + 3 - alpha^2`` (beta 2).
Each set's covariance is taken about its weighted mean; 1e-9 I is added to P before each step.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

TOL = 1e-9


def _exp(phi: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(phi).as_matrix()


def _log(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def f(x, gyro, acc, w, dt, g):
    C, v, p = x
    a = C @ (acc + w[3:]) + g
    return C @ _exp((gyro + w[:3]) * dt), v + a * dt, p + v * dt + 0.5 * a * dt * dt


def h(x, landmarks):
    C, _, p = x
    return np.concatenate([C.T @ (l - p) for l in landmarks])


def phi(x, xi):
    C, v, p = x
    return _exp(xi[:3]) @ C, v + xi[3:6], p + xi[6:9]


def phi_inv(x_hat, x):
    return np.concatenate([_log(x[0] @ x_hat[0].T), x[1] - x_hat[1], x[2] - x_hat[2]])


def _weights(d: int, alpha: float):
    lam = (alpha**2 - 1.0) * d
    return np.sqrt(d + lam), 1.0 / (2.0 * (d + lam)), lam / (d + lam), lam / (d + lam) + 3.0 - alpha**2


def _set_covariance(xis: np.ndarray, wj: float, w0: float) -> np.ndarray:
    mean = wj * xis.sum(axis=0)  # the central point's deviation is zero
    dev = xis - mean
    return wj * dev.T @ dev + w0 * np.outer(mean, mean)


def propagate(x, P, gyro, acc, dt, g, Q, alpha):
    P = P + TOL * np.eye(9)
    zero = np.zeros(6)
    x_new = f(x, gyro, acc, zero, dt, g)
    gamma, wj, _, w0 = _weights(9, alpha[0])
    L = gamma * np.linalg.cholesky(P).T
    xis = np.array([phi_inv(x_new, f(phi(x, s * L[j]), gyro, acc, zero, dt, g)) for s in (1, -1) for j in range(9)])
    P_new = _set_covariance(xis, wj, w0)
    gamma, wj, _, w0 = _weights(6, alpha[1])
    LQ = gamma * np.linalg.cholesky(Q).T
    xis = np.array([phi_inv(x_new, f(x, gyro, acc, s * LQ[j], dt, g)) for s in (1, -1) for j in range(6)])
    return x_new, P_new + _set_covariance(xis, wj, w0)


def update(x, P, y, R, landmarks, alpha):
    P = P + TOL * np.eye(9)
    gamma, wj, wm, w0 = _weights(9, alpha[2])
    L = gamma * np.linalg.cholesky(P).T
    signs_rows = [(s, j) for s in (1, -1) for j in range(9)]
    ys = np.array([h(phi(x, s * L[j]), landmarks) for s, j in signs_rows])
    y0 = h(x, landmarks)
    y_bar = wm * y0 + wj * ys.sum(axis=0)
    ys, y0 = ys - y_bar, y0 - y_bar
    Pyy = w0 * np.outer(y0, y0) + wj * ys.T @ ys + R
    Pxy = wj * np.array([s * L[j] for s, j in signs_rows]).T @ ys
    K = np.linalg.solve(Pyy, Pxy.T).T
    x = phi(x, K @ (y - y_bar))
    P = P - K @ Pyy @ K.T
    return x, 0.5 * (P + P.T)
