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
from scipy.spatial.transform import Rotation

from factors.common import gaussian, robust
from factors.fiducial import fiducial_position_factor
from fgloc.estimation.measurements.arrays import Block, exposure_group, exposure_views, robust_threshold, robustify
from fgloc.estimation.measurements.kinds import MeasurementKind

KIND = MeasurementKind.FIDUCIAL


def ukf_fix(R: np.ndarray, p: np.ndarray, v: np.ndarray, dt: np.ndarray, tf: np.ndarray, delta: float,
            E: np.ndarray, acc: np.ndarray, R_CG: np.ndarray, t_CB: np.ndarray, p_B: np.ndarray) -> np.ndarray:
    """The paper's ``y = R_CG (p_L + R_GL t_LF - p_B) + t_CB + dt`` over sigma points (S, 3) at the
    fix's exposure time ``t + delta``: the state at the epoch ``t`` is carried with the IMU in force,
    ``R(t+d) = R E`` with ``E = exp(gyro d)``, ``p(t+d) = p + v d + acc d^2 / 2`` (``acc = R a + g``;
    exact for the zero-order-hold IMU). ``R`` (S,3,3), ``p, v, dt, tf`` (S,3)."""
    d = float(delta)
    R_i = R @ E if d != 0.0 else R
    p_i = p + v * d + 0.5 * d * d * acc if d != 0.0 else p
    p_F = p_i + (R_i @ tf[:, :, None])[:, :, 0]
    return (p_F - p_B) @ R_CG.T + t_CB + dt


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
    d = delta + tau
    R_i = R @ Rotation.from_rotvec(d[:, None] * gyro[None]).as_matrix()
    p_i = p + v * d[:, None] + 0.5 * (d * d)[:, None] * acc
    c = (p_i + (R_i @ tf[:, :, None])[:, :, 0] - p_B) @ R_CG.T
    return c + t_CB - tau[:, None] * (np.cross(omega_C, c) + R_CG @ v_B) + dt


def graph_factors(graph, k: int) -> list[gtsam.NonlinearFactor]:
    """The fiducial position factors of keyframe k (vision floor added, optionally robust)."""
    o = graph.options
    threshold = robust_threshold(3, o.robust_quantile)
    return [fiducial_position_factor(graph.vision_keys(k, obs.marker), obs.position_C, obs.exposure,
                                     robust(gaussian(obs.covariance_C + graph.vision_floor), o.robust, threshold))
            for obs in graph.keyframes[k].positions]


class FiducialBlocks:
    """Every fiducial position factor of the flight as arrays (built once, evaluated per iteration)."""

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

    def blocks(self, s, with_jacobians: bool = True) -> list[Block]:
        blocks = []
        for g in self.groups:
            c, n, c_pose, n_pose, c_vel, c_marker, c_tau, n_tau, M, key_lists = exposure_views(self.graph, g, s)
            residual = c - g["measured"]
            if not with_jacobians:
                residual = np.einsum("nij,nj->ni", g["whiten"], residual)
                _, _, loss = robustify(residual, [], self.kernel, g["threshold"])
                blocks.append(Block(residual, [], key_lists, loss))
                continue
            I3 = np.broadcast_to(np.eye(3), c_pose.shape[:1] + (3, 3))
            J = [c_pose, c_vel, c_marker, I3, c_tau, M]
            W = g["whiten"]
            residual = np.einsum("nij,nj->ni", W, residual)
            J = [W @ j for j in J]
            residual, J, loss = robustify(residual, J, self.kernel, g["threshold"])
            blocks.append(Block(residual, J, key_lists, loss))
        return blocks
