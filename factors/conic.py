"""Direct conic factor: compare the measured ring ellipses with the ones the state predicts.

This skips the circle-pose step (no eigen-decomposition, no sign ambiguity). For one marker seen in
one frame, the state gives the marker centre and normal in the camera frame,
``c = R_CG (p_L + R_GL t_LF - p_C) + dt`` and ``n = R_CG R_GL e_z``; each ring of radius ``r`` then
projects to the normalized-camera conic (fgloc.base.geometry.conics.circle_to_normalized_conic, unscaled)

    Q = (n.c)^2 I - (n.c)(c n^T + n c^T) + (|c|^2 - r^2) n n^T.

Residual (documented choice): the signed Sampson distances, in undistorted pixels, of points sampled
once (at factor construction) on each MEASURED ellipse to the PREDICTED conic,

    s_j = x_j^T C x_j / (2 |(C x_j)_{u,v}|),   C = K^-T Q K^-1,   x_j = (u_j, v_j, 1).

It is invariant to the conic's scale and sign convention, zero exactly when the predicted ellipse
passes through the sampled points, a first-order geometric distance, and smooth wherever the
predicted conic's gradient at the points is non-zero (always, near a non-degenerate ellipse). The
Jacobians are analytic (chain rule through Q's polynomial form), checked against numerical ones
in tests/test_factors_conic.py. As in the fiducial factor, centre and normal come from the exposure
geometry of :mod:`factors.exposure` (rolling-shutter delay, camera time offset). Sampled points are correlated through the fit they come from; the
point sigma should therefore be the fit's edge-point sigma scaled by sqrt(points / edge points).

Noise model (fgloc.estimation.smoothing.graph.FlightGraph.conic_covariance): per-point edge noise
(:func:`point_sigmas`), plus the ring's radial edge bias (:func:`ring_bias_covariance`: a shift of
all of a ring's edge points along their normals moves every sampled point's residual by the same
amount), plus the vision floor through the centre Jacobian. This matters for the batch solver
beyond the weights: Gauss-Newton drops the term ``sum_i r_i d2 r_i`` of the Hessian, which is not
small for this residual when ``r_i`` is many sigmas (the Sampson distance is quadratic in the
predicted ring's size and strongly curved in depth, the direction the conic determines worst); a
noise model that leaves factors with chi-square in the hundreds (bias left out; partial arcs)
makes the steps overshoot along those directions and Levenberg-Marquardt converge only linearly.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from fgloc.base.geometry.conics import conic_to_ellipse, sample_ellipse
from factors.exposure import Exposure, marker_view

_E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class RingObservation:
    """One measured ring: its radius (m) and points (N, 2) sampled on its measured ellipse (px)."""

    radius: float
    points: np.ndarray


def sample_measured_ellipse(C: np.ndarray, count: int) -> np.ndarray:
    """``count`` points at equal parametric angles on the ellipse of conic ``C`` (px)."""
    ellipse = conic_to_ellipse(C)
    return sample_ellipse(ellipse, np.arange(count) * (2.0 * np.pi / count))


def _conic_and_derivatives(c: np.ndarray, n: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unscaled normalized conic Q (3x3) and its derivatives dQ/dc, dQ/dn (3, 3, 3), index 0 the
    component."""
    d = float(n @ c)
    S = np.outer(c, n) + np.outer(n, c)
    N = np.outer(n, n)
    w = float(c @ c) - radius * radius
    Q = d * d * np.eye(3) - d * S + w * N
    I = np.eye(3)
    dQ_dc = np.empty((3, 3, 3))
    dQ_dn = np.empty((3, 3, 3))
    for k in range(3):
        e = I[k]
        Sk_c = np.outer(e, n) + np.outer(n, e)  # dS/dc_k
        Sk_n = np.outer(c, e) + np.outer(e, c)  # dS/dn_k
        dQ_dc[k] = 2.0 * d * n[k] * I - n[k] * S - d * Sk_c + 2.0 * c[k] * N
        dQ_dn[k] = 2.0 * d * c[k] * I - c[k] * S - d * Sk_n + w * Sk_c
    return Q, dQ_dc, dQ_dn


def sampson_residuals(
    c: np.ndarray, n: np.ndarray, rings: list[RingObservation], K: np.ndarray, with_jacobian: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """Signed Sampson distances (px) of every ring's sampled points to the conic predicted from the
    camera-frame centre ``c`` and normal ``n``; with the Jacobian (M, 6) with respect to ``(c, n)``."""
    K_inv = np.linalg.inv(K)
    residuals, jacobians = [], []
    for ring in rings:
        x = np.column_stack([ring.points, np.ones(len(ring.points))])
        m = x @ K_inv.T  # normalized homogeneous points: x^T C x = m^T Q m
        Q, dQ_dc, dQ_dn = _conic_and_derivatives(c, n, ring.radius)
        Qm = m @ Q  # (N, 3), Q symmetric
        a = np.einsum("ni,ni->n", m, Qm)
        g = (Qm @ K_inv)[:, :2]  # pixel gradient / 2:  (K^-T Q m)_{u,v}
        h = np.linalg.norm(g, axis=1)
        residuals.append(a / (2.0 * h))
        if with_jacobian:
            dQ = np.concatenate([dQ_dc, dQ_dn])  # (6, 3, 3)
            dQm = np.einsum("kij,nj->nki", dQ, m)  # (N, 6, 3)
            da = np.einsum("ni,nki->nk", m, dQm)
            dg = np.einsum("nki,ij->nkj", dQm, K_inv)[:, :, :2]
            dh = np.einsum("nkj,nj->nk", dg, g) / h[:, None]
            jacobians.append(da / (2.0 * h[:, None]) - (a / (2.0 * h * h))[:, None] * dh)
    residual = np.concatenate(residuals)
    return residual, (np.vstack(jacobians) if with_jacobian else None)


def ring_bias_covariance(rings: list[RingObservation], edge_bias_px: float) -> np.ndarray:
    """Covariance (px^2) of the residuals that a radial edge bias of one-sigma ``edge_bias_px`` adds:
    the detector's edge localization shifts all edge points of a ring along the curve's normal by one
    common amount ``b`` (independent per ring and frame), which moves the measured ellipse by ``b``
    and so every point sampled on it by ``b`` in Sampson distance (to first order): ``b^2`` in every
    entry of that ring's block, zero between rings."""
    sizes = [len(r.points) for r in rings]
    covariance = np.zeros((sum(sizes), sum(sizes)))
    start = 0
    for size in sizes:
        covariance[start : start + size, start : start + size] = edge_bias_px * edge_bias_px
        start += size
    return covariance


def marker_in_camera(
    R_GL: np.ndarray, p_L: np.ndarray, t_LF: np.ndarray, dt: np.ndarray, R_CG: np.ndarray, p_C: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame centre and unit normal (+z_L) of a marker (no delay, no time offset)."""
    return R_CG @ (p_L + R_GL @ t_LF - p_C) + dt, R_CG @ R_GL @ _E3


def point_weights(points: np.ndarray) -> np.ndarray:
    """Perimeter length (px) each of (N, 2) consecutive points on a closed curve stands for (half the
    distance to each neighbour): the number of 1-px edge points a sampled point represents."""
    forward = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
    return 0.5 * (forward + np.roll(forward, 1))


def point_sigmas(rings: list[RingObservation], edge_noise_px: float, edge_spacing_px: float = 1.0) -> np.ndarray:
    """One-sigma (px) of each sampled point so that the points carry the information of the fit:
    a point standing for ``w`` edge points (spaced ``edge_spacing_px``, noise ``edge_noise_px``) gets
    ``edge_noise_px / sqrt(w / edge_spacing_px)``."""
    weights = np.concatenate([point_weights(r.points) for r in rings]) / edge_spacing_px
    return edge_noise_px / np.sqrt(np.maximum(weights, 1e-6))


def conic_residual_and_jacobians(
    exposure: Exposure,
    R_GL: np.ndarray,
    p_L: np.ndarray,
    v: np.ndarray,
    t_LF: np.ndarray,
    dt: np.ndarray,
    tau: float,
    gnss_error: np.ndarray,
    rings: list[RingObservation],
    K: np.ndarray,
    with_jacobian: bool = True,
) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """Residual (px) and Jacobians with respect to the pose (M x 6), the velocity, ``t_LF``, ``dt``
    (M x 3), ``tau`` (M x 1) and the UAV position error (M x 3) at the exposure (see
    :mod:`factors.exposure`)."""
    view = marker_view(exposure, R_GL, p_L, v, t_LF, dt, tau, gnss_error)
    residual, J = sampson_residuals(view.c, view.n, rings, K, with_jacobian)
    if not with_jacobian:
        return residual, None
    J_c, J_n = J[:, :3], J[:, 3:]
    return residual, [
        J_c @ view.c_pose + J_n @ view.n_pose,
        J_c @ view.c_velocity,
        J_c @ view.c_marker,
        J_c,
        J_c @ view.c_tau + J_n @ view.n_tau,
        J_c @ view.c_gnss,
    ]


def conic_factor(
    keys: tuple[int, int, int, int, int, int],
    rings: list[RingObservation],
    exposure: Exposure,
    K: np.ndarray,
    noise: gtsam.noiseModel.Base,
) -> gtsam.CustomFactor:
    """A CustomFactor on ``keys = (X, V, t_LF, dt, tau, e)`` for the measured rings of one marker in one
    frame at ``exposure``; ``noise`` has one sigma (px) per sampled point, ``sum(len(r.points))`` in
    all (see :func:`point_sigmas`)."""
    exposure = exposure.normalized()
    K = np.array(K, dtype=float)
    rings = [RingObservation(float(r.radius), np.array(r.points, dtype=float)) for r in rings]
    pose_key, velocity_key, marker_key, offset_key, tau_key, gnss_key = keys

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        pose = values.atPose3(pose_key)
        residual, jacobians = conic_residual_and_jacobians(
            exposure, pose.rotation().matrix(), np.asarray(pose.translation()), values.atVector(velocity_key),
            values.atPoint3(marker_key), values.atPoint3(offset_key), values.atDouble(tau_key),
            values.atPoint3(gnss_key), rings, K, H is not None,
        )
        if H is not None:
            H[0], H[1], H[2], H[3], H[4], H[5] = jacobians
        return residual

    return gtsam.CustomFactor(noise, list(keys), error)
