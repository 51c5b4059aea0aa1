"""Noise of the filter: the frame's joint measurement noise, the AHRS noise, the process noise
(with the white equivalent of the IMU biases the paper's state does not carry) and the UAV
master-pose consider term.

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
:func:`fgloc.base.gauss_markov.correlated_sample_factor`. :attr:`FilterMethod.UKF_BIAS` estimates the biases instead.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numba import njit

from fgloc.base.flight import Flight
from fgloc.base.geometry.so3 import hat
from fgloc.estimation.ukf.options import FilterOptions
from fgloc.estimation.ukf.schedule import Schedule
from fgloc.estimation.ukf.slung_load import GRAVITY, ProcessNoise


def group_noise(schedule: Schedule, index: int, velocity: np.ndarray, position: np.ndarray,
                options: FilterOptions, clock_state: bool = False) -> np.ndarray:
    """Joint noise covariance of frame group ``index``'s stacked measurement ``[y_1; ...; y_n; y_rope]``:
    vision covariances with the schedule's vision floor, the shared master-pose error (common to every fix of the frame and to the
    rope through the attach point), and the shared camera time-sync error (white; not with
    ``clock_state``, where the time offset is a state and the model carries it). Exactly symmetric."""
    frames = schedule.frames
    members = frames.fixes(index)
    time_sync2 = options.time_sync_sigma**2 if options.time_sync_sigma > 0.0 and not clock_state else 0.0
    return _group_noise_kernel(members, schedule.fix_R_CG, schedule.fix_S_pB, schedule.fix_J_att, schedule.S_att, schedule.fix_cov,
                               schedule.vision_floor**2, schedule.fix_omega_C, schedule.fix_y, schedule.fix_v_B,
                               np.ascontiguousarray(velocity, dtype=float), np.ascontiguousarray(position, dtype=float),
                               bool(frames.rope[index]), frames.p_A[index], frames.S_pB[index], time_sync2, schedule.rope_sigma**2)


@njit(cache=True)
def _group_noise_kernel(members, R_CG, S_pB_fix, J_att, S_att, cov, floor2, omega_C, y, v_B, velocity, position, has_rope,
                        p_A, S_pB, time_sync2, rope_sigma2):
    """:func:`group_noise` compiled (it was the largest part of a frame update's setup). Fix ``i``'s
    block with fix ``j``'s: ``R_CG_i S_pB_i R_CG_j^T + J_i S_att J_j^T`` (the master pose), plus on
    the diagonal the fix's covariance and the floor; the time-sync term ``s^2 r r^T`` with the
    fixes' rates of change ``r = R_CG (v_L - v_B) - omega_C x y``; the rope's variance and its
    covariance ``R_CG S_pB u`` with the fixes (``u`` the rope's direction)."""
    n = members.shape[0]
    dim = 3 * n + (1 if has_rope else 0)
    R = np.zeros((dim, dim))
    left = np.empty((3, 3))
    left_att = np.empty((3, 3))
    for a in range(n):
        i = members[a]
        for r in range(3):
            for k in range(3):
                left[r, k] = R_CG[i, r, k] * S_pB_fix[i, k]
                left_att[r, k] = J_att[i, r, 0] * S_att[0, k] + J_att[i, r, 1] * S_att[1, k] + J_att[i, r, 2] * S_att[2, k]
        for b in range(a, n):
            j = members[b]
            for r in range(3):
                for c in range(3):
                    master = left[r, 0] * R_CG[j, c, 0] + left[r, 1] * R_CG[j, c, 1] + left[r, 2] * R_CG[j, c, 2]
                    attitude = left_att[r, 0] * J_att[j, c, 0] + left_att[r, 1] * J_att[j, c, 1] + left_att[r, 2] * J_att[j, c, 2]
                    R[3 * a + r, 3 * b + c] = master + attitude
        for r in range(3):
            for c in range(3):
                R[3 * a + r, 3 * a + c] += cov[i, r, c] + (floor2[r] if r == c else 0.0)
    if time_sync2 > 0.0:
        rates = np.empty(3 * n)
        for a in range(n):
            i = members[a]
            w = omega_C[i]
            yi = y[i]
            turn = (w[1] * yi[2] - w[2] * yi[1], w[2] * yi[0] - w[0] * yi[2], w[0] * yi[1] - w[1] * yi[0])
            for r in range(3):
                moving = (R_CG[i, r, 0] * (velocity[0] - v_B[i, 0]) + R_CG[i, r, 1] * (velocity[1] - v_B[i, 1])
                          + R_CG[i, r, 2] * (velocity[2] - v_B[i, 2]))
                rates[3 * a + r] = moving - turn[r]
        for r in range(3 * n):
            for c in range(r, 3 * n):
                R[r, c] += time_sync2 * (rates[r] * rates[c])
    for r in range(3 * n):
        for c in range(r + 1, 3 * n):
            R[c, r] = R[r, c]
    if has_rope:
        u = np.empty(3)
        norm = 0.0
        for k in range(3):
            u[k] = position[k] - p_A[k]
            norm += u[k] * u[k]
        norm = max(np.sqrt(norm), 1e-9)
        for k in range(3):
            u[k] = u[k] / norm
        Su = np.empty(3)
        for k in range(3):
            Su[k] = u[0] * S_pB[0, k] + u[1] * S_pB[1, k] + u[2] * S_pB[2, k]
        R[dim - 1, dim - 1] = rope_sigma2 + (Su[0] * u[0] + Su[1] * u[1] + Su[2] * u[2])
        for a in range(n):
            i = members[a]
            for r in range(3):
                # fix error -R_CG delta, rope error -u^T delta: covariance R_CG S u.
                acc = 0.0
                for l in range(3):
                    acc += (R_CG[i, r, 0] * S_pB[0, l] + R_CG[i, r, 1] * S_pB[1, l] + R_CG[i, r, 2] * S_pB[2, l]) * u[l]
                R[3 * a + r, dim - 1] = acc
                R[dim - 1, 3 * a + r] = acc
    return R


def ahrs_covariance(flight: Flight, R_GL: np.ndarray, options: FilterOptions | None = None) -> np.ndarray:
    """AHRS noise about L's axes: flight.yaml roll/pitch and heading sigmas given about G's axes.

    With ``options`` (the covariance of a fused sample, not of the prior) each axis' variance is
    multiplied by the correlation factor :func:`fgloc.base.gauss_markov.correlated_sample_factor` for the AHRS sample
    interval ``options.ahrs_interval`` and the tilt / heading correlation times."""
    a = flight.config.ahrs
    tilt, heading = (a.roll_pitch_sigma, a.heading_sigma) if options is None else a.fused_sigmas(
        options.ahrs_interval, options.ahrs_tilt_correlation, options.ahrs_heading_correlation
    )
    return R_GL.T @ np.diag([tilt**2, tilt**2, heading**2]) @ R_GL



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
        gyro_bias=imu.gyro_bias_random_walk, accel_bias=imu.accel_bias_random_walk, clock=options.time_offset_density,
        scale_sigma=options.radius_scale_sigma, scale_time=options.radius_scale_time,
    )


def gap_process_noise(noise: ProcessNoise, options: FilterOptions) -> ProcessNoise:
    """The process noise inside an IMU gap: gyro and accel densities raised to the options' gap
    levels (what a swinging bird does unseen), the parameters' random walks as always."""
    return replace(noise, gyro=max(noise.gyro, options.gap_rotation_rate), accel=max(noise.accel, options.gap_acceleration))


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
