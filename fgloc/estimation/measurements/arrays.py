"""Array machinery shared by the vectorized forms of the measurement kinds (the default batch
solver evaluates every factor of a kind at once): the block record, robust kernels, chi-square
thresholds, and the exposure geometry of the vision observations.

The vision geometry is the same model as :mod:`factors.fiducial`, :mod:`factors.conic` and
:mod:`factors.exposure`, evaluated for all observations at once.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.special import gammaincinv

from factors.common import RobustKernel
from fgloc.base.geometry.so3 import exp, hat

E3 = np.array([0.0, 0.0, 1.0])


@functools.lru_cache(maxsize=None)
def chi_square_quantile(quantile: float, dimension: int) -> float:
    """``chi2.ppf(quantile, dimension)``, cached: graph building asks for the same few values once
    per factor (~40 us each uncached). Computed as scipy.stats computes it, ``2 gammaincinv(k/2, q)``,
    without importing scipy.stats (0.34 s of CPU at the start of every ``fgloc filter``)."""
    return float(2.0 * gammaincinv(dimension / 2.0, quantile))


def robust_threshold(dimension: int, quantile: float) -> float:
    """Whitened-norm threshold of a robust kernel on a ``dimension``-D residual: the square root of
    the chi-square quantile (gtsam applies the kernel to the norm of the whole whitened residual)."""
    return float(np.sqrt(chi_square_quantile(quantile, dimension)))


@dataclass
class Block:
    """Whitened residuals (N, d) and Jacobian blocks of one kind of factor."""

    residual: np.ndarray
    jacobians: list[np.ndarray]  # each (N, d, n_j)
    keys: list[np.ndarray]  # each (N,)
    loss: np.ndarray  # (N,) robust loss of each factor (0.5 |r|^2 without a kernel)


@dataclass(frozen=True)
class NormalColumns:
    """Where one keyframe's variables start in a normal-equation block (H, g): the columns a
    measurement's ``accumulate_keyframe`` adds its rows at (``markers``: one column per marker
    slot, in the graph's marker order)."""

    pose: int
    velocity: int
    gnss: int
    rope: int
    offset: int
    time_offset: int
    markers: np.ndarray  # (m,) int64


def robustify(residual: np.ndarray, jacobians: list[np.ndarray], kernel: RobustKernel, threshold: float):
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


def exposure_group(rows) -> dict:
    """Exposure geometry of ``rows`` ``(keyframe index, observation)`` as arrays (one row each)."""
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


def exposure_views(graph, g: dict, s):
    """Predicted marker centre ``c`` and plane normal ``n`` in C at each observation's exposure,
    with their Jacobians (pose, velocity, marker, time offset), the camera rotation ``M`` and the
    key arrays of the vision factor's variables (pose, velocity, marker, dt, time offset, UAV
    position error), for the exposure group ``g`` at the state arrays ``s``."""
    k = g["k"]
    slot = np.array([graph.keys.marker_ids.index(m) for m in g["marker"]])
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
        keys = graph.keys
        g["keys"] = [
            np.array([keys.pose(i) for i in k]),
            np.array([keys.velocity(i) for i in k]),
            np.array([keys.marker(i, m) for i, m in zip(k, g["marker"])]),
            np.array([keys.offset(i) for i in k]),
            np.array([keys.time_offset(i) for i in k]),
            np.array([keys.gnss(i) for i in k]),
        ]
    return c, n, c_pose, n_pose, c_vel, c_marker, c_tau, n_tau, M, g["keys"]
