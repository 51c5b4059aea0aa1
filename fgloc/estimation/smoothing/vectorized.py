"""Vectorized residuals and Jacobians of the vision and rope factors for the batch solver.

The same models as :mod:`factors.fiducial`, :mod:`factors.conic` and :mod:`factors.rope` (and the
same exposure geometry, :mod:`factors.exposure`), evaluated for all measurements of a flight at once
with numpy instead of one Python call per factor. tests/test_smoothing_vectorized.py checks them
against the CustomFactors, whose Jacobians are checked against numerical ones.

Each block returns whitened residuals ``(N, d)``, whitened Jacobian blocks ``(N, d, n_j)`` per
variable and the keys ``(N,)`` of each variable, plus the robust-kernel loss.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.stats import chi2

from factors.common import RobustKernel
from factors.gauss_markov import gauss_markov_parameters
from fgloc.base.geometry.so3 import exp, hat
from fgloc.estimation.smoothing.graph import FlightGraph, robust_threshold
from fgloc.estimation.smoothing.options import MeasurementKind

E3 = np.array([0.0, 0.0, 1.0])


@dataclass
class Block:
    """Whitened residuals (N, d) and Jacobian blocks of one kind of factor."""

    residual: np.ndarray
    jacobians: list[np.ndarray]  # each (N, d, n_j)
    keys: list[np.ndarray]  # each (N,)
    loss: np.ndarray  # (N,) robust loss of each factor (0.5 |r|^2 without a kernel)


@dataclass
class StateArrays:
    """The graph's values gathered into arrays, one row per keyframe."""

    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    rope: np.ndarray
    offset: np.ndarray
    tau: np.ndarray
    gnss: np.ndarray
    markers: np.ndarray  # (K, m, 3)


def gather(graph: FlightGraph, values: gtsam.Values) -> StateArrays:
    keys = graph.keys
    n, m = len(graph), len(keys.marker_ids)
    R = np.empty((n, 3, 3)); p = np.empty((n, 3)); v = np.empty((n, 3)); offset = np.empty((n, 3)); gnss = np.empty((n, 3))
    rope = np.empty(n); tau = np.empty(n); markers = np.empty((n, m, 3))
    for k in range(n):
        pose = values.atPose3(keys.pose(k))
        R[k] = pose.rotation().matrix(); p[k] = pose.translation(); v[k] = values.atVector(keys.velocity(k))
        rope[k] = values.atDouble(keys.rope(k)); tau[k] = values.atDouble(keys.time_offset(k))
        offset[k] = values.atPoint3(keys.offset(k)); gnss[k] = values.atPoint3(keys.gnss(k))
        for j, marker in enumerate(keys.marker_ids):
            markers[k, j] = values.atPoint3(keys.marker(k, marker))
    return StateArrays(R, p, v, rope, offset, tau, gnss, markers)


def _robustify(residual: np.ndarray, jacobians: list[np.ndarray], kernel: RobustKernel, threshold: float):
    """Iteratively-reweighted rows (gtsam's Robust noise model: weight on the whitened norm)."""
    norm = np.linalg.norm(residual, axis=1)
    if kernel is RobustKernel.NONE:
        return residual, jacobians, 0.5 * norm**2
    if kernel is RobustKernel.HUBER:
        weight = np.where(norm <= threshold, 1.0, threshold / np.maximum(norm, 1e-300))
        loss = np.where(norm <= threshold, 0.5 * norm**2, threshold * norm - 0.5 * threshold**2)
    else:
        weight = 1.0 / (1.0 + (norm / threshold) ** 2)
        loss = 0.5 * threshold**2 * np.log1p((norm / threshold) ** 2)
    s = np.sqrt(weight)
    return residual * s[:, None], [J * s[:, None, None] for J in jacobians], loss


class VectorizedFactors:
    """The flight's vision and rope factors as arrays (built once, evaluated per iteration)."""

    def __init__(self, graph: FlightGraph):
        self.graph = graph
        o = graph.options
        keys = graph.keys
        kfs = graph.keyframes
        # Rope: one per keyframe.
        self.rope_k = np.arange(len(kfs))
        self.rope_pA = np.array([kf.p_A for kf in kfs])
        self.rope_sigma = o.rope_sigma
        # Vision observations.
        rows = []
        for kf in kfs:
            for obs in (kf.positions if o.measurement is MeasurementKind.POSITION else kf.conics):
                rows.append((kf.index, obs))
        self.kind = o.measurement
        self.kernel = o.robust
        self.groups = []
        if self.kind is MeasurementKind.POSITION:
            self.groups = [self._exposure_group(rows)] if rows else []
            if rows:
                g = self.groups[0]
                covariance = np.array([obs.covariance_C for _, obs in rows]) + graph.vision_floor
                L = np.linalg.cholesky(covariance)
                g["whiten"] = np.linalg.inv(L)
                g["measured"] = np.array([obs.position_C for _, obs in rows])
                g["threshold"] = robust_threshold(3, o.robust_quantile)
        else:
            by_size: dict[tuple, list] = {}
            for k, obs in rows:
                by_size.setdefault(tuple(len(r.points) for r in obs.rings), []).append((k, obs))
            K_inv = np.linalg.inv(graph.flight.config.camera.model.K)
            for sizes, members in by_size.items():
                g = self._exposure_group(members)
                g["sizes"] = sizes
                # Normalized homogeneous points per ring: (N, K_r, 3) and radii (N,).
                g["rings"] = []
                for r in range(len(sizes)):
                    pts = np.array([obs.rings[r].points for _, obs in members])
                    h = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], axis=-1)
                    g["rings"].append((h @ K_inv.T, np.array([obs.rings[r].radius for _, obs in members])))
                covariance = np.array([graph.conic_covariance(obs) for _, obs in members])
                g["whiten"] = np.linalg.inv(np.linalg.cholesky(covariance))
                g["K_inv"] = K_inv
                g["threshold"] = robust_threshold(sum(sizes), o.robust_quantile)
                self.groups.append(g)

    @staticmethod
    def _exposure_group(rows) -> dict:
        graph_index = np.array([k for k, _ in rows])
        e = [obs.exposure.normalized() for _, obs in rows]
        return {
            "k": graph_index,
            "marker": np.array([obs.marker for _, obs in rows]),
            "R_CG": np.array([x.R_CG for x in e]),
            "p_C": np.array([x.p_C for x in e]),
            "delay": np.array([x.delay for x in e]),
            "dR": np.array([x.dR for x in e]),
            "W": np.array([x.R_CG_rate for x in e]),
            "u": np.array([x.p_C_rate for x in e]),
            "omega": np.array([x.omega for x in e]),
        }

    # ------------------------------------------------------------------------------------

    def _views(self, g: dict, s: StateArrays):
        k = g["k"]
        slot = np.array([self.graph.keys.marker_ids.index(m) for m in g["marker"]])
        R, p, v, dt, tau, e = s.R[k], s.p[k], s.v[k], s.offset[k], s.tau[k], s.gnss[k]
        t_F = s.markers[k, slot]
        sdel = g["delay"] + tau
        M = g["R_CG"] + tau[:, None, None] * g["W"]
        omega = g["omega"]
        D = g["dR"] @ exp(tau[:, None] * omega)  # the bird's turn over delay, then over tau
        rm = np.einsum("nij,nj->ni", D, t_F)
        q = p + sdel[:, None] * v + np.einsum("nij,nj->ni", R, rm) - g["p_C"] + e - tau[:, None] * g["u"]
        c = np.einsum("nij,nj->ni", M, q) + dt
        nL = D[:, :, 2]
        RnL = np.einsum("nij,nj->ni", R, nL)
        n = np.einsum("nij,nj->ni", M, RnL)
        MR = M @ R
        MRD = MR @ D
        c_pose = np.concatenate([-MR @ hat(rm), MR], axis=2)
        n_pose = np.concatenate([-MR @ hat(nL), np.zeros_like(MR)], axis=2)
        c_vel = sdel[:, None, None] * M
        c_marker = MRD
        c_tau = (np.einsum("nij,nj->ni", g["W"], q) + np.einsum("nij,nj->ni", M, v - g["u"])
                 + np.einsum("nij,nj->ni", MRD, np.cross(omega, t_F)))[:, :, None]
        n_tau = (np.einsum("nij,nj->ni", g["W"], RnL) + np.einsum("nij,nj->ni", MRD, np.cross(omega, E3)))[:, :, None]
        if "keys" not in g:
            keys = self.graph.keys
            g["keys"] = [
                np.array([keys.pose(i) for i in k]),
                np.array([keys.velocity(i) for i in k]),
                np.array([keys.marker(i, m) for i, m in zip(k, g["marker"])]),
                np.array([keys.offset(i) for i in k]),
                np.array([keys.time_offset(i) for i in k]),
                np.array([keys.gnss(i) for i in k]),
            ]
        return c, n, c_pose, n_pose, c_vel, c_marker, c_tau, n_tau, M, g["keys"]

    def vision_blocks(self, s: StateArrays, with_jacobians: bool = True) -> list[Block]:
        blocks = []
        for g in self.groups:
            c, n, c_pose, n_pose, c_vel, c_marker, c_tau, n_tau, M, key_lists = self._views(g, s)
            I3 = np.broadcast_to(np.eye(3), c_pose.shape[:1] + (3, 3))
            if not with_jacobians:
                residual = c - g["measured"] if self.kind is MeasurementKind.POSITION else _sampson_batch(c, n, g, False)[0]
                residual = np.einsum("nij,nj->ni", g["whiten"], residual)
                _, _, loss = _robustify(residual, [], self.kernel, g["threshold"])
                blocks.append(Block(residual, [], key_lists, loss))
                continue
            if self.kind is MeasurementKind.POSITION:
                residual = c - g["measured"]
                J = [c_pose, c_vel, c_marker, I3, c_tau, M]
            else:
                residual, J_cn = _sampson_batch(c, n, g)
                J_c, J_n = J_cn[:, :, :3], J_cn[:, :, 3:]
                J = [J_c @ c_pose + J_n @ n_pose, J_c @ c_vel, J_c @ c_marker, J_c, J_c @ c_tau + J_n @ n_tau, J_c @ M]
            W = g["whiten"]
            residual = np.einsum("nij,nj->ni", W, residual)
            J = [W @ j for j in J]
            residual, J, loss = _robustify(residual, J, self.kernel, g["threshold"])
            blocks.append(Block(residual, J, key_lists, loss))
        return blocks

    def rope_block(self, s: StateArrays) -> Block:
        keys = self.graph.keys
        if not hasattr(self, "_rope_keys"):
            k = self.rope_k
            self._rope_keys = [np.array([keys.pose(i) for i in k]), np.array([keys.rope(i) for i in k]), np.array([keys.gnss(i) for i in k])]
        d = s.p - self.rope_pA + s.gnss
        dist = np.linalg.norm(d, axis=1)
        u = d / np.maximum(dist, 1e-9)[:, None]
        residual = ((dist - s.rope) / self.rope_sigma)[:, None]
        J_pose = np.concatenate([np.zeros((len(u), 1, 3)), np.einsum("ni,nij->nj", u, s.R)[:, None, :]], axis=2) / self.rope_sigma
        J_rope = -np.ones((len(u), 1, 1)) / self.rope_sigma
        J_gnss = u[:, None, :] / self.rope_sigma
        return Block(residual, [J_pose, J_rope, J_gnss], self._rope_keys, 0.5 * residual[:, 0] ** 2)

    def gauss_markov_block(self, s: StateArrays) -> Block:
        """The UAV position-error Gauss-Markov factors (factors.gauss_markov) between keyframes."""
        if not hasattr(self, "_gm"):
            keys, kfs = self.graph.keys, self.graph.keyframes
            gnss = self.graph.flight.config.gnss
            params = [gauss_markov_parameters(gnss.position_sigma, self.graph.gnss_correlation_time, kfs[k].t - kfs[k - 1].t)
                      for k in range(1, len(kfs))]
            phi = np.array([p[0] for p in params])
            sigma = np.array([p[1] for p in params])
            self._gm = (phi, sigma, [np.array([keys.gnss(k - 1) for k in range(1, len(kfs))]), np.array([keys.gnss(k) for k in range(1, len(kfs))])])
        phi, sigma, key_lists = self._gm
        residual = (s.gnss[1:] - phi[:, None] * s.gnss[:-1]) / sigma[:, None]
        I3 = np.eye(3)
        J0 = (-phi / sigma)[:, None, None] * I3
        J1 = (1.0 / sigma)[:, None, None] * I3
        return Block(residual, [J0, J1], key_lists, 0.5 * np.sum(residual**2, axis=1))

    def blocks(self, s: StateArrays, with_jacobians: bool = True) -> list[Block]:
        out = [self.rope_block(s), *self.vision_blocks(s, with_jacobians)]
        if len(s.gnss) > 1:
            out.append(self.gauss_markov_block(s))
        return out


def _sampson_batch(c: np.ndarray, n: np.ndarray, g: dict, with_jacobians: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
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
