"""A marker's ring conics as the direct measurement: the Sampson distance of points sampled on
each ring's detected ellipse to the image of the marker's circle (the smoothers' alternative to
the fix; the UKF uses fixes).

* Graph: :func:`graph_factors`, the CustomFactor :func:`factors.conic.conic_factor` per marker seen
  at a keyframe, with the covariance of :func:`covariance`; :class:`ConicBlocks` its vectorized
  form for the default batch solver.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.common import gaussian, robust
from factors.conic import conic_factor, point_sigmas, ring_bias_covariance, sampson_residuals
from fgloc.estimation.measurements.arrays import Block, chi_square_quantile, exposure_group, exposure_views, robust_threshold, robustify
from fgloc.estimation.measurements.kinds import MeasurementKind

KIND = MeasurementKind.CONIC


def graph_factors(graph, k: int) -> list[gtsam.NonlinearFactor]:
    """The conic factors of keyframe k (optionally robust)."""
    o = graph.options
    K = graph.flight.config.camera.model.K
    factors = []
    for obs in graph.keyframes[k].conics:
        dimension = sum(len(r.points) for r in obs.rings)
        noise = robust(gaussian(covariance(graph, obs)), o.robust, robust_threshold(dimension, o.robust_quantile))
        factors.append(conic_factor(graph.vision_keys(k, obs.marker), obs.rings, obs.exposure, K, noise))
    return factors


def covariance(graph, obs) -> np.ndarray:
    """Covariance (px^2) of a conic factor's residuals: per-point edge noise, the rings' radial
    edge bias (``graph.edge_bias_px``, the fix front-end's calibration; b^2 per ring block,
    factors.conic.ring_bias_covariance) and the vision floor. A white shift of the marker centre
    in C moves all sampled points together, so the floor enters as ``J_c Sigma_floor J_c^T``
    (``J_c`` the residuals' Jacobian with respect to the centre, at the frame's fix).

    Consistency with the observation's own fix (``options.conic_consistency_quantile``; None
    skips it): when the residuals at the fix have a chi-square above that quantile of their
    dimension (a partial arc or a bad fit of one ring, which the model above does not describe;
    the fix front-end widens such fixes by the rings' disagreement, RingConflict.UNION), the
    covariance is scaled up to bring it to the quantile. Left as it is, such a factor sits at a
    chi-square of hundreds at the optimum and Gauss-Newton's missing second-order term makes the
    batch converge linearly (see factors.conic)."""
    # The lens stretches raw-image edge noise into undistorted pixels (fixes.edge_noise_scale: s^1.5
    # for the points' noise and density, s for a radial bias).
    scale = obs.noise_scale
    covariance = np.diag((scale * point_sigmas(obs.rings, graph.edge_noise_px)) ** 2)
    if graph.edge_bias_px > 0.0:
        covariance = covariance + ring_bias_covariance(obs.rings, graph.edge_bias_px * scale ** (2.0 / 3.0))
    if obs.view is None:
        return covariance
    residual, J = sampson_residuals(obs.view[0], obs.view[1], obs.rings, graph.flight.config.camera.model.K)
    if np.any(graph.vision_floor):
        J_c = J[:, :3]
        covariance = covariance + J_c @ graph.vision_floor @ J_c.T
    quantile = graph.options.conic_consistency_quantile
    if quantile is not None:
        statistic = float(residual @ np.linalg.solve(covariance, residual))
        gate = chi_square_quantile(quantile, len(residual))
        if statistic > gate:
            covariance = covariance * (statistic / gate)
    return covariance


class ConicBlocks:
    """Every conic factor of the flight as arrays, grouped by the rings' point counts (built once,
    evaluated per iteration)."""

    def __init__(self, graph):
        self.graph = graph
        o = graph.options
        rows = [(kf.index, obs) for kf in graph.keyframes for obs in kf.conics]
        self.kernel = o.robust
        self.groups = []
        by_size: dict[tuple, list] = {}
        for k, obs in rows:
            by_size.setdefault(tuple(len(r.points) for r in obs.rings), []).append((k, obs))
        K_inv = np.linalg.inv(graph.flight.config.camera.model.K)
        for sizes, members in by_size.items():
            g = exposure_group(members)
            g["sizes"] = sizes
            # Normalized homogeneous points per ring: (N, K_r, 3) and radii (N,).
            g["rings"] = []
            for r in range(len(sizes)):
                pts = np.array([obs.rings[r].points for _, obs in members])
                h = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], axis=-1)
                g["rings"].append((h @ K_inv.T, np.array([obs.rings[r].radius for _, obs in members])))
            g["whiten"] = np.linalg.inv(np.linalg.cholesky(np.array([covariance(graph, obs) for _, obs in members])))
            g["K_inv"] = K_inv
            g["threshold"] = robust_threshold(sum(sizes), o.robust_quantile)
            self.groups.append(g)

    def blocks(self, s, with_jacobians: bool = True) -> list[Block]:
        blocks = []
        for g in self.groups:
            c, n, c_pose, n_pose, c_vel, c_marker, c_tau, n_tau, M, key_lists = exposure_views(self.graph, g, s)
            if not with_jacobians:
                residual = np.einsum("nij,nj->ni", g["whiten"], sampson_batch(c, n, g, False)[0])
                _, _, loss = robustify(residual, [], self.kernel, g["threshold"])
                blocks.append(Block(residual, [], key_lists, loss))
                continue
            residual, J_cn = sampson_batch(c, n, g)
            J_c, J_n = J_cn[:, :, :3], J_cn[:, :, 3:]
            J = [J_c @ c_pose + J_n @ n_pose, J_c @ c_vel, J_c @ c_marker, J_c, J_c @ c_tau + J_n @ n_tau, J_c @ M]
            W = g["whiten"]
            residual = np.einsum("nij,nj->ni", W, residual)
            J = [W @ j for j in J]
            residual, J, loss = robustify(residual, J, self.kernel, g["threshold"])
            blocks.append(Block(residual, J, key_lists, loss))
        return blocks


def sampson_batch(c: np.ndarray, n: np.ndarray, g: dict, with_jacobians: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Vectorized :func:`factors.conic.sampson_residuals`: residuals (N, M) and Jacobians (N, M, 6)."""
    d = np.einsum("ni,ni->n", n, c)
    S = c[:, :, None] * n[:, None, :] + n[:, :, None] * c[:, None, :]
    Nn = n[:, :, None] * n[:, None, :]
    cc = np.einsum("ni,ni->n", c, c)
    I = np.eye(3)
    K_inv = g["K_inv"]
    residuals, jacobians = [], []
    for m, radius in g["rings"]:
        w = cc - radius**2
        Q = d[:, None, None] ** 2 * I - d[:, None, None] * S + w[:, None, None] * Nn
        if not with_jacobians:
            Qm = m @ Q  # Q symmetric: (Q m_p) for every point p
            grad = (Qm @ K_inv)[:, :, :2]
            residuals.append(np.einsum("npi,npi->np", m, Qm) / (2.0 * np.linalg.norm(grad, axis=2)))
            continue
        dQ = np.empty((len(c), 6, 3, 3))
        for k in range(3):
            e = I[k]
            Sk_c = e[None, :, None] * n[:, None, :] + n[:, :, None] * e[None, None, :]
            Sk_n = c[:, :, None] * e[None, None, :] + e[None, :, None] * c[:, None, :]
            dQ[:, k] = (2 * d * n[:, k])[:, None, None] * I - n[:, k, None, None] * S - d[:, None, None] * Sk_c + (2 * c[:, k])[:, None, None] * Nn
            dQ[:, 3 + k] = (2 * d * c[:, k])[:, None, None] * I - c[:, k, None, None] * S - d[:, None, None] * Sk_n + w[:, None, None] * Sk_c
        Qm = np.einsum("nij,npj->npi", Q, m)
        a = np.einsum("npi,npi->np", m, Qm)
        grad = np.einsum("npi,ij->npj", Qm, K_inv)[:, :, :2]
        h = np.linalg.norm(grad, axis=2)
        residuals.append(a / (2.0 * h))
        dQm = np.einsum("nkij,npj->npki", dQ, m)
        da = np.einsum("npi,npki->npk", m, dQm)
        dg = np.einsum("npki,ij->npkj", dQm, K_inv)[:, :, :, :2]
        dh = np.einsum("npkj,npj->npk", dg, grad) / h[:, :, None]
        jacobians.append(da / (2.0 * h[:, :, None]) - (a / (2.0 * h * h))[:, :, None] * dh)
    return np.concatenate(residuals, axis=1), (np.concatenate(jacobians, axis=1) if with_jacobians else None)
