"""The marker-centre fix: a marker's conics turned into its centre in the camera frame C
(:mod:`fgloc.estimation.measurements.fixes`), predicted by the paper's position model at the
fix's rolling-shutter exposure time.

* UKF: :func:`ukf_fix`, one fix over sigma points, carried from the epoch to its exposure time;
  :func:`ukf_fix_at_offset` the same at each sigma point's own camera time offset (a state).
* Graph: :func:`graph_factors`, the CustomFactor :func:`factors.fiducial.fiducial_position_factor`
  per fix of a keyframe; :class:`FiducialBlocks` its vectorized form for the default batch solver.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numba import njit

from factors.common import gaussian, robust
from factors.fiducial import fiducial_position_factor
from fgloc.base.geometry.so3 import exp_into
from fgloc.estimation.measurements.arrays import Block, exposure_group, exposure_views, robust_threshold, robustify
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


class FiducialBlocks:
    """Every fiducial position factor of the flight as arrays (built once, evaluated per iteration);
    with the graph's radius scales, ``(1 + s)`` times the prediction (:mod:`factors.fiducial`)."""

    def __init__(self, graph):
        self.graph = graph
        o = graph.options
        rows = [(kf.index, obs) for kf in graph.keyframes for obs in kf.positions]
        self.kernel = o.robust
        self.groups = [exposure_group(rows)] if rows else []
        if rows:
            g = self.groups[0]
            covariance = np.array([obs.covariance_C for _, obs in rows]) + graph.vision_floor
            L = np.linalg.cholesky(covariance)
            g["whiten"] = np.linalg.inv(L)
            g["measured"] = np.array([obs.position_C for _, obs in rows])
            g["threshold"] = robust_threshold(3, o.robust_quantile)
            if graph.keys.radius_scale:
                g["scale_slot"] = np.array([graph.keys.marker_ids.index(obs.marker) for _, obs in rows])
                g["scale_keys"] = np.array([graph.keys.scale(k, obs.marker) for k, obs in rows])

    def blocks(self, s, with_jacobians: bool = True) -> list[Block]:
        blocks = []
        for g in self.groups:
            c, n, c_pose, n_pose, c_vel, c_marker, c_tau, n_tau, M, key_lists = exposure_views(self.graph, g, s)
            scaled = "scale_keys" in g
            if scaled:
                grow = 1.0 + s.scale[g["k"], g["scale_slot"]]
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
