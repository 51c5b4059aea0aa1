"""Running the paper's filter over a flight: schedule, initialization, sequential updates, output.

:func:`run_filter` turns a :class:`fgloc.base.flight.Flight` with conics into a
:class:`fgloc.base.flight.Trajectory` estimate (with ``std_<column>``). The filter propagates with the
full-rate IMU (sigma points moved through the preintegrated increments between epochs) and applies
measurements in time order at their epochs:

* one epoch per camera frame: the frame's fiducial fixes (:func:`fgloc.estimation.measurements.fiducial_fixes`)
  and the virtual rope length are one stacked update. Each fix is predicted at its own
  rolling-shutter exposure time ``t + delta`` (|delta| <= readout / 2) by carrying the state from the
  epoch with the IMU in force (exact for the zero-order-hold IMU). Stacking matters because the
  fixes and the rope share the UAV master-pose error (below); per-block chi-square gating keeps one
  bad fix from rejecting the frame. ``exact_fix_times`` instead propagates to every fix's own time
  and updates fix by fix (each stacked with a rope measurement, thinned by ``rope_interval``);
* the AHRS rotation once per ``ahrs_interval`` seconds: the AHRS errors are slow drifts
  (DESIGN.md), so neighbouring samples are not independent and feeding all of them as white noise
  would make the filter trust the AHRS far more than it deserves;
* propagation-only epochs so that no interval exceeds ``max_interval``; output samples at the first
  epoch after each tick of the ``output_rate`` clock (posterior, after that epoch's updates).

UAV GNSS/INS (master) errors: fixes and the rope are relative to the master pose, whose errors
(~1.5 cm, slow) are the same for every fix of a frame and for the rope's attach point. The stacked
noise covariance carries them as one shared term (``master_in_measurements``), and with
``master_consider`` the reported position covariance adds the master position uncertainty again as
a consider term: slow errors move the whole estimate and averaging fixes cannot remove them.
The residual camera time-sync error (``time_sync_sigma``) enters the same way, through each fix's
rate of change.

Consistency of the paper's state (:attr:`FilterMethod.UKF`): the state has no IMU biases, so the
gyro/accel process noise adds the white noise equivalent to flight.yaml's bias levels held over
one pendulum period (:func:`bias_equivalent_densities`); without it the filter trusts the IMU's
long-term dynamics, which are what separate rope length from the camera offset along the rope, and
reports rope/dt_z sigmas of ~1 cm while both drift by 5-15 cm together. The AHRS samples, thinned to
``ahrs_interval``, carry time-correlated errors: each used sample's variance is inflated by
:func:`fgloc.base.flight.correlated_sample_factor`. :attr:`FilterMethod.UKF_BIAS` estimates the biases instead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from fgloc.base.errors import EstimationError
from fgloc.base.flight import Flight, Trajectory
from fgloc.base.geometry import so3
from fgloc.base.geometry.so3 import hat
from fgloc.estimation.measurements import (
    CALIBRATED_FIXES,
    PRIORS,
    FiducialFix,
    MeasurementOptions,
    attach_point,
    camera_pose,
    fiducial_fixes,
    fiducial_to_global,
)
from fgloc.estimation.ukf.core import Diagnostics, State, UnscentedFilter, UnscentedParameters
from fgloc.estimation.ukf.slung_load import (
    GRAVITY,
    Preintegrated,
    ProcessNoise,
    StateLayout,
    ahrs_model,
    frame_model,
    preintegrate,
    process,
)


class FilterMethod(str, Enum):
    """``ukf``: the paper's UKF on Lie groups with exactly the paper's state; ``ukf-bias``: the same
    filter with gyro and accel bias states added (extension); ``ukf-vector``: the additive-quaternion
    baseline (paper's state)."""

    UKF = "ukf"
    UKF_BIAS = "ukf-bias"
    UKF_VECTOR = "ukf-vector"


class MeasurementKind(str, Enum):
    FIDUCIAL = "fiducial"
    ROPE = "rope"
    AHRS = "ahrs"


@dataclass(frozen=True)
class FilterOptions:
    """Knobs of :func:`run_filter` (units in brackets).

    Rates: ``output_rate`` [Hz], ``max_interval`` [s] longest propagation step, ``ahrs_interval`` [s]
    between used AHRS samples, ``rope_interval`` [s] between rope pseudo-measurements.
    Noise: ``rope_sigma`` [m] of the rope constraint; random-walk densities ``rope_density``,
    ``dt_density``, ``tf_density`` [m/sqrt(s)]; ``imu_noise_scale`` multiplies flight.yaml's densities.
    Priors (one sigma): ``initial_velocity_sigma`` [m/s], ``initial_rope_sigma``, ``initial_dt_sigma``,
    ``initial_tf_sigma`` [m] about the nominal values of flight.yaml (dt about 0).
    Initial attitude: the AHRS sample at the first fix with the AHRS's flight.yaml sigmas, or
    ``initial_attitude_sigma`` [rad] per axis (about G's axes) when set; ``initial_attitude_error``
    [rad] is a rotation vector about G's axes applied to that sample (an experiment knob: start the
    filter from a known wrong attitude, e.g. an AHRS not yet aligned; zero in normal use).
    Measurement noise of a fix: its vision covariance, plus (``master_in_measurements``) the
    master pose uncertainty it is transformed with (position sigma and attitude sigmas times the
    lever), plus the residual camera time-sync uncertainty ``time_sync_sigma`` [s] times the rate of
    change of the fix (UAV rotation and bird-UAV relative velocity).
    Unmodelled IMU biases (paper's state, :attr:`FilterMethod.UKF` and the vector baseline): with
    ``bias_equivalent_noise`` the gyro/accel densities add the white noise equivalent to a bias held
    over ``bias_window`` [s] (None: the nominal rope's pendulum period; see
    :func:`bias_equivalent_densities`; turn-on level from flight.yaml metadata
    ``imu_initial_bias_sigma`` when stated, else the bias priors below).
    Time-correlated AHRS errors: each used sample's variance is multiplied by
    :func:`fgloc.base.flight.correlated_sample_factor` for ``ahrs_interval`` and the correlation times
    ``ahrs_tilt_correlation`` / ``ahrs_heading_correlation`` [s] (first-order Gauss-Markov; 0 = white;
    None: flight.yaml's ``ahrs.tilt_correlation_time`` / ``ahrs.heading_correlation_time``, 5 s tilt
    and 60 s heading drift when the file does not state them; longer is the safe side).
    Bias states (:attr:`FilterMethod.UKF_BIAS`, extension beyond the paper's state): random walks
    with flight.yaml's bias random-walk densities; priors ``initial_gyro_bias_sigma`` [rad/s] and
    ``initial_accel_bias_sigma`` [m/s^2] (generous values for an ADIS16488-class IMU), or flight.yaml's
    stated turn-on levels when ``bias_prior_from_flight``.
    Fixes (``measurements``): the marker plane's normal from the AHRS and the UAV attitude rather than
    from the conic (:class:`fgloc.estimation.measurements.NormalSource`; the conic's own normal shortens the
    range at near-frontal views by 0.1-0.5 %, which the rope length, t_F z and dt_z absorb), and the
    rings' radial edge bias calibrated into the fix covariance (``edge_bias_px`` None; without it
    the depth sigma of a fix is about half its error).
    Gating: ``gate_probability`` chi-square acceptance (None disables); after
    ``max_consecutive_gated`` rejections in a row of one stream the next measurement is accepted
    unconditionally (a filter that has lost track must be able to recover).
    """

    unscented: UnscentedParameters = UnscentedParameters()
    measurements: MeasurementOptions = CALIBRATED_FIXES
    output_rate: float = 10.0
    max_interval: float = 0.05
    ahrs_interval: float = 1.0
    rope_interval: float = 0.0
    rope_sigma: float = PRIORS.rope_sigma
    rope_density: float = 1e-4
    dt_density: float = 1e-4
    tf_density: float = 1e-4
    imu_noise_scale: float = 1.0
    initial_velocity_sigma: float = 1.0
    initial_rope_sigma: float = PRIORS.rope_length_sigma
    initial_dt_sigma: float = PRIORS.offset_sigma
    initial_tf_sigma: float = PRIORS.marker_sigma
    time_sync_sigma: float = 0.005
    master_in_measurements: bool = True
    exact_fix_times: bool = False
    gate_probability: float | None = 0.9999
    max_consecutive_gated: int = 30
    master_consider: bool = True
    initial_gyro_bias_sigma: float = 1.75e-4
    initial_accel_bias_sigma: float = 0.01
    bias_prior_from_flight: bool = False
    bias_equivalent_noise: bool = True
    bias_window: float | None = None
    ahrs_tilt_correlation: float | None = None
    ahrs_heading_correlation: float | None = None
    initial_attitude_sigma: float | None = None
    initial_attitude_error: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class FilterResult:
    """Output of :func:`run_filter`: the estimate (``Trajectory`` with std columns), per-stream counts
    of used and gated measurements, forced acceptances, wall-clock ``runtime`` [s], the full
    position covariance at each output sample (N, 3, 3) [m^2], numerical diagnostics, the edge noise
    the fix covariances used [px], and per-update records ``(t, kind, nis, accepted)``."""

    trajectory: Trajectory
    method: FilterMethod
    used: dict[str, int]
    gated: dict[str, int]
    forced: dict[str, int]
    runtime: float
    position_covariance: np.ndarray
    diagnostics: Diagnostics
    edge_noise_px: float
    updates: list[tuple[float, str, float, bool]] = field(default_factory=list, repr=False)


# --------------------------------------------------------------------------------------------
# Schedule shared by the manifold filter and the vector baseline


@dataclass
class FrameGroup:
    """The fixes of one frame (or one fix with ``exact_fix_times``), applied together at the
    epoch ``t``: fix indices, their exposure-time offsets ``delta`` (s) from ``t``, marker slots,
    ``E = exp(gyro delta)`` per fix, the IMU specific force at ``t``, the master-pose part of their
    joint noise ``master_cov`` (3n x 3n, m^2), the master position covariance ``S_pB`` (m^2) and,
    when the rope is applied with this group, the attach point ``p_A`` at ``t``."""

    t: float
    fixes: list[int]
    delta: np.ndarray
    slots: list[int]
    E: np.ndarray
    accel: np.ndarray
    master_cov: np.ndarray
    S_pB: np.ndarray
    p_A: np.ndarray | None


@dataclass
class Action:
    """One thing to do at an epoch: ``kind`` in {frame, ahrs, output} and its index."""

    kind: str
    index: int


@dataclass
class Schedule:
    """Epochs (s), actions per epoch, IMU increments between epochs and per-measurement geometry."""

    epochs: np.ndarray
    actions: list[list[Action]]
    preintegrated: Preintegrated
    fixes: list[FiducialFix]
    groups: list[FrameGroup]
    fix_R_CG: np.ndarray
    fix_t_CB: np.ndarray
    fix_p_B: np.ndarray
    fix_omega_C: np.ndarray
    fix_v_B: np.ndarray
    ahrs_R: np.ndarray
    ahrs_t: np.ndarray
    output_t: np.ndarray
    marker_index: dict[int, int]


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
    S_pB_fix = np.einsum("ni,ij->nij", _master_sigma(flight, fix_t) ** 2, np.eye(3))
    # Frame groups.
    if options.exact_fix_times:
        members = [[i] for i in range(len(fixes))]
    else:
        by_frame: dict[int, list[int]] = {}
        for i, fix in enumerate(fixes):
            by_frame.setdefault(fix.frame, []).append(i)
        members = sorted(by_frame.values(), key=lambda idx: fix_t[idx[0]])
    group_t = np.array([float(np.mean(fix_t[idx])) for idx in members])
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
    starts = np.concatenate([[0], np.cumsum([len(idx) for idx in members])])
    groups = []
    for g, idx in enumerate(members):
        delta = all_delta[starts[g] : starts[g + 1]]
        E = all_E[starts[g] : starts[g + 1]]
        n = len(idx)
        master_cov = np.zeros((3 * n, 3 * n))
        if options.master_in_measurements:
            for a, i in enumerate(idx):
                for b, j in enumerate(idx):
                    block = R_CG[i] @ S_pB_fix[i] @ R_CG[j].T + J_att[i] @ S_att @ J_att[j].T
                    master_cov[3 * a : 3 * a + 3, 3 * b : 3 * b + 3] = block
        groups.append(FrameGroup(
            t=float(group_t[g]), fixes=idx, delta=delta, slots=[marker_index[fixes[i].marker] for i in idx], E=E,
            accel=flight.imu.accel[sample[g]], master_cov=master_cov,
            S_pB=S_pB_fix[idx[0]] if options.master_in_measurements else np.zeros((3, 3)),
            p_A=p_A_g[g] if g in rope_groups else None,
        ))
    ahrs_mask = (flight.ahrs.t > t0) & (flight.ahrs.t <= t_end)
    ahrs_idx = np.flatnonzero(ahrs_mask)[_thin(flight.ahrs.t[ahrs_mask], options.ahrs_interval)]
    ahrs_t = flight.ahrs.t[ahrs_idx]
    ahrs_R = Rotation.from_quat(flight.ahrs.quaternion[ahrs_idx][:, [1, 2, 3, 0]]).as_matrix()
    base = np.unique(np.concatenate([group_t, ahrs_t, [t0, t_end]]))
    gaps = np.diff(base)
    fillers = [np.linspace(a, b, int(np.ceil((b - a) / options.max_interval)) + 1)[1:-1]
               for a, b, g in zip(base[:-1], base[1:], gaps) if g > options.max_interval]
    epochs = np.unique(np.concatenate([base, *fillers])) if fillers else base
    # Output at the first epoch at or after each tick of the output clock (after its updates): no
    # extra propagation, and at most max_interval late.
    ticks = np.arange(t0, t_end + 1e-9, 1.0 / options.output_rate)
    output_t = epochs[np.unique(np.clip(np.searchsorted(epochs, ticks - 1e-12), 0, len(epochs) - 1))]
    actions: list[list[Action]] = [[] for _ in epochs]
    for kind, times in (("frame", group_t), ("ahrs", ahrs_t), ("output", output_t)):
        for i, e in enumerate(np.searchsorted(epochs, times)):  # exact: epochs contain these times
            actions[e].append(Action(kind, i))
    return Schedule(
        epochs=epochs, actions=actions, preintegrated=preintegrate(flight.imu, epochs), fixes=fixes, groups=groups,
        fix_R_CG=R_CG, fix_t_CB=np.broadcast_to(t_CB, (len(fixes), 3)), fix_p_B=p_B,
        fix_omega_C=omega_C, fix_v_B=v_B, ahrs_R=ahrs_R, ahrs_t=ahrs_t, output_t=output_t,
        marker_index=marker_index,
    )


def group_noise(schedule: Schedule, group: FrameGroup, velocity: np.ndarray, position: np.ndarray,
                options: FilterOptions) -> np.ndarray:
    """Joint noise covariance of a frame group's stacked measurement ``[y_1; ...; y_n; y_rope]``:
    vision covariances, the shared master-pose error (common to every fix of the frame and to the
    rope through the attach point), and the shared camera time-sync error."""
    n = len(group.fixes)
    dim = 3 * n + (1 if group.p_A is not None else 0)
    R = np.zeros((dim, dim))
    R[: 3 * n, : 3 * n] = group.master_cov
    rates = np.empty(3 * n)
    for a, i in enumerate(group.fixes):
        fix = schedule.fixes[i]
        R[3 * a : 3 * a + 3, 3 * a : 3 * a + 3] += fix.covariance_C
        w, y = schedule.fix_omega_C[i], fix.position_C
        # d y / d t = -omega x y + R_CG (v_L - v_B)
        rates[3 * a : 3 * a + 3] = schedule.fix_R_CG[i] @ (velocity - schedule.fix_v_B[i]) - np.array(
            [w[1] * y[2] - w[2] * y[1], w[2] * y[0] - w[0] * y[2], w[0] * y[1] - w[1] * y[0]])
    if options.time_sync_sigma > 0.0:
        R[: 3 * n, : 3 * n] += options.time_sync_sigma**2 * np.outer(rates, rates)
    if group.p_A is not None:
        u = position - group.p_A
        u = u / max(float(np.linalg.norm(u)), 1e-9)
        R[-1, -1] = options.rope_sigma**2 + u @ group.S_pB @ u
        for a, i in enumerate(group.fixes):
            # fix error -R_CG delta, rope error -u^T delta: covariance R_CG S u.
            cross = schedule.fix_R_CG[i] @ group.S_pB @ u
            R[3 * a : 3 * a + 3, -1] = cross
            R[-1, 3 * a : 3 * a + 3] = cross
    return R


def ahrs_covariance(flight: Flight, R_GL: np.ndarray, options: FilterOptions | None = None) -> np.ndarray:
    """AHRS noise about L's axes: flight.yaml roll/pitch and heading sigmas given about G's axes.

    With ``options`` (the covariance of a fused sample, not of the prior) each axis' variance is
    multiplied by the correlation factor :func:`fgloc.base.flight.correlated_sample_factor` for the AHRS sample
    interval ``options.ahrs_interval`` and the tilt / heading correlation times."""
    a = flight.config.ahrs
    tilt, heading = (a.roll_pitch_sigma, a.heading_sigma) if options is None else a.fused_sigmas(
        options.ahrs_interval, options.ahrs_tilt_correlation, options.ahrs_heading_correlation
    )
    return R_GL.T @ np.diag([tilt**2, tilt**2, heading**2]) @ R_GL


def initial_state(flight: Flight, schedule: Schedule, layout: StateLayout, options: FilterOptions) -> tuple[State, np.ndarray]:
    """Mean and covariance at the first fix: attitude from the AHRS, position from the fix with the
    nominal marker offset, velocity from the UAV's (the bird hangs below it), rope length, dt and
    t_LF at their nominal values; the covariance carries the fix, attitude and prior uncertainties
    with their cross terms (first order)."""
    config = flight.config
    fix = schedule.fixes[0]
    k = schedule.marker_index[fix.marker]
    R0 = Rotation.from_quat(flight.ahrs.quaternion[:, [1, 2, 3, 0]])
    i = int(np.clip(np.searchsorted(flight.ahrs.t, fix.t), 0, len(flight.ahrs.t) - 1))
    R_GL = so3.exp(np.asarray(options.initial_attitude_error, float)[None])[0] @ R0[i].as_matrix()
    R_CG, t_CB, p_B = schedule.fix_R_CG[0], schedule.fix_t_CB[0], schedule.fix_p_B[0]
    tf_nominal = [np.asarray(m.t_LF, float) for m in config.markers]
    p_F = fiducial_to_global(R_CG, t_CB, p_B, fix.position_C)
    p_L = p_F - R_GL @ tf_nominal[k]
    _, p_before = flight.master.interpolate(fix.t - 0.1)
    _, p_after = flight.master.interpolate(fix.t + 0.1)
    v0 = (p_after[0] - p_before[0]) / 0.2
    vector = np.concatenate([p_L, v0, [config.rope.length], np.zeros(3), *tf_nominal] + ([np.zeros(6)] if layout.imu_bias else []))
    n = layout.dim
    P = np.zeros((n, n))
    S_theta = (ahrs_covariance(flight, R_GL) if options.initial_attitude_sigma is None
               else options.initial_attitude_sigma**2 * np.eye(3))
    th, p, v, lt, dt = slice(0, 3), slice(3, 6), slice(6, 9), 9, slice(10, 13)
    tfk = slice(13 + 3 * k, 16 + 3 * k)
    sdt2, stf2 = options.initial_dt_sigma**2, options.initial_tf_sigma**2
    R_GC = R_CG.T
    # p_L = p_B + R_GC (y - t_CB - dt) - R_GL exp(theta) tf_k, linearized.
    J_theta = R_GL @ hat(tf_nominal[k])  # d p_L / d theta
    P[th, th] = S_theta
    P[p, p] = R_GC @ fix.covariance_C @ R_GC.T + sdt2 * np.eye(3) + stf2 * np.eye(3) + J_theta @ S_theta @ J_theta.T
    P[p, th] = J_theta @ S_theta
    P[th, p] = P[p, th].T
    P[v, v] = options.initial_velocity_sigma**2 * np.eye(3)
    P[lt, lt] = options.initial_rope_sigma**2
    P[dt, dt] = sdt2 * np.eye(3)
    P[p, dt] = -R_GC * sdt2
    P[dt, p] = P[p, dt].T
    for j in range(len(config.markers)):
        sl = slice(13 + 3 * j, 16 + 3 * j)
        P[sl, sl] = stf2 * np.eye(3)
    P[p, tfk] = -R_GL * stf2
    P[tfk, p] = P[p, tfk].T
    if layout.imu_bias:
        b = 3 + layout.bias
        sigma_g, sigma_a = (turn_on_bias_sigma(flight, options) if options.bias_prior_from_flight
                            else (options.initial_gyro_bias_sigma, options.initial_accel_bias_sigma))
        P[b : b + 3, b : b + 3] = sigma_g**2 * np.eye(3)
        P[b + 3 : b + 6, b + 3 : b + 6] = sigma_a**2 * np.eye(3)
    return State(R_GL[None].copy(), vector), 0.5 * (P + P.T)


def turn_on_bias_sigma(flight: Flight, options: FilterOptions) -> tuple[float, float]:
    """One-sigma turn-on (residual) IMU bias levels (gyro rad/s, accel m/s^2): flight.yaml's
    ``metadata.imu_initial_bias_sigma`` when the flight states them (the simulator does; a datasheet
    would), else the options' bias priors ``initial_gyro_bias_sigma``/``initial_accel_bias_sigma``."""
    stated = flight.config.metadata.get("imu_initial_bias_sigma") or {}
    try:
        gyro = float(stated.get("gyro", options.initial_gyro_bias_sigma))
        accel = float(stated.get("accel", options.initial_accel_bias_sigma))
    except (AttributeError, TypeError, ValueError):
        return options.initial_gyro_bias_sigma, options.initial_accel_bias_sigma
    return gyro, accel


def bias_equivalent_densities(flight: Flight, options: FilterOptions) -> tuple[float, float]:
    """White-noise densities (gyro rad/s/sqrt(Hz), accel m/s^2/sqrt(Hz)) equivalent to the IMU biases
    the paper's state does not carry.

    A bias ``b`` that stays constant over a window ``T_w`` integrates to an angle (velocity) error
    ``b T_w`` of variance ``sigma_b^2 T_w^2``; white noise of density ``q`` integrates to ``q^2 T_w``.
    Equal variances at the window give ``q^2 = sigma_b^2 T_w``. The bias level ``sigma_b^2`` is the
    turn-on level (:func:`turn_on_bias_sigma`) plus the flight-averaged growth of flight.yaml's bias
    random walk, ``sigma_rw^2 D / 2`` over a flight of ``D`` s.

    The window (:func:`bias_window`): the camera pins the bird's position every frame, so a bias
    matters only through what the filter infers from the IMU's dynamics against the camera (how it
    separates rope length from the camera offset along the rope, and velocity): the bird's
    motion relative to the UAV is the pendulum swing, so the time scale over which the IMU's
    integrated motion is compared with the camera is one swing period ``2 pi sqrt(l / g)`` of the
    nominal rope (5.3 s for 7 m). Over shorter spans the white equivalent overstates the bias' effect,
    over longer spans (where the camera has long corrected it) it understates it."""
    imu = flight.config.imu
    duration = float(flight.imu.t[-1] - flight.imu.t[0]) if len(flight.imu.t) > 1 else 0.0
    gyro0, accel0 = turn_on_bias_sigma(flight, options)
    var_g = gyro0**2 + imu.gyro_bias_random_walk**2 * duration / 2.0
    var_a = accel0**2 + imu.accel_bias_random_walk**2 * duration / 2.0
    window = bias_window(flight, options)
    return float(np.sqrt(var_g * window)), float(np.sqrt(var_a * window))


def bias_window(flight: Flight, options: FilterOptions) -> float:
    """Window (s) of :func:`bias_equivalent_densities`: ``options.bias_window``, or when None the
    pendulum period ``2 pi sqrt(l / g)`` of flight.yaml's nominal rope length ``l``."""
    if options.bias_window is not None:
        return float(options.bias_window)
    return float(2.0 * np.pi * np.sqrt(flight.config.rope.length / -GRAVITY[2]))


def process_noise(flight: Flight, options: FilterOptions, imu_bias: bool = False) -> ProcessNoise:
    """Process noise densities from flight.yaml's IMU and the options' random walks. Without IMU bias
    states (``imu_bias`` False) and with ``options.bias_equivalent_noise``, the gyro and accel
    densities add (in quadrature) the bias-equivalent white noise of
    :func:`bias_equivalent_densities`."""
    imu = flight.config.imu
    gyro = imu.gyro_noise_density * options.imu_noise_scale
    accel = imu.accel_noise_density * options.imu_noise_scale
    if options.bias_equivalent_noise and not imu_bias:
        q_g, q_a = bias_equivalent_densities(flight, options)
        gyro, accel = float(np.hypot(gyro, q_g)), float(np.hypot(accel, q_a))
    return ProcessNoise(
        gyro=gyro, accel=accel,
        rope=options.rope_density, dt=options.dt_density, tf=options.tf_density,
        gyro_bias=imu.gyro_bias_random_walk, accel_bias=imu.accel_bias_random_walk,
    )


def consider_covariance(flight: Flight, t: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Master (UAV GNSS/INS) position and attitude uncertainty mapped to the bird position (N,3,3)
    [m^2] (see the module docstring)."""
    master, gnss = flight.master, flight.config.gnss
    sigma = np.empty((len(t), 3))
    for k, name in enumerate(("east", "north", "up")):
        column = master.std.get(name)
        sigma[:, k] = np.interp(t, master.t, column) if column is not None else gnss.position_sigma
    S = np.einsum("ni,ij->nij", sigma**2, np.eye(3))
    _, p_B = master.interpolate(t)
    lever = hat(position - p_B)
    S_att = np.diag([gnss.roll_pitch_sigma**2, gnss.roll_pitch_sigma**2, gnss.heading_sigma**2])
    return S + np.einsum("nij,jk,nlk->nil", lever, S_att, lever)


def trajectory_from_samples(flight: Flight, t: np.ndarray, rotations: np.ndarray, vectors: np.ndarray,
                            covariances: np.ndarray, consider: np.ndarray | None) -> tuple[Trajectory, np.ndarray]:
    """Estimate trajectory (with std columns) from output samples in the manifold layout: rotations
    (N,3,3), vector parts (N, 10+3m), tangent covariances (N, dim, dim)."""
    q = Rotation.from_matrix(rotations).as_quat()[:, [3, 0, 1, 2]]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    std = np.sqrt(np.clip(np.diagonal(covariances, axis1=1, axis2=2), 0.0, None))
    P_pos = covariances[:, 3:6, 3:6]
    if consider is not None:
        P_pos = P_pos + consider
    columns = {"rope_length": vectors[:, 6]}
    stds = {}
    for k, axis in enumerate("xyz"):
        columns[f"dt_{axis}"] = vectors[:, 7 + k]
        stds[f"dt_{axis}"] = std[:, 10 + k]
    for j, marker in enumerate(flight.config.markers):
        for k, axis in enumerate("xyz"):
            columns[f"tf{marker.id}_{axis}"] = vectors[:, 10 + 3 * j + k]
            stds[f"tf{marker.id}_{axis}"] = std[:, 13 + 3 * j + k]
    m = len(flight.config.markers)
    if vectors.shape[1] >= 16 + 3 * m:  # IMU bias states
        b = 10 + 3 * m
        for k, axis in enumerate("xyz"):
            columns[f"bg_{axis}"], stds[f"bg_{axis}"] = vectors[:, b + k], std[:, 3 + b + k]
            columns[f"ba_{axis}"], stds[f"ba_{axis}"] = vectors[:, b + 3 + k], std[:, 3 + b + 3 + k]
    pos_std = np.sqrt(np.diagonal(P_pos, axis1=1, axis2=2))
    std_columns = {"east": pos_std[:, 0], "north": pos_std[:, 1], "up": pos_std[:, 2],
                   "ve": std[:, 6], "vn": std[:, 7], "vu": std[:, 8], "rope_length": std[:, 9]}
    std_columns.update(stds)
    trajectory = Trajectory(t=t, position=vectors[:, 0:3].copy(), quaternion=q, velocity=vectors[:, 3:6].copy(),
                            columns=columns, std=std_columns)
    return trajectory, P_pos


class _Gate:
    """Chi-square gate per measurement stream, with the forced-acceptance recovery rule."""

    def __init__(self, options: FilterOptions):
        self.options = options
        self.run: dict[str, int] = {}
        self.thresholds: dict[int, float] = {}

    def threshold(self, stream: str, dof: int) -> float | None:
        if self.options.gate_probability is None:
            return None
        if self.run.get(stream, 0) >= self.options.max_consecutive_gated:
            return None
        if dof not in self.thresholds:
            self.thresholds[dof] = float(chi2.ppf(self.options.gate_probability, dof))
        return self.thresholds[dof]

    def record(self, stream: str, gated: bool) -> bool:
        """Returns True when this acceptance was forced."""
        forced = not gated and self.run.get(stream, 0) >= self.options.max_consecutive_gated
        self.run[stream] = self.run.get(stream, 0) + 1 if gated else 0
        return forced


class _Tally:
    """Counts of used, gated and forced measurements per kind, and the per-update records, kept
    the same way by the manifold filter and the vector-space baseline."""

    def __init__(self, gate: _Gate):
        self.gate = gate
        self.used = {k.value: 0 for k in MeasurementKind}
        self.gated = {k.value: 0 for k in MeasurementKind}
        self.forced = {k.value: 0 for k in MeasurementKind}
        self.updates: list[tuple[float, str, float, bool]] = []

    def record(self, t: float, stream: str, kind: str, nis: float, rejected: bool, accepted: bool) -> None:
        """One measurement block's outcome: gated (rejected), used (part of an accepted update)."""
        if self.gate.record(stream, rejected):
            self.forced[kind] += 1
        if rejected:
            self.gated[kind] += 1
        elif accepted:
            self.used[kind] += 1
        self.updates.append((t, kind, nis, accepted and not rejected))


@dataclass
class FrameBlocks:
    """One camera frame stacked as one measurement: each marker's fix (3 rows) and, when present,
    the rope pseudo-measurement (1 row), with the gating block, stream and kind of each part."""

    y: np.ndarray
    R: np.ndarray
    streams: list[str]
    kinds: list[MeasurementKind]
    blocks: list[np.ndarray]
    gates: list[float | None]
    R_CG: np.ndarray
    p_B: np.ndarray


def frame_blocks(schedule: Schedule, group, velocity: np.ndarray, position: np.ndarray,
                 options: FilterOptions, gate: _Gate) -> FrameBlocks:
    """The stacked measurement of one frame group at the current velocity and position estimate."""
    idx = group.fixes
    has_rope = group.p_A is not None
    y = np.concatenate([schedule.fixes[i].position_C for i in idx] + ([np.zeros(1)] if has_rope else []))
    streams = [f"marker{schedule.fixes[i].marker}" for i in idx] + (["rope"] if has_rope else [])
    kinds = [MeasurementKind.FIDUCIAL] * len(idx) + ([MeasurementKind.ROPE] if has_rope else [])
    blocks = [np.arange(3 * a, 3 * a + 3) for a in range(len(idx))] + ([np.array([3 * len(idx)])] if has_rope else [])
    return FrameBlocks(
        y=y,
        R=group_noise(schedule, group, velocity, position, options),
        streams=streams,
        kinds=kinds,
        blocks=blocks,
        gates=[gate.threshold(stream, len(block)) for stream, block in zip(streams, blocks)],
        R_CG=schedule.fix_R_CG[idx],
        p_B=schedule.fix_p_B[idx],
    )


def prepare(flight: Flight, options: FilterOptions) -> tuple[list[FiducialFix], Schedule]:
    """Fixes and schedule, with the checks every method needs."""
    if flight.conics is None or len(flight.conics) == 0:
        raise EstimationError("flight has no conics: nothing to filter (run the vision stage or simulate conics)")
    fixes = fiducial_fixes(flight, options.measurements)
    if not fixes:
        raise EstimationError("no usable fiducial fix in the flight's conics")
    return fixes, build_schedule(flight, fixes, options)


def run_manifold_filter(flight: Flight, options: FilterOptions = FilterOptions(),
                        progress: Callable[[float], None] | None = None, imu_bias: bool = False) -> FilterResult:
    """The paper's UKF on Lie groups over a flight (see :func:`run_filter`); ``imu_bias`` adds the
    bias states (:attr:`FilterMethod.UKF_BIAS`)."""
    started = time.perf_counter()
    fixes, schedule = prepare(flight, options)
    layout = StateLayout(flight.config.marker_ids, imu_bias)
    ukf = UnscentedFilter(layout.space, options.unscented)
    noise = process_noise(flight, options, imu_bias)
    mean, P = initial_state(flight, schedule, layout, options)
    gate = _Gate(options)
    tally = _Tally(gate)
    n_out = len(schedule.output_t)
    out_R = np.zeros((n_out, 3, 3))
    out_x = np.zeros((n_out, layout.space.n_vec))
    out_P = np.zeros((n_out, layout.dim, layout.dim))
    pre = schedule.preintegrated
    t_CB = schedule.fix_t_CB[0]
    n_epochs = len(schedule.epochs)
    report_every = max(1, n_epochs // 200)
    for e in range(n_epochs):
        if e > 0:
            T = float(pre.T[e - 1])
            dR, dv, dp = pre.dR[e - 1], pre.dv[e - 1], pre.dp[e - 1]
            mean, P = ukf.propagate(mean, P, lambda pts, w: process(pts, w, layout, dR, dv, dp, T), noise.variances(layout, T))
        t = float(schedule.epochs[e])
        for action in schedule.actions[e]:
            if action.kind == "output":
                out_R[action.index] = mean.rotations[0]
                out_x[action.index] = mean.vector
                out_P[action.index] = P
            elif action.kind == "frame":
                group = schedule.groups[action.index]
                frame = frame_blocks(schedule, group, mean.vector[3:6], mean.vector[0:3], options, gate)
                h = lambda pts, w, g=group, R_CG=frame.R_CG, p_B=frame.p_B: frame_model(  # noqa: E731
                    pts, w, g.slots, g.delta, g.E, g.accel, R_CG, t_CB, p_B, g.p_A)
                mean, P, result = ukf.update(mean, P, h, frame.y, frame.R, blocks=frame.blocks, block_gates=frame.gates)
                for stream, kind, nis, rejected in zip(frame.streams, frame.kinds, result.block_nis, result.block_gated):
                    tally.record(t, stream, kind.value, nis, rejected, result.accepted)
            else:
                R_ref = schedule.ahrs_R[action.index]
                h = lambda pts, w, R_ref=R_ref: ahrs_model(pts, w, R_ref)  # noqa: E731
                mean, P, result = ukf.update(mean, P, h, np.zeros(3), ahrs_covariance(flight, R_ref, options),
                                             gate=gate.threshold("ahrs", 3))
                tally.record(t, "ahrs", MeasurementKind.AHRS.value, result.nis, result.gated, result.accepted)
        if progress is not None and (e % report_every == 0 or e == n_epochs - 1):
            progress((e + 1) / n_epochs)
    consider = consider_covariance(flight, schedule.output_t, out_x[:, 0:3]) if options.master_consider else None
    trajectory, P_pos = trajectory_from_samples(flight, schedule.output_t, out_R, out_x, out_P, consider)
    return FilterResult(
        trajectory=trajectory, method=FilterMethod.UKF_BIAS if imu_bias else FilterMethod.UKF, used=tally.used, gated=tally.gated, forced=tally.forced,
        runtime=time.perf_counter() - started, position_covariance=P_pos, diagnostics=ukf.diagnostics,
        edge_noise_px=fixes[0].edge_noise_px, updates=tally.updates,
    )


def run_filter(flight: Flight, method: FilterMethod = FilterMethod.UKF, options: FilterOptions = FilterOptions(),
               progress: Callable[[float], None] | None = None) -> FilterResult:
    """Filter a flight's conics, IMU, AHRS and master solution into the bird's trajectory.

    ``method``: :attr:`FilterMethod.UKF` (paper's UKF on Lie groups, the paper's state),
    :attr:`FilterMethod.UKF_BIAS` (the same with IMU bias states) or :attr:`FilterMethod.UKF_VECTOR`
    (additive-quaternion baseline in filterpy). ``progress`` is called with the fraction done.
    Raises :class:`fgloc.base.errors.EstimationError` when the flight has no usable conics."""
    method = FilterMethod(method)
    if method in (FilterMethod.UKF, FilterMethod.UKF_BIAS):
        return run_manifold_filter(flight, options, progress, imu_bias=method is FilterMethod.UKF_BIAS)
    from fgloc.estimation.ukf.vector_baseline import run_vector_filter

    return run_vector_filter(flight, options, progress)
