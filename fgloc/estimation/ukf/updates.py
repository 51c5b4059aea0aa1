"""The measurement updates of the schedule's steps, as records the run loop hands to a filter.

A camera frame is one stacked update: each marker's fix (3 rows) and, when the rope is applied
with the frame, the rope pseudo-measurement (1 row), with a chi-square gate per block (one bad fix
does not reject the frame). Each fix is predicted at its own rolling-shutter exposure time. An
AHRS sample is one update gated as a whole.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np

from fgloc.base.flight import Flight
from fgloc.estimation.measurements import rope
from fgloc.estimation.measurements.kinds import MeasurementKind
from fgloc.estimation.measurements.registry import ukf_kinds
from fgloc.estimation.ukf.gating import Gate
from fgloc.estimation.ukf.noise import ahrs_covariance, group_noise
from fgloc.estimation.ukf.options import FilterOptions
from fgloc.estimation.ukf.schedule import Schedule, Step
from fgloc.estimation.ukf.slung_load import ClockGeometry, StateLayout, ahrs_model, frame_model

# The kinds the UKF applies (its tallies), from the registry: the conic factor is the smoothers' only.
UKF_KINDS = tuple(ukf_kinds())


@dataclass
class Update:
    """One measurement update: the model ``h(points, noise) -> (S, len(y))`` over a sigma batch
    of the manifold layout, the measurement ``y`` and its noise covariance ``R``; ``blocks`` (index
    arrays into ``y``) gated separately with ``gates``, or None for one block gated with
    ``gates[0]``; the stream (gating run) and kind of each block."""

    model: Callable[[object, np.ndarray], np.ndarray]
    y: np.ndarray
    R: np.ndarray
    blocks: list[np.ndarray] | None
    gates: list[float | None]
    streams: list[str]
    kinds: list[MeasurementKind]


def frame_update(flight: Flight, schedule: Schedule, index: int, vector: np.ndarray, options: FilterOptions,
                 gate: Gate, layout: StateLayout | None = None) -> Update:
    """The stacked measurement of frame group ``index`` at the current estimate's vector part (with
    the camera time-offset state when ``layout.clock``)."""
    frames = schedule.frames
    a, b = int(frames.start[index]), int(frames.start[index + 1])
    idx = frames.members[a:b]
    has_rope = bool(frames.rope[index])
    streams, kinds, blocks = _frame_layout(tuple(schedule.fix_marker[idx].tolist()), has_rope)
    y = np.zeros(3 * len(idx) + (1 if has_rope else 0))
    y[: 3 * len(idx)] = schedule.fix_y[idx].ravel()
    R_CG, p_B, t_CB = schedule.fix_R_CG[idx], schedule.fix_p_B[idx], schedule.fix_t_CB[0]
    slots, delta, E, accel = frames.slot[a:b], frames.delta[a:b], frames.E[a:b], frames.accel[index]
    p_A = frames.p_A[index] if has_rope else None
    clocked = layout is not None and layout.clock
    clock = ClockGeometry(layout.tau, frames.gyro[index], schedule.fix_omega_C[idx], schedule.fix_v_B[idx]) if clocked else None

    scale = layout.scale_start if layout is not None and layout.radius_scale else -1

    def model(points, noise: np.ndarray) -> np.ndarray:
        return frame_model(points, noise, slots, delta, E, accel, R_CG, t_CB, p_B, p_A, clock, scale)

    return Update(
        model=model, y=y, R=group_noise(schedule, index, vector[3:6], vector[0:3], options, clocked), blocks=blocks,
        gates=[gate.threshold(stream, len(block)) for stream, block in zip(streams, blocks)],
        streams=streams, kinds=kinds,
    )


@lru_cache(maxsize=None)
def _frame_layout(markers: tuple[int, ...], rope: bool) -> tuple[list[str], list[MeasurementKind], list[np.ndarray]]:
    """Streams, kinds and blocks of a frame whose fixes are of ``markers`` (in order), with the rope
    or not: the same few layouts recur all flight long, so they are made once."""
    streams = [f"marker{m}" for m in markers] + (["rope"] if rope else [])
    kinds = [MeasurementKind.FIDUCIAL] * len(markers) + ([MeasurementKind.ROPE] if rope else [])
    blocks = [np.arange(3 * a, 3 * a + 3) for a in range(len(markers))] + ([np.array([3 * len(markers)])] if rope else [])
    return streams, kinds, blocks


def ahrs_update(flight: Flight, schedule: Schedule, index: int, vector: np.ndarray, options: FilterOptions,
                gate: Gate, layout: StateLayout | None = None) -> Update:
    """The AHRS rotation of sample ``index``: ``log(R_ref^T R_GL)`` about zero."""
    R_ref = schedule.ahrs_R[index]

    def model(points, noise: np.ndarray) -> np.ndarray:
        return ahrs_model(points, noise, R_ref)

    return Update(model=model, y=np.zeros(3), R=ahrs_covariance(flight, R_ref, options), blocks=None,
                  gates=[gate.threshold("ahrs", 3)], streams=["ahrs"], kinds=[MeasurementKind.AHRS])


def rope_update(flight: Flight, schedule: Schedule, index: int, vector: np.ndarray, options: FilterOptions,
                gate: Gate, layout: StateLayout | None = None) -> Update:
    """The rope alone (inside a vision outage): ``|p_L - p_A| - l`` about zero, its noise the rope
    constraint's plus the master position error along the rope."""
    p_A = schedule.rope_p_A[index]
    u = vector[0:3] - p_A
    u = u / max(float(np.linalg.norm(u)), 1e-9)
    R = np.array([[schedule.rope_sigma**2 + u @ schedule.rope_S_pB[index] @ u]])

    def model(points, noise: np.ndarray) -> np.ndarray:
        return rope.ukf_rope(points.vector[:, 0:3], points.vector[:, 6], p_A) + noise

    return Update(model=model, y=np.zeros(1), R=R, blocks=None, gates=[gate.threshold("rope", 1)], streams=["rope"],
                  kinds=[MeasurementKind.ROPE])


# The update of every measuring step of the schedule (the output step measures nothing), and the
# registered kinds each applies: together they must cover the registry's UKF kinds (tested).
UPDATES: dict[Step, Callable[..., Update]] = {Step.FRAME: frame_update, Step.AHRS: ahrs_update, Step.ROPE: rope_update}
STEP_KINDS: dict[Step, tuple[MeasurementKind, ...]] = {
    Step.FRAME: (MeasurementKind.FIDUCIAL, MeasurementKind.ROPE),
    Step.AHRS: (MeasurementKind.AHRS,),
    Step.ROPE: (MeasurementKind.ROPE,),
}
