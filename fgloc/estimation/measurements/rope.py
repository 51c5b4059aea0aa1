"""The virtual rope length: a taut rope keeps the bird at the rope's length from its attach point
under the UAV, ``|p_L - p_A| - l = 0`` (``p_A`` from the UAV's reported pose, moved by the UAV's
position error in the graph).

* UKF: :func:`ukf_rope`, stacked with a frame's fixes (they share the UAV pose error).
* Graph: :func:`graph_factors`, the CustomFactor :func:`factors.rope.rope_length_factor` at every
  keyframe; :class:`RopeBlocks` its vectorized form for the default batch solver, and
  :meth:`RopeBlocks.accumulate_keyframe` one keyframe's factor straight into a normal-equation block.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numba import njit

from factors.common import sigmas
from factors.rope import rope_length_factor
from fgloc.base.flight import FlightConfig
from fgloc.estimation.measurements.arrays import Block, NormalColumns
from fgloc.estimation.measurements.fixes import PRIORS
from fgloc.estimation.measurements.kinds import MeasurementKind

KIND = MeasurementKind.ROPE

ROPE_SIGMA_FLOOR = 5e-4
"""Smallest one-sigma (m) of the rope constraint: an inextensible rope (the simulator's, stretch 0)
would make the graph's rope factor infinitely stiff. Numerical only: at 0.5 mm the UKF's and the
batch's estimates and sigmas equal those at 0.1 mm to 0.01 cm in dt_x / dt_y, and Levenberg-Marquardt
takes the iterations it takes at 5 mm (at 0.1 mm up to two more) on flights with vision; in a
batch window without vision it needs its 30 (CHANGELOG, ninth session), which is why the
estimators keep 5 mm unless told to take the flight's rope."""


def rope_constraint_sigma(config: FlightConfig, override: float | None = None) -> float:
    """One-sigma (m) of the virtual rope measurement ``|p_L - p_A| - l`` apart from the UAV's pose
    error (modelled on its own): ``override`` when given (the estimators' ``rope_sigma`` option),
    else the flight's own ``rope.stretch_sigma`` (flight.yaml; at least :data:`ROPE_SIGMA_FLOOR`),
    else, for a file that does not state it, :data:`PRIORS.rope_sigma` (a generous 5 mm for a rope
    of unknown stretch).

    Why it matters: the camera sees the camera offset dt plus the bird's position, and across the
    image only the rope tells them apart, through the bird's distance from the attach point (a
    lateral offset d moves it by d sin(swing)); a constraint stated wider than the rope is turns
    into a dt_x / dt_y sigma wider than its error (benchmarks/consistency_noise_terms.py)."""
    if override is not None:
        return float(override)
    stretch = config.rope.stretch_sigma
    return PRIORS.rope_sigma if stretch is None else max(float(stretch), ROPE_SIGMA_FLOOR)


def ukf_rope(p: np.ndarray, length: np.ndarray, p_A: np.ndarray) -> np.ndarray:
    """``|p_L - p_A| - l`` over sigma points: positions (S, 3), rope lengths (S,); returns (S, 1)."""
    p, length, p_A = (np.ascontiguousarray(a, dtype=float) for a in (p, length, p_A))
    return _ukf_rope_batch(p, length, p_A)


@njit(cache=True)
def rope_point(p, length, p_A):
    """``|p_L - p_A| - l`` of one sigma point (compiled, for the UKF's frame model)."""
    d0, d1, d2 = p[0] - p_A[0], p[1] - p_A[1], p[2] - p_A[2]
    return np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - length


@njit(cache=True)
def _ukf_rope_batch(p, length, p_A):
    out = np.empty((p.shape[0], 1))
    for i in range(p.shape[0]):
        out[i, 0] = rope_point(p[i], length[i], p_A)
    return out


def graph_factors(graph, k: int) -> list[gtsam.NonlinearFactor]:
    """The rope factor of keyframe k of a :class:`fgloc.estimation.smoothing.graph.FlightGraph`."""
    keys = graph.keys
    return [rope_length_factor(keys.pose(k), keys.rope(k), graph.keyframes[k].p_A, sigmas(graph.rope_sigma, 1), keys.gnss(k))]


class RopeBlocks:
    """Every keyframe's rope factor as arrays (built once, evaluated per iteration); ``keyframes``
    (a range) limits them to those keyframes'."""

    def __init__(self, graph, keyframes: range | None = None):
        self.graph = graph
        chosen = range(len(graph.keyframes)) if keyframes is None else keyframes
        kfs = graph.keyframes[chosen.start : chosen.stop]
        self.rope_k = np.arange(chosen.start, chosen.start + len(kfs))
        self.rope_pA = np.array([kf.p_A for kf in kfs]).reshape(-1, 3)
        self.rope_sigma = graph.rope_sigma

    def accumulate_keyframe(self, k: int, s, H: np.ndarray, g: np.ndarray, columns: NormalColumns) -> None:
        """Keyframe k's rope factor at ``s`` (:class:`StateArrays` of one row) added to the normal
        equations ``H``, ``g`` (what :meth:`blocks` gives for it, accumulated; compiled)."""
        _accumulate_rope(H, g, s.R[0], s.p[0], s.gnss[0], float(s.rope[0]), self.rope_pA[k - self.rope_k[0]], float(self.rope_sigma),
                         columns.pose, columns.rope, columns.gnss)

    def blocks(self, s, with_jacobians: bool = True) -> list[Block]:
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
        return [Block(residual, [J_pose, J_rope, J_gnss], self._rope_keys, 0.5 * residual[:, 0] ** 2)]


@njit(cache=True)
def _accumulate_rope(H, g, R, p, e, length, p_A, sigma, col_pose, col_rope, col_gnss):
    """One rope factor (:meth:`RopeBlocks.blocks`' residual and Jacobians: pose 6, rope 1, UAV
    position error 3) accumulated into ``H``, ``g`` (tests/test_compiled_kernels.py pins it)."""
    J = np.zeros(7)
    cols = np.empty(7, dtype=np.int64)
    d0, d1, d2 = p[0] - p_A[0] + e[0], p[1] - p_A[1] + e[1], p[2] - p_A[2] + e[2]
    dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    scale = max(dist, 1e-9)
    u0, u1, u2 = d0 / scale, d1 / scale, d2 / scale
    r = (dist - length) / sigma
    for j in range(3):  # [0, u^T R] for the pose (rotation, translation) and u for the UAV error
        J[j] = (u0 * R[0, j] + u1 * R[1, j] + u2 * R[2, j]) / sigma
        cols[j] = col_pose + 3 + j
    J[3] = -1.0 / sigma
    cols[3] = col_rope
    J[4], J[5], J[6] = u0 / sigma, u1 / sigma, u2 / sigma
    for j in range(3):
        cols[4 + j] = col_gnss + j
    for a in range(7):
        g[cols[a]] -= J[a] * r
        for b in range(7):
            H[cols[a], cols[b]] += J[a] * J[b]
