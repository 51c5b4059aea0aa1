"""Vectorized residuals and Jacobians of the batch solver: the registered measurements' vectorized
forms (:data:`fgloc.estimation.measurements.registry.REGISTRY`) and the UAV position-error
Gauss-Markov factors, evaluated for a whole flight at once with numpy instead of one Python call
per factor. tests/test_smoothing_vectorized.py checks them
against the CustomFactors, whose Jacobians are checked against numerical ones.

Each block returns whitened residuals ``(N, d)``, whitened Jacobian blocks ``(N, d, n_j)`` per
variable and the keys ``(N,)`` of each variable, plus the robust-kernel loss.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import gtsam
import numpy as np
from numba import njit

from factors.gauss_markov import gauss_markov_parameters
from fgloc.estimation.measurements.arrays import Block
from fgloc.estimation.measurements.registry import smoother_measurements
from fgloc.estimation.smoothing.graph import FlightGraph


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
    scale: np.ndarray | None = None  # (K, m) the markers' radius scales, when the graph has them


@dataclass(frozen=True)
class _StateKeys:
    """The gtsam keys :func:`gather` reads, per keyframe, computed once per graph."""

    velocity: list[int]
    rope: list[int]
    tau: list[int]
    offset: list[int]
    gnss: list[int]
    markers: list[int]  # keyframe-major, marker-minor
    scales: list[int]  # keyframe-major, marker-minor (empty without radius scales)


_STATE_KEYS: "weakref.WeakKeyDictionary[FlightGraph, _StateKeys]" = weakref.WeakKeyDictionary()


def _state_keys(graph: FlightGraph) -> _StateKeys:
    found = _STATE_KEYS.get(graph)
    if found is None:
        keys, n = graph.keys, len(graph)
        found = _StateKeys([keys.velocity(k) for k in range(n)], [keys.rope(k) for k in range(n)],
                           [keys.time_offset(k) for k in range(n)], [keys.offset(k) for k in range(n)],
                           [keys.gnss(k) for k in range(n)], [keys.marker(k, m) for k in range(n) for m in keys.marker_ids],
                           [keys.scale(k, m) for k in range(n) for m in keys.marker_ids] if keys.radius_scale else [])
        _STATE_KEYS[graph] = found
    return found


def gather(graph: FlightGraph, values: gtsam.Values) -> StateArrays:
    """The graph's values as arrays. The poses come in one C++ call (gtsam.utilities.extractPose3,
    in key order, which is keyframe order when the Values hold exactly the graph's poses); the
    others one typed read per variable with the keys computed once per graph."""
    n, m = len(graph), len(graph.keys.marker_ids)
    keys = _state_keys(graph)
    poses = gtsam.utilities.extractPose3(values)
    if len(poses) == n:
        R = np.ascontiguousarray(poses[:, :9].reshape(n, 3, 3)); p = np.ascontiguousarray(poses[:, 9:])
    else:  # Values with other poses too: read the graph's one by one
        R = np.empty((n, 3, 3)); p = np.empty((n, 3))
        for k in range(n):
            pose = values.atPose3(graph.keys.pose(k))
            R[k] = pose.rotation().matrix(); p[k] = pose.translation()
    point = values.atPoint3
    v = np.array(list(map(values.atVector, keys.velocity)), dtype=float).reshape(n, 3)
    rope = np.fromiter(map(values.atDouble, keys.rope), float, n)
    tau = np.fromiter(map(values.atDouble, keys.tau), float, n)
    offset = np.array(list(map(point, keys.offset)), dtype=float).reshape(n, 3)
    gnss = np.array(list(map(point, keys.gnss)), dtype=float).reshape(n, 3)
    markers = np.array(list(map(point, keys.markers)), dtype=float).reshape(n, m, 3)
    scale = np.fromiter(map(values.atDouble, keys.scales), float, n * m).reshape(n, m) if keys.scales else None
    return StateArrays(R, p, v, rope, offset, tau, gnss, markers, scale)


def gauss_markov_block(phi: np.ndarray, sigma: np.ndarray, key_lists: list[np.ndarray], previous: np.ndarray, current: np.ndarray) -> Block:
    """Whitened Gauss-Markov factors ``current - phi previous`` (UAV position error (N, 3), or a
    radius scale (N, 1), one row per pair of consecutive keyframes; ``phi``, ``sigma`` from
    :func:`factors.gauss_markov.gauss_markov_parameters`)."""
    residual = (current - phi[:, None] * previous) / sigma[:, None]
    I = np.eye(current.shape[1])
    J0 = (-phi / sigma)[:, None, None] * I
    J1 = (1.0 / sigma)[:, None, None] * I
    return Block(residual, [J0, J1], key_lists, 0.5 * np.sum(residual**2, axis=1))


@njit(cache=True)
def accumulate_gauss_markov(H, g, phi, sigma, previous, current, col_previous, col_current):
    """One Gauss-Markov factor (:func:`gauss_markov_block`'s row: ``J = [-phi I, I] / sigma``)
    accumulated into ``H``, ``g`` at the two UAV position errors' columns (compiled, for the
    sliding window's keyframe entry; tests/test_compiled_kernels.py pins it)."""
    a, b = -phi / sigma, 1.0 / sigma
    for i in range(3):
        r = (current[i] - phi * previous[i]) / sigma
        p, c = col_previous + i, col_current + i
        g[p] -= a * r
        g[c] -= b * r
        H[p, p] += a * a
        H[p, c] += a * b
        H[c, p] += b * a
        H[c, c] += b * b


class VectorizedFactors:
    """The flight's factors with a vectorized form, as arrays (built once, evaluated per
    iteration): each registered measurement's (in registry order), then the Gauss-Markov factors."""

    def __init__(self, graph: FlightGraph):
        self.graph = graph
        self.measurements = [m.vectorized(graph) for m in smoother_measurements(graph.options.measurement.kind)
                             if m.vectorized is not None]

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
        return gauss_markov_block(phi, sigma, key_lists, s.gnss[:-1], s.gnss[1:])

    def scale_blocks(self, s: StateArrays) -> list[Block]:
        """Each marker's radius-scale Gauss-Markov factors between keyframes (with the scales)."""
        if not hasattr(self, "_scale_gm"):
            keys, kfs, o = self.graph.keys, self.graph.keyframes, self.graph.options
            params = [gauss_markov_parameters(o.radius_scale_sigma, o.radius_scale_time, kfs[k].t - kfs[k - 1].t) for k in range(1, len(kfs))]
            phi, sigma = np.array([p[0] for p in params]), np.array([p[1] for p in params])
            self._scale_gm = [(j, phi, sigma, [np.array([keys.scale(k - 1, m) for k in range(1, len(kfs))]),
                                               np.array([keys.scale(k, m) for k in range(1, len(kfs))])])
                              for j, m in enumerate(keys.marker_ids)]
        return [gauss_markov_block(phi, sigma, key_lists, s.scale[:-1, j : j + 1], s.scale[1:, j : j + 1])
                for j, phi, sigma, key_lists in self._scale_gm]

    def blocks(self, s: StateArrays, with_jacobians: bool = True) -> list[Block]:
        out = [block for measurement in self.measurements for block in measurement.blocks(s, with_jacobians)]
        if len(s.gnss) > 1:
            out.append(self.gauss_markov_block(s))
            if s.scale is not None:
                out.extend(self.scale_blocks(s))
        return out
