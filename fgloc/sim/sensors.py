"""Sensor models: bird IMU, bird AHRS, UAV GNSS/INS, and the random processes behind their errors.

IMU sample convention (important for anyone integrating ``imu.csv``): the sample stamped ``t_k``
is the *mean* angular rate and specific force over ``[t_k, t_k+1]``, as delivered by a real IMU's
coning/sculling-compensated delta-angle and delta-velocity outputs, expressed in the body frame at
``t_k``::

    gyro_k  = log(R_GL(t_k)^T R_GL(t_k+1))^v / dt
    accel_k = R_GL(t_k)^T ((v(t_k+1) - v(t_k)) / dt - g)

so that the standard discrete propagation ``R <- R exp(gyro dt)``, ``v <- v + (R accel + g) dt``,
``p <- p + v dt + (R accel + g) dt^2 / 2`` (GTSAM's, the UKF's) reproduces the noise-free truth
exactly for R and v and to second order for p. To first order these are the instantaneous rate and
specific force at ``t_k + dt/2`` (``tests/test_sim_dynamics.py`` checks both statements).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from fgloc.base.geometry.so3 import exp, matrix_to_quaternion

GRAVITY = np.array([0.0, 0.0, -9.80665])


def gauss_markov(rng: np.random.Generator, n: int, dt: float, sigma: np.ndarray | float, tau: float, dims: int = 3) -> np.ndarray:
    """(n, dims) stationary first-order Gauss-Markov process with standard deviation ``sigma`` and
    correlation time ``tau`` (s), sampled every ``dt`` s (exact discretization)."""
    sigma = np.broadcast_to(np.asarray(sigma, float), (dims,))
    phi = np.exp(-dt / tau)
    drive = sigma * np.sqrt(1.0 - phi * phi)
    noise = rng.standard_normal((n, dims)) * drive
    noise[0] = rng.standard_normal(dims) * sigma
    return lfilter([1.0], [1.0, -phi], noise, axis=0)


def random_walk(rng: np.random.Generator, n: int, dt: float, density: float, initial_sigma: float, dims: int = 3) -> np.ndarray:
    """(n, dims) random walk whose increments over ``dt`` have sigma ``density * sqrt(dt)``
    (``density`` in units/sqrt(s)), started from a normal draw of ``initial_sigma``."""
    steps = rng.standard_normal((n, dims)) * density * np.sqrt(dt)
    steps[0] = rng.standard_normal(dims) * initial_sigma
    return np.cumsum(steps, axis=0)


def imu_increments(R_GL: np.ndarray, velocity: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact noise-free IMU samples (module docstring) from N+1 true attitudes and velocities at
    uniformly spaced times: returns (N, 3) gyro (rad/s) and (N, 3) accel (m/s^2)."""
    relative = np.einsum("nji,njk->nik", R_GL[:-1], R_GL[1:])
    gyro = Rotation.from_matrix(relative).as_rotvec() / dt
    world_specific_force = (velocity[1:] - velocity[:-1]) / dt - GRAVITY
    accel = np.einsum("nji,nj->ni", R_GL[:-1], world_specific_force)
    return gyro, accel


@dataclass(frozen=True)
class ImuSpec:
    """Bird IMU error model (ADIS16488 class). Angle random walk (deg/sqrt(h)), gyro bias
    instability (deg/h), velocity random walk (m/s/sqrt(h)), accel bias instability (mg), the time
    over which the bias random walk reaches the instability level (s), initial (turn-on residual)
    bias sigmas (deg/h, mg), rate (Hz)."""

    arw_deg_sqrt_h: float = 0.3
    gyro_bias_instability_deg_h: float = 5.0
    vrw_m_s_sqrt_h: float = 0.029
    accel_bias_instability_mg: float = 0.07
    bias_time: float = 100.0
    gyro_initial_bias_deg_h: float = 10.0
    accel_initial_bias_mg: float = 0.2
    rate: float = 200.0

    @property
    def gyro_noise_density(self) -> float:
        """rad/s/sqrt(Hz)."""
        return np.radians(self.arw_deg_sqrt_h) / 60.0

    @property
    def accel_noise_density(self) -> float:
        """m/s^2/sqrt(Hz)."""
        return self.vrw_m_s_sqrt_h / 60.0

    @property
    def gyro_bias_random_walk(self) -> float:
        """rad/s^2/sqrt(Hz): drifts by the bias instability in ``bias_time``."""
        return np.radians(self.gyro_bias_instability_deg_h) / 3600.0 / np.sqrt(self.bias_time)

    @property
    def accel_bias_random_walk(self) -> float:
        """m/s^3/sqrt(Hz)."""
        return self.accel_bias_instability_mg * 1e-3 * 9.80665 / np.sqrt(self.bias_time)


@dataclass(frozen=True)
class AhrsSpec:
    """Bird AHRS error model: roll/pitch sigma (deg, Gauss-Markov with ``tilt_tau`` s), heading sigma
    (deg, slow Gauss-Markov drift with ``heading_tau`` s), white jitter (deg), rate (Hz)."""

    roll_pitch_deg: float = 0.2
    heading_deg: float = 1.0
    tilt_tau: float = 5.0
    heading_tau: float = 60.0
    jitter_deg: float = 0.03
    rate: float = 100.0


@dataclass(frozen=True)
class GnssSpec:
    """UAV GNSS/INS (post-processed RTK) error model: position sigma (m, Gauss-Markov with
    ``position_tau`` s, plus ``position_white`` m), roll/pitch and heading sigma (deg, Gauss-Markov
    with ``attitude_tau`` s), rate (Hz)."""

    position_sigma: float = 0.015
    position_tau: float = 20.0
    position_white: float = 0.002
    roll_pitch_deg: float = 0.015
    heading_deg: float = 0.05
    attitude_tau: float = 30.0
    rate: float = 100.0


@dataclass
class ImuMeasurements:
    """Simulated IMU output and the true biases in it."""

    gyro: np.ndarray
    accel: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray


def simulate_imu(rng: np.random.Generator, gyro: np.ndarray, accel: np.ndarray, spec: ImuSpec, perfect: bool) -> ImuMeasurements:
    """Add white noise (density / sqrt(dt): the mean of white noise over a sample interval) and
    random-walk biases to exact IMU samples."""
    n = len(gyro)
    dt = 1.0 / spec.rate
    if perfect:
        zero = np.zeros((n, 3))
        return ImuMeasurements(gyro.copy(), accel.copy(), zero, zero.copy())
    bg = random_walk(rng, n, dt, spec.gyro_bias_random_walk, np.radians(spec.gyro_initial_bias_deg_h) / 3600.0)
    ba = random_walk(rng, n, dt, spec.accel_bias_random_walk, spec.accel_initial_bias_mg * 1e-3 * 9.80665)
    gyro_noise = rng.standard_normal((n, 3)) * spec.gyro_noise_density / np.sqrt(dt)
    accel_noise = rng.standard_normal((n, 3)) * spec.accel_noise_density / np.sqrt(dt)
    return ImuMeasurements(gyro + bg + gyro_noise, accel + ba + accel_noise, bg, ba)


def simulate_ahrs(rng: np.random.Generator, R_GL: np.ndarray, spec: AhrsSpec, perfect: bool) -> np.ndarray:
    """(N, 4) AHRS quaternions ``R_GL`` perturbed in G: ``exp([e_x, e_y, e_psi]) R_GL`` with
    correlated tilt errors and a slowly drifting heading error."""
    if perfect:
        return matrix_to_quaternion(R_GL)
    n = len(R_GL)
    dt = 1.0 / spec.rate
    tilt = gauss_markov(rng, n, dt, np.radians(spec.roll_pitch_deg), spec.tilt_tau, dims=2)
    heading = gauss_markov(rng, n, dt, np.radians(spec.heading_deg), spec.heading_tau, dims=1)
    jitter = rng.standard_normal((n, 3)) * np.radians(spec.jitter_deg)
    error = np.column_stack([tilt, heading]) + jitter
    return matrix_to_quaternion(exp(error) @ R_GL)


def simulate_gnss_ins(
    rng: np.random.Generator, R_GB: np.ndarray, p_B: np.ndarray, spec: GnssSpec, perfect: bool
) -> tuple[np.ndarray, np.ndarray]:
    """UAV GNSS/INS solution: (N, 3) positions and (N, 4) quaternions with time-correlated errors."""
    if perfect:
        return p_B.copy(), matrix_to_quaternion(R_GB)
    n = len(p_B)
    dt = 1.0 / spec.rate
    position = p_B + gauss_markov(rng, n, dt, spec.position_sigma, spec.position_tau) + rng.standard_normal((n, 3)) * spec.position_white
    sig = np.radians([spec.roll_pitch_deg, spec.roll_pitch_deg, spec.heading_deg])
    error = gauss_markov(rng, n, dt, sig, spec.attitude_tau)
    return position, matrix_to_quaternion(exp(error) @ R_GB)
