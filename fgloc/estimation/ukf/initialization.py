"""The filter's state and covariance at the first fix."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.base.flight import Flight
from fgloc.base.geometry import so3
from fgloc.base.geometry.so3 import hat
from fgloc.estimation.measurements import fiducial_to_global
from fgloc.estimation.ukf.core import State
from fgloc.estimation.ukf.noise import ahrs_covariance, turn_on_bias_sigma
from fgloc.estimation.ukf.options import FilterOptions
from fgloc.estimation.ukf.schedule import Schedule
from fgloc.estimation.ukf.slung_load import StateLayout


def initial_state(flight: Flight, schedule: Schedule, layout: StateLayout, options: FilterOptions) -> tuple[State, np.ndarray]:
    """Mean and covariance at the first fix: attitude from the AHRS, position from the fix with the
    nominal marker offset, velocity from the UAV's (the bird hangs below it), rope length, dt and
    t_LF at their nominal values; the covariance carries the fix, attitude and prior uncertainties
    with their cross terms (first order)."""
    config = flight.config
    fix = schedule.fixes[0]
    k = schedule.marker_index[fix.marker]
    R0 = Rotation.from_quat(so3.wxyz_to_xyzw(flight.ahrs.quaternion))
    i = int(np.clip(np.searchsorted(flight.ahrs.t, fix.t), 0, len(flight.ahrs.t) - 1))
    R_GL = so3.exp(np.asarray(options.initial_attitude_error, float)[None])[0] @ R0[i].as_matrix()
    R_CG, t_CB, p_B = schedule.fix_R_CG[0], schedule.fix_t_CB[0], schedule.fix_p_B[0]
    tf_nominal = [np.asarray(m.t_LF, float) for m in config.markers]
    p_F = fiducial_to_global(R_CG, t_CB, p_B, fix.position_C)
    p_L = p_F - R_GL @ tf_nominal[k]
    _, p_before = flight.master.interpolate(fix.t - 0.1)
    _, p_after = flight.master.interpolate(fix.t + 0.1)
    v0 = (p_after[0] - p_before[0]) / 0.2
    vector = np.concatenate([p_L, v0, [config.rope.length], np.zeros(3), *tf_nominal] + ([np.zeros(6)] if layout.imu_bias else [])
                            + ([np.zeros(1)] if layout.clock else []) + [np.zeros(layout.scales)])
    n = layout.dim
    P = np.zeros((n, n))
    S_theta = (ahrs_covariance(flight, R_GL) if options.initial_attitude_sigma is None
               else options.initial_attitude_sigma**2 * np.eye(3))
    th, p, v, lt, dt = slice(0, 3), slice(3, 6), slice(6, 9), 9, slice(10, 13)
    tfk = slice(13 + 3 * k, 16 + 3 * k)
    priors = config.priors
    sdt2 = (priors.lever_arm if options.initial_dt_sigma is None else options.initial_dt_sigma) ** 2
    stf2 = (priors.marker_position if options.initial_tf_sigma is None else options.initial_tf_sigma) ** 2
    R_GC = R_CG.T
    # p_L = p_B + R_GC (y - t_CB - dt) - R_GL exp(theta) tf_k, linearized.
    J_theta = R_GL @ hat(tf_nominal[k])  # d p_L / d theta
    P[th, th] = S_theta
    P[p, p] = R_GC @ fix.covariance_C @ R_GC.T + sdt2 * np.eye(3) + stf2 * np.eye(3) + J_theta @ S_theta @ J_theta.T
    P[p, th] = J_theta @ S_theta
    P[th, p] = P[p, th].T
    P[v, v] = options.initial_velocity_sigma**2 * np.eye(3)
    P[lt, lt] = (priors.rope_length if options.initial_rope_sigma is None else options.initial_rope_sigma) ** 2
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
    if layout.clock:
        P[3 + layout.tau, 3 + layout.tau] = options.time_offset_prior_sigma**2
    for j in range(layout.scales):  # the stationary process: its own sigma from the start
        P[3 + layout.scale_start + j, 3 + layout.scale_start + j] = options.radius_scale_sigma**2
    return State(R_GL[None].copy(), vector), 0.5 * (P + P.T)
