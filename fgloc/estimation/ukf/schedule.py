"""When the filter does what: epochs, frame groups, AHRS samples and output ticks of a flight.

One epoch per camera frame (its fixes and the virtual rope length, one stacked update), the AHRS
rotation once per ``ahrs_interval`` seconds (its errors are slow drifts, so neighbouring samples
are not independent), propagation-only epochs so that no interval exceeds ``max_interval``, and
output samples at the first epoch after each tick of the ``output_rate`` clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.base.errors import EstimationError
from fgloc.base.flight import Flight
from fgloc.base.geometry import so3
from fgloc.base.geometry.so3 import hat
from fgloc.estimation.measurements import ConicObservations, FiducialFix, attach_point, camera_pose, fiducial_fixes
from fgloc.estimation.measurements.floor import vision_noise_floor
from fgloc.estimation.measurements.rope import rope_constraint_sigma
from fgloc.estimation.ukf.options import FilterOptions
from fgloc.estimation.ukf.slung_load import Preintegrated, epoch_increments


class Step(Enum):
    """What an epoch's action does: a camera frame's stacked update (fixes and rope), an AHRS
    update, the rope alone where the camera sees nothing, or an output sample of the posterior."""

    FRAME = "frame"
    AHRS = "ahrs"
    ROPE = "rope"
    OUTPUT = "output"


@dataclass
class FrameGroups:
    """The frame groups of a flight as arrays, one row per group (the fixes of one frame, or one fix
    with ``exact_fix_times``), applied together at the epoch ``t`` (G,): the fix indices of group
    ``g`` are ``members[start[g]:start[g + 1]]``, and per member its exposure-time offset ``delta`` (s)
    from ``t``, its marker slot and ``E = exp(gyro delta)`` (M, 3, 3); per group the IMU specific
    force ``accel`` and rate ``gyro`` in force at ``t``, the master position covariance ``S_pB`` (m^2)
    and the attach point ``p_A`` at ``t``, with ``rope`` whether the rope is applied with the group."""

    t: np.ndarray
    start: np.ndarray
    members: np.ndarray
    delta: np.ndarray
    slot: np.ndarray
    E: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    S_pB: np.ndarray
    p_A: np.ndarray
    rope: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def fixes(self, g: int) -> np.ndarray:
        """Fix indices of group ``g``."""
        return self.members[self.start[g] : self.start[g + 1]]


@dataclass
class Action:
    """One thing to do at an epoch: ``step`` and the index of its frame group, AHRS sample or
    output sample."""

    step: Step
    index: int


@dataclass
class Schedule:
    """Epochs (s), actions per epoch, IMU increments between epochs and per-measurement geometry."""

    epochs: np.ndarray
    actions: list[list[Action]]
    preintegrated: Preintegrated
    fixes: list[FiducialFix]
    frames: FrameGroups
    fix_y: np.ndarray  # (N, 3) m: each fix's marker centre in C
    fix_cov: np.ndarray  # (N, 3, 3) m^2: its covariance
    fix_marker: np.ndarray  # (N,) marker id
    fix_R_CG: np.ndarray
    fix_t_CB: np.ndarray
    fix_p_B: np.ndarray
    fix_omega_C: np.ndarray
    fix_v_B: np.ndarray
    fix_J_att: np.ndarray  # (N, 3, 3): the fix's move per master attitude error (B frame, rad)
    fix_S_pB: np.ndarray  # (N, 3) m^2: master position variances at the fix (0 without master_in_measurements)
    S_att: np.ndarray  # (3, 3) rad^2: master attitude covariance (0 without master_in_measurements)
    ahrs_R: np.ndarray
    ahrs_t: np.ndarray
    output_t: np.ndarray
    marker_index: dict[int, int]
    rope_t: np.ndarray  # rope-only updates inside vision outages (s), their attach points (N, 3) m
    rope_p_A: np.ndarray  # and master position covariances (N, 3, 3) m^2
    rope_S_pB: np.ndarray
    rope_sigma: float  # m, the rope constraint's own one sigma (rope.rope_constraint_sigma: the flight's rope unless the options say)
    vision_floor: np.ndarray  # (3,) m per camera axis: white noise the fixes' covariances miss


def _thin(times: np.ndarray, interval: float) -> np.ndarray:
    """Indices of ``times`` keeping the first and then each one at least ``interval`` after the last kept."""
    kept, last = [], -np.inf
    for i, t in enumerate(times):
        if t - last >= interval - 1e-9:
            kept.append(i)
            last = t
    return np.asarray(kept, dtype=int)


def _master_sigma(flight: Flight, t: np.ndarray) -> np.ndarray:
    """(N, 3) one-sigma of the master position (m): master.csv std columns, else flight.yaml gnss."""
    sigma = np.empty((len(t), 3))
    for k, name in enumerate(("east", "north", "up")):
        column = flight.master.std.get(name)
        sigma[:, k] = np.interp(t, flight.master.t, column) if column is not None else flight.config.gnss.position_sigma
    return sigma


def _vision_floor(flight: Flight, fixes: list[FiducialFix], R_CG: np.ndarray, p_C: np.ndarray, options: FilterOptions) -> np.ndarray:
    """The option's floor, or the flight's own (camera centres ``p_C``: ``p = p_C + R_GC y``)."""
    if options.vision_floor is not None:
        return np.asarray(options.vision_floor, dtype=float)
    return vision_noise_floor(flight, fixes, R_CG, p_C)


def build_schedule(flight: Flight, fixes: list[FiducialFix], options: FilterOptions) -> Schedule:
    """Epochs, frame groups and actions for a flight (see the module docstring)."""
    config = flight.config
    t0 = fixes[0].t
    t_end = float(min(flight.imu.t[-1], flight.master.t[-1]))
    fixes = [f for f in fixes if f.t <= t_end]
    fix_t = np.array([f.t for f in fixes])
    R_GB, p_B = flight.master.interpolate(fix_t)
    R_CG, t_CB = camera_pose(config, R_GB)
    fix_y = np.array([f.position_C for f in fixes])
    # Camera angular rate (in C) and UAV velocity by central differences of the master solution.
    h = 0.01
    R_a, p_a = flight.master.interpolate(fix_t - h)
    R_b, p_b = flight.master.interpolate(fix_t + h)
    omega_B = so3.log(np.einsum("nji,njk->nik", R_a, R_b)) / (2 * h)
    omega_C = omega_B @ config.extrinsics.R_BC  # rows R_CB omega_B
    v_B = (p_b - p_a) / (2 * h)
    # Attitude error (B frame) moves a fix by R_CB hat(R_BG d) dtheta with d = p_F - p_B.
    d_B = (fix_y - t_CB) @ config.extrinsics.R_BC.T
    J_att = np.einsum("ij,njk->nik", config.extrinsics.R_BC.T, hat(d_B))
    gnss = config.gnss
    S_att = np.diag([gnss.roll_pitch_sigma**2, gnss.roll_pitch_sigma**2, gnss.heading_sigma**2])
    master_var = _master_sigma(flight, fix_t) ** 2
    S_pB_fix = np.einsum("ni,ij->nij", master_var, np.eye(3))
    # Frame groups.
    if options.exact_fix_times:
        members = [[i] for i in range(len(fixes))]
    else:
        by_frame: dict[int, list[int]] = {}
        for i, fix in enumerate(fixes):
            by_frame.setdefault(fix.frame, []).append(i)
        members = sorted(by_frame.values(), key=lambda idx: fix_t[idx[0]])
    sizes = np.array([len(idx) for idx in members])
    group_t = np.add.reduceat(fix_t[np.concatenate(members)], np.concatenate([[0], np.cumsum(sizes)[:-1]])) / sizes  # the mean per frame
    order = np.argsort(group_t, kind="stable")
    members, group_t = [members[k] for k in order], group_t[order]
    rope_groups = set(_thin(group_t, options.rope_interval).tolist()) if options.rope_interval >= 0 else set()
    R_GB_g, p_B_g = flight.master.interpolate(group_t)
    p_A_g = attach_point(config, R_GB_g, p_B_g)
    sample = np.clip(np.searchsorted(flight.imu.t, group_t, side="right") - 1, 0, len(flight.imu.t) - 1)
    marker_index = {m: k for k, m in enumerate(config.marker_ids)}
    flat = np.concatenate(members)
    owner = np.repeat(np.arange(len(members)), [len(idx) for idx in members])
    all_delta = fix_t[flat] - group_t[owner]
    all_E = so3.exp(flight.imu.gyro[sample[owner]] * all_delta[:, None])
    starts = np.concatenate([[0], np.cumsum([len(idx) for idx in members])]).astype(np.int64)
    rope = np.zeros(len(members), dtype=bool)
    rope[list(rope_groups)] = True
    master = options.master_in_measurements
    frames = FrameGroups(
        t=group_t, start=starts, members=flat.astype(np.int64), delta=all_delta,
        slot=np.array([marker_index[fixes[i].marker] for i in flat], dtype=np.int64), E=all_E,
        accel=flight.imu.accel[sample], gyro=flight.imu.gyro[sample],
        S_pB=S_pB_fix[flat[starts[:-1]]] if master else np.zeros((len(members), 3, 3)), p_A=p_A_g, rope=rope,
    )
    ahrs_mask = (flight.ahrs.t > t0) & (flight.ahrs.t <= t_end)
    ahrs_idx = np.flatnonzero(ahrs_mask)[_thin(flight.ahrs.t[ahrs_mask], options.ahrs_interval)]
    ahrs_t = flight.ahrs.t[ahrs_idx]
    ahrs_R = Rotation.from_quat(so3.wxyz_to_xyzw(flight.ahrs.quaternion[ahrs_idx])).as_matrix()
    # The rope holds the bird whether the camera sees it or not: inside a vision outage it is
    # applied alone, every rope_outage_interval, so the IMU does not carry the bird off its sphere.
    frames_at = np.concatenate([group_t, [t_end]])
    step = options.rope_outage_interval
    rope_t = np.concatenate([np.arange(a + step, b - 0.5 * step, step) for a, b in zip(frames_at[:-1], frames_at[1:])
                             if b - a > 2 * step] or [np.zeros(0)])
    R_GB_r, p_B_r = flight.master.interpolate(rope_t) if len(rope_t) else (np.zeros((0, 3, 3)), np.zeros((0, 3)))
    rope_p_A = attach_point(config, R_GB_r, p_B_r)
    rope_S_pB = np.einsum("ni,ij->nij", _master_sigma(flight, rope_t) ** 2, np.eye(3)) if options.master_in_measurements \
        else np.zeros((len(rope_t), 3, 3))
    base = np.unique(np.concatenate([group_t, ahrs_t, rope_t, [t0, t_end]]))
    gaps = np.diff(base)
    fillers = [np.linspace(a, b, int(np.ceil((b - a) / options.max_interval)) + 1)[1:-1]
               for a, b, g in zip(base[:-1], base[1:], gaps) if g > options.max_interval]
    epochs = np.unique(np.concatenate([base, *fillers])) if fillers else base
    # Output at the first epoch at or after each tick of the output clock (after its updates): no
    # extra propagation, and at most max_interval late.
    ticks = np.arange(t0, t_end + 1e-9, 1.0 / options.output_rate)
    output_t = epochs[np.unique(np.clip(np.searchsorted(epochs, ticks - 1e-12), 0, len(epochs) - 1))]
    actions: list[list[Action]] = [[] for _ in epochs]
    for step, times in ((Step.FRAME, group_t), (Step.AHRS, ahrs_t), (Step.ROPE, rope_t), (Step.OUTPUT, output_t)):
        for i, e in enumerate(np.searchsorted(epochs, times)):  # exact: epochs contain these times
            actions[e].append(Action(step, i))
    return Schedule(
        epochs=epochs, actions=actions, preintegrated=epoch_increments(flight.imu, epochs, options.max_imu_gap), fixes=fixes,
        frames=frames, fix_y=fix_y, fix_cov=np.array([f.covariance_C for f in fixes]),
        fix_marker=np.array([f.marker for f in fixes], dtype=np.int64),
        fix_R_CG=R_CG, fix_t_CB=np.broadcast_to(t_CB, (len(fixes), 3)), fix_p_B=p_B,
        fix_omega_C=omega_C, fix_v_B=v_B, fix_J_att=J_att,
        fix_S_pB=master_var if master else np.zeros((len(fixes), 3)),
        S_att=S_att if master else np.zeros((3, 3)), ahrs_R=ahrs_R, ahrs_t=ahrs_t, output_t=output_t,
        marker_index=marker_index, rope_t=rope_t, rope_p_A=rope_p_A, rope_S_pB=rope_S_pB,
        rope_sigma=rope_constraint_sigma(config, options.rope_sigma),
        vision_floor=_vision_floor(flight, fixes, R_CG, p_B - np.einsum("nji,j->ni", R_CG, t_CB), options),
    )



def filter_fixes(flight: Flight, options: FilterOptions, observations: ConicObservations | None = None) -> list[FiducialFix]:
    """The flight's fiducial fixes for a filter run, with the checks every method needs
    (``observations``: the flight's conic geometry when already computed)."""
    if flight.conics is None or len(flight.conics) == 0:
        raise EstimationError("flight has no conics: nothing to filter (run the vision stage or simulate conics)")
    fixes = fiducial_fixes(flight, options.measurements, observations)
    if not fixes:
        raise EstimationError("no usable fiducial fix in the flight's conics")
    return fixes


def prepare(flight: Flight, options: FilterOptions, fixes: list[FiducialFix] | None = None) -> tuple[list[FiducialFix], Schedule]:
    """Fixes (:func:`filter_fixes`, unless already made) and schedule."""
    fixes = filter_fixes(flight, options) if fixes is None else fixes
    return fixes, build_schedule(flight, fixes, options)
