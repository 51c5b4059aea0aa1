"""The marker-centre fix: a marker's conics turned into its centre in the camera frame C
(:mod:`fgloc.estimation.measurements.fixes`), predicted by the paper's position model at the
fix's rolling-shutter exposure time.

* UKF: :func:`ukf_fix`, one fix over sigma points, carried from the epoch to its exposure time;
  :func:`ukf_fix_at_offset` the same at each sigma point's own camera time offset (a state).
* Graph: :func:`graph_factors`, the CustomFactor :func:`factors.fiducial.fiducial_position_factor`
  per fix of a keyframe; :class:`FiducialBlocks` its vectorized form for the default batch solver,
  and :meth:`FiducialBlocks.accumulate_keyframe` one keyframe's rows linearized straight into a
  normal-equation block (the sliding-window fixed lag; compiled, :func:`_accumulate_fix_rows`).
"""

from __future__ import annotations

import gtsam
import numpy as np
from numba import njit

from factors.common import RobustKernel, gaussian, robust
from factors.fiducial import fiducial_position_factor
from fgloc.base.errors import EstimationError
from fgloc.base.geometry.so3 import exp_into
from fgloc.estimation.measurements.arrays import Block, NormalColumns, exposure_group, exposure_views, robust_threshold, robustify
from fgloc.estimation.measurements.kinds import MeasurementKind

KIND = MeasurementKind.FIDUCIAL


def radius_scale_wanted(conics, choice: bool | None) -> bool:
    """Whether an estimator carries the per-marker radius-scale states: ``choice`` when stated;
    None (the estimators' default): on unless every conic is the conic simulator's (``source``
    "sim"), whose fixes are white by construction, so that the state has nothing to explain there
    and would only cost CPU (+8 % UKF, +16 % batch, no accuracy either way:
    benchmarks/radius_scale_conic.py); conics measured in images (or of unknown source) get it."""
    if choice is not None:
        return bool(choice)
    if conics is None or len(conics.frame) == 0:
        return False
    return conics.source is None or not bool(np.all(np.asarray(conics.source) == "sim"))


def ukf_fix(R: np.ndarray, p: np.ndarray, v: np.ndarray, dt: np.ndarray, tf: np.ndarray, delta: float,
            E: np.ndarray, acc: np.ndarray, R_CG: np.ndarray, t_CB: np.ndarray, p_B: np.ndarray) -> np.ndarray:
    """The paper's ``y = R_CG (p_L + R_GL t_LF - p_B) + t_CB + dt`` over sigma points (S, 3) at the
    fix's exposure time ``t + delta``: the state at the epoch ``t`` is carried with the IMU in force,
    ``R(t+d) = R E`` with ``E = exp(gyro d)``, ``p(t+d) = p + v d + acc d^2 / 2`` (``acc = R a + g``;
    exact for the zero-order-hold IMU). ``R`` (S,3,3), ``p, v, dt, tf, acc`` (S,3)."""
    return _ukf_fix_batch(*_contiguous(R, p, v, dt, tf), float(delta), *_contiguous(E, acc, R_CG, t_CB, p_B))


def ukf_fix_at_offset(R: np.ndarray, p: np.ndarray, v: np.ndarray, dt: np.ndarray, tf: np.ndarray, tau: np.ndarray,
                      delta: float, gyro: np.ndarray, acc: np.ndarray, R_CG: np.ndarray, t_CB: np.ndarray, p_B: np.ndarray,
                      omega_C: np.ndarray, v_B: np.ndarray) -> np.ndarray:
    """:func:`ukf_fix` when the true exposure is ``tau`` s (S,) after the stamp's (the residual camera
    time offset, a state; the smoothers' :mod:`factors.exposure` convention). The bird is carried to
    ``t + delta + tau`` exactly for the zero-order-hold IMU (``gyro`` the rate in force, rad/s); the
    camera pose from the stamp's to the exposure's to first order in ``tau`` (ms): the camera turns at
    ``omega_C`` (rad/s, in C) and the UAV moves at ``v_B`` (m/s, G), so with ``c = R_CG (p_F - p_B)``
    the fix is ``c + t_CB - tau (omega_C x c + R_CG v_B) + dt`` (the lever arm's ``t_CB`` turns with the
    camera: ``-omega_C x t_CB`` from ``-omega_C x (c + t_CB)`` and the camera centre's velocity cancel).
    At ``tau = 0`` it equals :func:`ukf_fix` (tested)."""
    return _ukf_fix_at_offset_batch(*_contiguous(R, p, v, dt, tf, tau), float(delta),
                                    *_contiguous(gyro, acc, R_CG, t_CB, p_B, omega_C, v_B))


def _contiguous(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(np.ascontiguousarray(a, dtype=float) for a in arrays)


# The fix of one sigma point, compiled: the UKF's frame model (fgloc.estimation.ukf.slung_load)
# calls these per point and fix, where numpy's per-call overhead on a few dozen points was most of
# the filter's update. tests/test_compiled_kernels.py keeps the numpy code they replaced.


@njit(cache=True)
def fix_point_into(R, p, v, dt, tf, delta, E, acc, R_CG, t_CB, p_B, out):
    """:func:`ukf_fix` of one point (``R`` (3,3), ``p, v, dt, tf, acc`` (3,)) written into ``out`` (3,)."""
    if delta != 0.0:
        d0 = _carried(R, E, tf, p, v, acc, delta, 0) - p_B[0]
        d1 = _carried(R, E, tf, p, v, acc, delta, 1) - p_B[1]
        d2 = _carried(R, E, tf, p, v, acc, delta, 2) - p_B[2]
    else:
        d0 = p[0] + (R[0, 0] * tf[0] + R[0, 1] * tf[1] + R[0, 2] * tf[2]) - p_B[0]
        d1 = p[1] + (R[1, 0] * tf[0] + R[1, 1] * tf[1] + R[1, 2] * tf[2]) - p_B[1]
        d2 = p[2] + (R[2, 0] * tf[0] + R[2, 1] * tf[1] + R[2, 2] * tf[2]) - p_B[2]
    for c in range(3):
        out[c] = (d0 * R_CG[c, 0] + d1 * R_CG[c, 1] + d2 * R_CG[c, 2]) + t_CB[c] + dt[c]


@njit(cache=True)
def _carried(R, E, tf, p, v, acc, d, a):
    """Row ``a`` of ``p + v d + d^2 acc / 2 + (R E) tf``: the marker centre at the exposure time."""
    r0 = R[a, 0] * E[0, 0] + R[a, 1] * E[1, 0] + R[a, 2] * E[2, 0]
    r1 = R[a, 0] * E[0, 1] + R[a, 1] * E[1, 1] + R[a, 2] * E[2, 1]
    r2 = R[a, 0] * E[0, 2] + R[a, 1] * E[1, 2] + R[a, 2] * E[2, 2]
    return p[a] + v[a] * d + 0.5 * d * d * acc[a] + (r0 * tf[0] + r1 * tf[1] + r2 * tf[2])


@njit(cache=True)
def fix_at_offset_point_into(R, p, v, dt, tf, tau, delta, gyro, acc, R_CG, t_CB, p_B, omega_C, v_B, E, out):
    """:func:`ukf_fix_at_offset` of one point (``tau`` its time offset, s) written into ``out`` (3,);
    ``E`` (3,3) is scratch."""
    d = delta + tau
    exp_into(d * gyro[0], d * gyro[1], d * gyro[2], E)
    half = 0.5 * (d * d)
    d0 = _carried_offset(R, E, tf, p, v, acc, d, half, 0) - p_B[0]
    d1 = _carried_offset(R, E, tf, p, v, acc, d, half, 1) - p_B[1]
    d2 = _carried_offset(R, E, tf, p, v, acc, d, half, 2) - p_B[2]
    c0 = d0 * R_CG[0, 0] + d1 * R_CG[0, 1] + d2 * R_CG[0, 2]
    c1 = d0 * R_CG[1, 0] + d1 * R_CG[1, 1] + d2 * R_CG[1, 2]
    c2 = d0 * R_CG[2, 0] + d1 * R_CG[2, 1] + d2 * R_CG[2, 2]
    turn0 = omega_C[1] * c2 - omega_C[2] * c1
    turn1 = omega_C[2] * c0 - omega_C[0] * c2
    turn2 = omega_C[0] * c1 - omega_C[1] * c0
    out[0] = c0 + t_CB[0] - tau * (turn0 + (R_CG[0, 0] * v_B[0] + R_CG[0, 1] * v_B[1] + R_CG[0, 2] * v_B[2])) + dt[0]
    out[1] = c1 + t_CB[1] - tau * (turn1 + (R_CG[1, 0] * v_B[0] + R_CG[1, 1] * v_B[1] + R_CG[1, 2] * v_B[2])) + dt[1]
    out[2] = c2 + t_CB[2] - tau * (turn2 + (R_CG[2, 0] * v_B[0] + R_CG[2, 1] * v_B[1] + R_CG[2, 2] * v_B[2])) + dt[2]


@njit(cache=True)
def _carried_offset(R, E, tf, p, v, acc, d, half, a):
    """Row ``a`` of ``p + v d + (d^2 / 2) acc + (R E) tf`` (the order of the offset model's numpy form)."""
    r0 = R[a, 0] * E[0, 0] + R[a, 1] * E[1, 0] + R[a, 2] * E[2, 0]
    r1 = R[a, 0] * E[0, 1] + R[a, 1] * E[1, 1] + R[a, 2] * E[2, 1]
    r2 = R[a, 0] * E[0, 2] + R[a, 1] * E[1, 2] + R[a, 2] * E[2, 2]
    return p[a] + v[a] * d + half * acc[a] + (r0 * tf[0] + r1 * tf[1] + r2 * tf[2])


@njit(cache=True)
def _ukf_fix_batch(R, p, v, dt, tf, delta, E, acc, R_CG, t_CB, p_B):
    out = np.empty((R.shape[0], 3))
    for i in range(R.shape[0]):
        fix_point_into(R[i], p[i], v[i], dt[i], tf[i], delta, E, acc[i], R_CG, t_CB, p_B, out[i])
    return out


@njit(cache=True)
def _ukf_fix_at_offset_batch(R, p, v, dt, tf, tau, delta, gyro, acc, R_CG, t_CB, p_B, omega_C, v_B):
    out = np.empty((R.shape[0], 3))
    E = np.empty((3, 3))
    for i in range(R.shape[0]):
        fix_at_offset_point_into(R[i], p[i], v[i], dt[i], tf[i], tau[i], delta, gyro, acc[i], R_CG, t_CB, p_B, omega_C, v_B, E, out[i])
    return out


def graph_factors(graph, k: int) -> list[gtsam.NonlinearFactor]:
    """The fiducial position factors of keyframe k (vision floor added, optionally robust)."""
    o = graph.options
    threshold = robust_threshold(3, o.robust_quantile)
    return [fiducial_position_factor(graph.fix_keys(k, obs.marker), obs.position_C, obs.exposure,
                                     robust(gaussian(obs.covariance_C + graph.vision_floor), o.robust, threshold))
            for obs in graph.keyframes[k].positions]


_KERNEL_CODES = {RobustKernel.NONE: 0, RobustKernel.HUBER: 1, RobustKernel.CAUCHY: 2}


class FiducialBlocks:
    """Every fiducial position factor of the flight as arrays (built once, evaluated per iteration);
    ``keyframes`` (a range) limits them to those keyframes' factors (the fixed lag takes the flight
    in chunks, so that these arrays stay bounded by the chunk, not the flight); with the graph's radius
    scales, ``(1 + s)`` times the prediction (:mod:`factors.fiducial`)."""

    def __init__(self, graph, keyframes: range | None = None):
        self.graph = graph
        o = graph.options
        chosen = graph.keyframes if keyframes is None else graph.keyframes[keyframes.start : keyframes.stop]
        rows = [(kf.index, obs) for kf in chosen for obs in kf.positions]
        self.kernel = o.robust
        self.groups = [exposure_group(rows)] if rows else []
        if rows:
            g = self.groups[0]
            covariance = np.array([obs.covariance_C for _, obs in rows]) + graph.vision_floor
            L = np.linalg.cholesky(covariance)
            g["whiten"] = np.linalg.inv(L)
            g["measured"] = np.array([obs.position_C for _, obs in rows])
            g["threshold"] = robust_threshold(3, o.robust_quantile)
            g["slot"] = np.array([graph.keys.marker_ids.index(m) for m in g["marker"]], dtype=np.int64)
            if graph.keys.radius_scale:
                g["scale_keys"] = np.array([graph.keys.scale(k, obs.marker) for k, obs in rows])

    def accumulate_keyframe(self, k: int, s, H: np.ndarray, g: np.ndarray, columns: NormalColumns) -> None:
        """Keyframe k's fiducial factors linearized at ``s`` (:class:`StateArrays` of one row) and
        added to the normal equations: ``H += J^T J``, ``g -= J^T r`` over the whitened, robustly
        reweighted rows (what :meth:`blocks` gives for them, accumulated), in one compiled call."""
        if self.graph.keys.radius_scale:
            raise EstimationError("fiducial keyframe kernel: the radius-scale state is not in its columns (the sliding window has none)")
        if not self.groups:
            return
        rows = self.groups[0]
        lo, hi = np.searchsorted(rows["k"], [k, k + 1])
        if lo == hi:
            return
        _accumulate_fix_rows(H, g, int(lo), int(hi), s.R[0], s.p[0], s.v[0], s.offset[0], float(s.tau[0]), s.gnss[0], s.markers[0],
                             rows["slot"], rows["R_CG"], rows["p_C"], rows["delay"], rows["dR"], rows["W"], rows["u"], rows["omega"],
                             rows["whiten"], rows["measured"], _KERNEL_CODES[RobustKernel(self.kernel)], float(rows["threshold"]),
                             columns.pose, columns.velocity, columns.markers, columns.offset, columns.time_offset, columns.gnss)

    def blocks(self, s, with_jacobians: bool = True) -> list[Block]:
        blocks = []
        for g in self.groups:
            c, n, c_pose, n_pose, c_vel, c_marker, c_tau, n_tau, M, key_lists = exposure_views(self.graph, g, s)
            scaled = "scale_keys" in g
            if scaled:
                grow = 1.0 + s.scale[g["k"], g["slot"]]
                key_lists = key_lists + [g["scale_keys"]]
                c_scale = c[:, :, None]
                c = grow[:, None] * c
            residual = c - g["measured"]
            if not with_jacobians:
                residual = np.einsum("nij,nj->ni", g["whiten"], residual)
                _, _, loss = robustify(residual, [], self.kernel, g["threshold"])
                blocks.append(Block(residual, [], key_lists, loss))
                continue
            I3 = np.broadcast_to(np.eye(3), c_pose.shape[:1] + (3, 3))
            J = [c_pose, c_vel, c_marker, I3, c_tau, M]
            if scaled:
                J = [grow[:, None, None] * j for j in J] + [c_scale]
            W = g["whiten"]
            residual = np.einsum("nij,nj->ni", W, residual)
            J = [W @ j for j in J]
            residual, J, loss = robustify(residual, J, self.kernel, g["threshold"])
            blocks.append(Block(residual, J, key_lists, loss))
        return blocks


@njit(cache=True)
def _accumulate_fix_rows(H, g, lo, hi, R, p, v, dt, tau, e, markers, slot, R_CG, p_C, delay, dR, W, u, omega, whiten, measured,
                         kernel, threshold, col_pose, col_velocity, col_markers, col_offset, col_tau, col_gnss):
    """Rows ``lo:hi`` of a fiducial exposure group (:func:`exposure_views`' model, whitened and
    reweighted as :func:`robustify` does; ``kernel`` 0 none, 1 Huber, 2 Cauchy) at one keyframe's
    state, accumulated into ``H``, ``g`` at the variables' first columns (pose 6, velocity 3, marker
    3, dt 3, time offset 1, UAV position error 3). tests/test_compiled_kernels.py pins it to the
    numpy blocks."""
    J = np.empty((3, 19))
    Jw = np.empty((3, 19))
    cols = np.empty(19, dtype=np.int64)
    D = np.empty((3, 3))
    X = np.empty((3, 3))
    M = np.empty((3, 3))
    MR = np.empty((3, 3))
    MRD = np.empty((3, 3))
    rm = np.empty(3)
    q = np.empty(3)
    r = np.empty(3)
    rw = np.empty(3)
    for a in range(6):
        cols[a] = col_pose + a
    for a in range(3):
        cols[6 + a] = col_velocity + a
        cols[12 + a] = col_offset + a
        cols[16 + a] = col_gnss + a
    cols[15] = col_tau
    for n in range(lo, hi):
        t_F = markers[slot[n]]
        for a in range(3):
            cols[9 + a] = col_markers[slot[n]] + a
        sdel = delay[n] + tau
        om = omega[n]
        exp_into(tau * om[0], tau * om[1], tau * om[2], X)
        for i in range(3):
            for j in range(3):
                D[i, j] = dR[n, i, 0] * X[0, j] + dR[n, i, 1] * X[1, j] + dR[n, i, 2] * X[2, j]
                M[i, j] = R_CG[n, i, j] + tau * W[n, i, j]
        for i in range(3):
            rm[i] = D[i, 0] * t_F[0] + D[i, 1] * t_F[1] + D[i, 2] * t_F[2]
        for i in range(3):
            q[i] = (p[i] + sdel * v[i] + (R[i, 0] * rm[0] + R[i, 1] * rm[1] + R[i, 2] * rm[2]) - p_C[n, i] + e[i] - tau * u[n, i])
        for i in range(3):
            for j in range(3):
                MR[i, j] = M[i, 0] * R[0, j] + M[i, 1] * R[1, j] + M[i, 2] * R[2, j]
        for i in range(3):
            for j in range(3):
                MRD[i, j] = MR[i, 0] * D[0, j] + MR[i, 1] * D[1, j] + MR[i, 2] * D[2, j]
        # omega x t_F
        w0 = om[1] * t_F[2] - om[2] * t_F[1]
        w1 = om[2] * t_F[0] - om[0] * t_F[2]
        w2 = om[0] * t_F[1] - om[1] * t_F[0]
        for i in range(3):
            r[i] = (M[i, 0] * q[0] + M[i, 1] * q[1] + M[i, 2] * q[2]) + dt[i] - measured[n, i]
            # -MR hat(rm): column j of hat(rm) is e_j x rm
            J[i, 0] = -(MR[i, 1] * rm[2] - MR[i, 2] * rm[1])
            J[i, 1] = -(-MR[i, 0] * rm[2] + MR[i, 2] * rm[0])
            J[i, 2] = -(MR[i, 0] * rm[1] - MR[i, 1] * rm[0])
            for j in range(3):
                J[i, 3 + j] = MR[i, j]
                J[i, 6 + j] = sdel * M[i, j]
                J[i, 9 + j] = MRD[i, j]
                J[i, 12 + j] = 1.0 if i == j else 0.0
                J[i, 16 + j] = M[i, j]
            J[i, 15] = ((W[n, i, 0] * q[0] + W[n, i, 1] * q[1] + W[n, i, 2] * q[2])
                        + (M[i, 0] * (v[0] - u[n, 0]) + M[i, 1] * (v[1] - u[n, 1]) + M[i, 2] * (v[2] - u[n, 2]))
                        + (MRD[i, 0] * w0 + MRD[i, 1] * w1 + MRD[i, 2] * w2))
        Wh = whiten[n]
        for i in range(3):
            rw[i] = Wh[i, 0] * r[0] + Wh[i, 1] * r[1] + Wh[i, 2] * r[2]
            for c in range(19):
                Jw[i, c] = Wh[i, 0] * J[0, c] + Wh[i, 1] * J[1, c] + Wh[i, 2] * J[2, c]
        if kernel != 0:
            norm = np.sqrt(rw[0] * rw[0] + rw[1] * rw[1] + rw[2] * rw[2])
            if kernel == 1:
                weight = 1.0 if norm <= threshold else threshold / max(norm, 1e-300)
            else:
                ratio = norm / threshold
                weight = 1.0 / (1.0 + ratio * ratio)
            s = np.sqrt(weight)
            for i in range(3):
                rw[i] *= s
                for c in range(19):
                    Jw[i, c] *= s
        for a in range(19):
            ca = cols[a]
            g[ca] -= Jw[0, a] * rw[0] + Jw[1, a] * rw[1] + Jw[2, a] * rw[2]
            for b in range(19):
                H[ca, cols[b]] += Jw[0, a] * Jw[0, b] + Jw[1, a] * Jw[1, b] + Jw[2, a] * Jw[2, b]
