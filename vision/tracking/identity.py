"""Marker identities: which image blob is marker 1 and which is marker 2.

Both markers look alike, so identity comes from geometry. At a frame time the UAV's GNSS/INS gives
the camera pose and the bird's AHRS its attitude; hanging the bird straight below the rope's attach
point at the nominal rope length places every marker centre ``p_L + R_GL t_LF_i`` in the image. The
swing of the bird moves all markers together (a common image translation, large), while the layout
of the markers relative to each other depends only on the attitudes (small error). So assignments
are scored by how well the candidates match the predicted layout after removing the best common
shift, plus a weak penalty on that shift (which decides the case of a single visible marker).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from fgloc.base.flight import AttitudeSeries, FlightConfig, PoseSeries
from fgloc.base.geometry.so3 import quaternion_to_matrix

# Weight of the common shift (the swing) relative to layout mismatch: weak, so that it only breaks
# ties such as a single visible marker.
_SHIFT_WEIGHT = 0.05


@dataclass(frozen=True)
class LayoutPredictor:
    """Predicts each marker's undistorted full-image pixel position at a frame time from flight.yaml,
    the UAV pose series and the bird's attitude reference (hanging model, see module doc)."""

    config: FlightConfig
    master: PoseSeries
    ahrs: AttitudeSeries

    def predict(self, t: float) -> dict[int, np.ndarray]:
        """Marker id -> predicted (u, v) undistorted pixel position at time ``t`` (s)."""
        # Local interpolation: PoseSeries.interpolate builds a Slerp over the whole series per call.
        R_GB = quaternion_to_matrix(_interpolate_quaternion(self.master.t, self.master.quaternion, t))
        p_B = np.array([np.interp(t, self.master.t, self.master.position[:, k]) for k in range(3)])
        R_GL = quaternion_to_matrix(_interpolate_quaternion(self.ahrs.t, self.ahrs.quaternion, t))
        rope = self.config.rope
        p_A = p_B + R_GB @ rope.p_BA
        p_L = p_A - np.array([0.0, 0.0, rope.length])
        R_CB = self.config.extrinsics.R_BC.T
        K = self.config.camera.model.K
        positions = {}
        for marker in self.config.markers:
            p_G = p_L + R_GL @ marker.t_LF
            p_C = R_CB @ (R_GB.T @ (p_G - p_B) - self.config.extrinsics.p_BC)
            if p_C[2] <= 1e-6:
                continue
            h = K @ (p_C / p_C[2])
            positions[marker.id] = h[:2]
        return positions


def _interpolate_quaternion(times: np.ndarray, quaternions: np.ndarray, t: float) -> np.ndarray:
    if len(times) == 1:
        return quaternions[0]
    k = int(np.clip(np.searchsorted(times, t), 1, len(times) - 1))
    t0, t1 = times[k - 1], times[k]
    w = float(np.clip((t - t0) / max(t1 - t0, 1e-12), 0.0, 1.0))
    q0, q1 = quaternions[k - 1], quaternions[k]
    if np.dot(q0, q1) < 0:
        q1 = -q1
    q = (1 - w) * q0 + w * q1  # nlerp: 100+ Hz series, far faster than the attitude changes
    return q / np.linalg.norm(q)


def assign_identities(
    points: np.ndarray,
    free_ids: list[int],
    predicted: dict[int, np.ndarray],
    fixed: dict[int, np.ndarray] | None = None,
    bounds: tuple[float, float, float] | None = None,
) -> dict[int, int]:
    """Assign candidate points (N, 2) to marker ids in ``free_ids``; returns point index -> id.

    ``predicted`` holds each marker's predicted position (same pixel frame as the points);
    ``fixed`` the positions of markers whose identity is already known (tracked), which take part
    in the layout fit. The assignment with the most assigned points wins, ties broken by the layout
    cost (see module doc). Ids without a prediction are assigned last, in order.

    ``bounds`` = (width, height, margin) of the image: a marker left unassigned would, under a
    hypothesis, sit at its predicted position plus the fitted common shift; if that spot is inside
    the image (by ``margin`` px) the marker should have been seen there, so the hypothesis is
    penalized. This decides a single visible marker at the edge of the view (its partner outside).
    """
    fixed = dict(fixed or {})
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(points) == 0 or not free_ids:
        return {}
    usable = [i for i in free_ids if i in predicted]
    best: tuple[int, float, dict[int, int]] | None = None
    count = min(len(points), len(usable))
    for chosen in itertools.permutations(range(len(points)), count):
        for ids in itertools.permutations(usable, count):
            assignment = dict(zip(chosen, ids))
            cost = _layout_cost(points, assignment, predicted, fixed, bounds)
            if best is None or cost < best[1]:
                best = (count, cost, assignment)
    result = dict(best[2]) if best is not None else {}
    # Markers the geometry cannot place (no prediction): give them the left-over points in order.
    leftovers = [k for k in range(len(points)) if k not in result]
    for k, marker in zip(leftovers, [i for i in free_ids if i not in usable]):
        result[k] = marker
    return result


def _layout_cost(
    points: np.ndarray,
    assignment: dict[int, int],
    predicted: dict[int, np.ndarray],
    fixed: dict[int, np.ndarray],
    bounds: tuple[float, float, float] | None = None,
) -> float:
    observed = [points[k] for k in assignment] + [fixed[i] for i in fixed if i in predicted]
    expected = [predicted[i] for i in assignment.values()] + [predicted[i] for i in fixed if i in predicted]
    observed_a, expected_a = np.asarray(observed), np.asarray(expected)
    shift = (observed_a - expected_a).mean(axis=0)
    layout = float(np.sum((observed_a - expected_a - shift) ** 2))
    cost = layout + _SHIFT_WEIGHT * float(shift @ shift)
    if bounds is not None:
        width, height, margin = bounds
        seen = set(assignment.values()) | set(fixed)
        for marker, position in predicted.items():
            if marker in seen:
                continue
            u, v = position + shift
            if margin <= u <= width - 1 - margin and margin <= v <= height - 1 - margin:
                # It should have been visible: as costly as a layout error of the full image size.
                cost += float(width * width + height * height)
    return cost
