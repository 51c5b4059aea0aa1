"""The simulator: scenario -> ground truth (World) and a conic-level flight (Flight).

Random draws come from independent child streams of one ``numpy.random.SeedSequence(seed)`` (path,
wind, hidden errors, IMU, AHRS, GNSS/INS, conics), so the same seed always gives the same flight and
turning one effect off does not reshuffle the others. No global random state is touched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pandas as pd
from scipy.interpolate import CubicSpline, make_interp_spline
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from fgloc import __version__
from fgloc.base.atomic import OutputKind, atomic_directory, atomic_write_csv
from fgloc.base.errors import SimulationError
from fgloc.base.flight import (
    AttitudeNoise,
    AttitudeSeries,
    CameraConfig,
    ConicSeries,
    Extrinsics,
    Flight,
    FlightConfig,
    FrameIndex,
    GnssNoise,
    ImuNoise,
    ImuSeries,
    TRUTH_CONICS_CSV as _TRUTH_CONICS_CSV,
    Marker,
    PoseSeries,
    Rope,
    Trajectory,
    conics_frame,
    write_flight_files,
)
from fgloc.base.geometry.camera import Camera, intrinsics_from_fov
from fgloc.base.geometry.frames import GeodeticOrigin
from fgloc.base.geometry.so3 import matrix_to_quaternion
from fgloc.sim.conic_sim import simulate_conics
from fgloc.sim.dynamics import (
    PendulumState,
    SampledForcing,
    bird_rotation,
    equilibrium_direction,
    integrate_pendulum,
    swing_angle,
)
from fgloc.sim.paths import UavPath, build_path
from fgloc.sim.scenarios import Scenario, load_scenario, validate_scenario
from fgloc.sim.sensors import (
    gauss_markov,
    imu_increments,
    simulate_ahrs,
    simulate_gnss_ins,
    simulate_imu,
)
from fgloc.sim.world import World

TRUTH_CONICS_CSV = _TRUTH_CONICS_CSV  # re-exported from fgloc.base.flight
WARMUP = 4.0  # s of dynamics before t = 0, so the bird's start-up transient is mostly gone
TAIL = 2.0  # s of dynamics after the flight, covering late exposures and interpolation
PATH_MARGIN = 6.0  # s of path beyond both ends of the dynamics
DENSE_BLOCK = 50000  # dynamics samples converted to quaternions at once (bounds the temporaries)


class ErrorSource(str, Enum):
    """One source of error the simulator can switch off on its own (``simulate(errors_off=...)``),
    for decomposing an estimator's error by source: ``imu-noise`` (white gyro/accel noise),
    ``imu-bias`` (turn-on and random-walk biases), ``ahrs`` (tilt, heading drift and jitter),
    ``gnss-ins`` (the UAV's position and attitude errors), ``conic-noise`` (edge-point noise and
    motion-blur noise), ``edge-bias`` (per ring and frame radial edge shift), ``detector`` (partial
    arcs and random misses), ``time-offset`` (camera clock), ``camera-rotation`` (misalignment),
    ``parameters`` (the rope length, lever arm and marker centres drawn from the priors)."""

    IMU_NOISE = "imu-noise"
    IMU_BIAS = "imu-bias"
    AHRS = "ahrs"
    GNSS_INS = "gnss-ins"
    CONIC_NOISE = "conic-noise"
    EDGE_BIAS = "edge-bias"
    DETECTOR = "detector"
    TIME_OFFSET = "time-offset"
    CAMERA_ROTATION = "camera-rotation"
    PARAMETERS = "parameters"


def without_errors(scenario: Scenario, sources: Iterable[ErrorSource]) -> Scenario:
    """The scenario whose sensor specs generate the data with ``sources`` off: their error levels set
    to zero. The random draws stay the same (a zero level scales the same normal draws), so the
    other sources' errors are identical with and without. Hidden offsets (time, rotation,
    parameters) are zeroed in :func:`draw_hidden_errors`, not here."""
    off = frozenset(ErrorSource(s) for s in sources)
    imu, ahrs, gnss, conics = scenario.imu, scenario.ahrs, scenario.gnss, scenario.conics
    if ErrorSource.IMU_NOISE in off:
        imu = replace(imu, arw_deg_sqrt_h=0.0, vrw_m_s_sqrt_h=0.0)
    if ErrorSource.IMU_BIAS in off:
        imu = replace(imu, gyro_bias_instability_deg_h=0.0, accel_bias_instability_mg=0.0,
                      gyro_initial_bias_deg_h=0.0, accel_initial_bias_mg=0.0)
    if ErrorSource.AHRS in off:
        ahrs = replace(ahrs, roll_pitch_deg=0.0, heading_deg=0.0, jitter_deg=0.0)
    if ErrorSource.GNSS_INS in off:
        gnss = replace(gnss, position_sigma=0.0, position_white=0.0, roll_pitch_deg=0.0, heading_deg=0.0)
    if ErrorSource.CONIC_NOISE in off:
        conics = replace(conics, pixel_sigma=0.0, blur_factor=0.0)
    if ErrorSource.EDGE_BIAS in off:
        conics = replace(conics, edge_bias_sigma=0.0)
    if ErrorSource.DETECTOR in off:
        conics = replace(conics, partial_arc_probability=0.0, miss_probability=0.0)
    return replace(scenario, imu=imu, ahrs=ahrs, gnss=gnss, conics=conics)


@dataclass(frozen=True)
class HiddenErrors:
    """The simulator's effects the estimator must not be told: residual camera time offset (s),
    camera lever-arm misalignment (m, in B), camera rotation misalignment (rotation vector, rad),
    true rope length minus nominal (m), nominal minus true marker centres (m, in L)."""

    time_offset: float
    lever_arm: np.ndarray
    camera_rotation: np.ndarray
    rope_length: float
    marker_offsets: dict[int, np.ndarray]


@dataclass
class Simulation:
    """A simulated flight: what the estimators get (``flight``), what really happened (``world``),
    the exact conics (``truth_conics``) and diagnostics for plots."""

    flight: Flight
    world: World
    truth_conics: ConicSeries
    scenario: Scenario
    seed: int
    hidden: HiddenErrors
    path: UavPath
    pendulum: PendulumState
    visible: dict[int, np.ndarray] = field(default_factory=dict)

    def save(self, directory: Path | str, force: bool = False) -> Path:
        """Write the flight directory (plus truth_conics.csv) atomically."""
        with atomic_directory(directory, OutputKind.FLIGHT, force=force) as temporary:
            write_simulation_files(self, temporary)
        return Path(directory)


def write_simulation_files(simulation: Simulation, directory: Path | str) -> None:
    """Write every file of a simulated flight into an existing folder (each file atomically)."""
    directory = Path(directory)
    write_flight_files(simulation.flight, directory)
    atomic_write_csv(directory / TRUTH_CONICS_CSV, conics_frame(simulation.truth_conics))


def draw_hidden_errors(scenario: Scenario, rng: np.random.Generator, perfect: bool,
                       off: frozenset[ErrorSource] = frozenset()) -> HiddenErrors:
    """Draw the hidden offsets of a flight (all zero when ``perfect``; the ones of ``off`` zero,
    the others unchanged): the rope length, lever arm and marker centres from exactly the Gaussian
    priors the flight.yaml states (``scenario.priors``)."""
    spec, priors = scenario.errors, scenario.priors
    draws = HiddenErrors(
        time_offset=float(rng.choice([-1.0, 1.0]) * rng.uniform(*spec.time_offset)),
        lever_arm=rng.standard_normal(3) * priors.lever_arm,
        camera_rotation=rng.standard_normal(3) * math.radians(spec.camera_rotation_deg),
        rope_length=float(rng.standard_normal() * priors.rope_length),
        marker_offsets={m.id: rng.standard_normal(3) * priors.marker_position for m in scenario.markers},
    )
    if perfect:
        return HiddenErrors(0.0, np.zeros(3), np.zeros(3), 0.0, {m.id: np.zeros(3) for m in scenario.markers})
    if ErrorSource.TIME_OFFSET in off:
        draws = replace(draws, time_offset=0.0)
    if ErrorSource.CAMERA_ROTATION in off:
        draws = replace(draws, camera_rotation=np.zeros(3))
    if ErrorSource.PARAMETERS in off:
        draws = replace(draws, lever_arm=np.zeros(3), rope_length=0.0, marker_offsets={m.id: np.zeros(3) for m in scenario.markers})
    return draws


def _wind_series(scenario: Scenario, rng: np.random.Generator, t0: float, t1: float) -> CubicSpline:
    """Mean wind plus Dryden-like gusts: first-order Gauss-Markov per axis at 50 Hz, smoothed (so
    the gusts have a second-order roll-off) and interpolated by a cubic spline."""
    spec = scenario.wind
    dt = 0.02
    t = np.arange(t0 - 1.0, t1 + 1.0 + dt, dt)
    sigma = np.array([spec.gust_sigma, spec.gust_sigma, spec.gust_sigma_vertical])
    gusts = gauss_markov(rng, len(t), dt, sigma, spec.gust_tau)
    gusts = gaussian_filter1d(gusts, 0.15 / dt, axis=0, mode="nearest")
    direction = math.radians(spec.direction_deg)
    mean = spec.speed * np.array([math.cos(direction), math.sin(direction), 0.0])
    return CubicSpline(t, mean + gusts, axis=0), mean


def build_config(scenario: Scenario, seed: int, perfect: bool, hidden: HiddenErrors) -> FlightConfig:
    """flight.yaml content: nominal values only (what a survey engineer would write down)."""
    cam = scenario.camera
    K = intrinsics_from_fov(cam.width, cam.height, math.radians(cam.hfov_deg), cam.lens, np.asarray(cam.distortion, float))
    imu, ahrs, gnss = scenario.imu, scenario.ahrs, scenario.gnss
    markers = tuple(
        Marker(m.id, m.outer_d, m.inner_d, np.asarray(m.t_LF, float) + hidden.marker_offsets[m.id]) for m in scenario.markers
    )
    metadata = {
        "source": "simulation",
        "scenario": scenario.name,
        "seed": int(seed),
        "perfect": bool(perfect),
        "fgloc_version": __version__,
        "duration": float(scenario.duration),
        "imu_sample_convention": "mean rate and specific force over [t_k, t_k+1] in the body frame at t_k",
        "noise_applied": not perfect,
        "conic_pixel_sigma": 0.0 if perfect else float(scenario.conics.pixel_sigma),
        "imu_initial_bias_sigma": {
            "gyro": math.radians(imu.gyro_initial_bias_deg_h) / 3600.0,
            "accel": imu.accel_initial_bias_mg * 1e-3 * 9.80665,
        },
    }
    return FlightConfig(
        origin=GeodeticOrigin(*scenario.origin),
        camera=CameraConfig(
            Camera(K, np.asarray(cam.distortion, float), cam.width, cam.height, cam.lens),
            fps=cam.fps,
            readout=cam.readout,
            time_offset=0.0,
        ),
        extrinsics=Extrinsics(np.asarray(cam.R_BC, float), np.asarray(cam.p_BC, float)),
        markers=markers,
        # The pendulum keeps |p_L - p_A| = l to rounding (inextensible, straight, ending at the
        # bird's origin): the rope's stretch is exactly zero, and the file says so.
        rope=Rope(scenario.rope_length, np.asarray(scenario.p_BA, float), stretch_sigma=0.0),
        imu=ImuNoise(imu.gyro_noise_density, imu.gyro_bias_random_walk, imu.accel_noise_density, imu.accel_bias_random_walk, imu.rate),
        ahrs=AttitudeNoise(math.radians(ahrs.roll_pitch_deg), math.radians(ahrs.heading_deg), ahrs.rate, ahrs.tilt_tau, ahrs.heading_tau),
        gnss=GnssNoise(gnss.position_sigma, math.radians(gnss.roll_pitch_deg), math.radians(gnss.heading_deg), gnss.rate, gnss.position_tau),
        metadata=metadata,
        priors=scenario.priors,
    )


def _master_std(scenario: Scenario, n: int) -> dict[str, np.ndarray]:
    """One-sigma position columns of master.csv (the GNSS/INS solution's own error estimate)."""
    sigma = math.hypot(scenario.gnss.position_sigma, scenario.gnss.position_white)
    return {name: np.full(n, sigma) for name in ("east", "north", "up")}


def _uniform_times(rate: float, duration: float) -> np.ndarray:
    return np.arange(int(math.floor(duration * rate + 1e-9)) + 1) / rate


def _random_streams(seed: int) -> list[np.random.Generator]:
    """The independent random streams of a flight: path, wind, hidden errors, IMU, AHRS, GNSS/INS,
    conics, bird yaw (one each, so that changing one sensor leaves the others' draws alone)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(8)]


def gnss_position_errors(scenario: Scenario | str, seed: int | None = None, duration: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The GNSS/INS position error (times (N,), errors (N, 3) m) that :func:`simulate` draws for
    ``seed``: it depends on the seed, the flight's length and the GNSS spec only, so it is found
    without simulating the flight (what a plan assumes against what a seed drew)."""
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if duration is not None:
        scenario = scenario.with_duration(duration)
    seed = int(scenario.seed if seed is None else seed)
    t = _uniform_times(scenario.gnss.rate, scenario.duration)
    zero = np.zeros((len(t), 3))
    position, _ = simulate_gnss_ins(_random_streams(seed)[5], np.broadcast_to(np.eye(3), (len(t), 3, 3)), zero, scenario.gnss, False)
    return t, position


def simulate(
    scenario: Scenario | str,
    seed: int | None = None,
    duration: float | None = None,
    perfect: bool = False,
    progress: Callable[[float], None] | None = None,
    errors_off: Iterable[ErrorSource] = (),
) -> Simulation:
    """Simulate a flight: UAV path, slung bird dynamics, sensors and conic measurements.

    ``scenario`` is a :class:`Scenario` or a name/YAML path for :func:`load_scenario`; ``seed``
    defaults to the scenario's; ``duration`` (s) overrides the scenario's; ``perfect`` turns every
    sensor noise, bias, offset and misalignment off (the physics, gusts included, stays);
    ``errors_off`` turns only the listed :class:`ErrorSource` off (flight.yaml still states the
    scenario's noise levels, so the estimators keep their usual tuning). ``progress(fraction)`` is called with increasing fractions in [0, 1]. Deterministic by seed."""
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if duration is not None:
        scenario = scenario.with_duration(duration)
    validate_scenario(scenario)
    seed = int(scenario.seed if seed is None else seed)
    report = progress or (lambda fraction: None)
    report(0.0)
    streams = _random_streams(seed)
    rng_path, rng_wind, rng_errors, rng_imu, rng_ahrs, rng_gnss, rng_conics, rng_yaw = streams

    off = frozenset(ErrorSource(e) for e in errors_off)
    hidden = draw_hidden_errors(scenario, rng_errors, perfect, off)
    config = build_config(scenario, seed, perfect, hidden)
    if off:
        config.metadata["errors_off"] = sorted(e.value for e in off)
    data = without_errors(scenario, off)  # the sensors' data; config (flight.yaml) keeps the nominal levels
    T = scenario.duration
    t_start, t_end = -WARMUP, T + TAIL
    wind, wind_mean = _wind_series(scenario, rng_wind, t_start, t_end)
    path = build_path(scenario.path, T + TAIL + WARMUP, rng_path, wind_mean, margin=WARMUP + PATH_MARGIN)
    if path.t_start > t_start - 1.0 or path.t_end < t_end + 1.0:
        raise SimulationError("internal: UAV path does not cover the simulated interval")

    # Attach point p_A = p_B + R_GB p_BA: its lever-arm term is splined from 100 Hz samples of the
    # exact attitude so its velocity and acceleration are available everywhere.
    p_BA = np.asarray(scenario.p_BA, float)
    t_lever = np.arange(t_start - 1.0, t_end + 1.0 + 1e-9, 0.01)
    lever = make_interp_spline(t_lever, path.rotation(t_lever) @ p_BA, k=5)

    h = 1.0 / scenario.dynamics_rate
    n_steps = int(round((t_end - t_start) / h))
    yaw_torque = CubicSpline(
        t_lever, gauss_markov(rng_yaw, len(t_lever), 0.01, scenario.bird.yaw_torque_sigma, scenario.bird.yaw_torque_tau, dims=1)[:, 0]
    )

    def attach_velocity(t: np.ndarray) -> np.ndarray:
        return path.position(t, 1) + lever(t, 1)

    forcing = SampledForcing(
        t0=t_start,
        h=h,
        steps=n_steps,
        v_A=attach_velocity,
        a_A=lambda t: path.position(t, 2) + lever(t, 2),
        wind=wind,
        uav_heading=path.heading,
        yaw_torque=yaw_torque,
    )
    length = scenario.rope_length + hidden.rope_length
    start = np.array([t_start])
    v_A0 = attach_velocity(start)[0]
    u0 = equilibrium_direction(scenario.bird, wind(t_start), v_A0)
    air = v_A0 - wind(start)[0]
    theta0 = math.atan2(air[1], air[0]) if np.hypot(air[0], air[1]) > 0.3 else float(path.heading(start)[0])
    state = integrate_pendulum(forcing, length, scenario.bird, u0, theta0, progress=lambda f: report(0.05 + 0.55 * f))
    report(0.6)

    # Dense truth on the dynamics grid, as positions and quaternions only (what the conic simulator
    # and the renderer interpolate); rotation matrices and velocities are formed block by block or
    # at the sensor times only, since at 1 kHz each (N, 3, 3) array costs ~70 MB per flight-minute.
    t_grid = state.t
    grid_B = path.position(t_grid)
    p_L = np.empty_like(grid_B)
    q_B = np.empty((len(t_grid), 4))
    q_L = np.empty((len(t_grid), 4))
    for first in range(0, len(t_grid), DENSE_BLOCK):
        block = slice(first, first + DENSE_BLOCK)
        p_L[block] = grid_B[block] + lever(t_grid[block]) + length * state.u[block]
        q_B[block] = matrix_to_quaternion(path.rotation(t_grid[block]))
        q_L[block] = matrix_to_quaternion(bird_rotation(state.u[block], state.theta[block]))

    def bird_velocity(index: np.ndarray) -> np.ndarray:
        return attach_velocity(t_grid[index]) + length * state.u_dot[index]

    def bird_attitude(index: np.ndarray) -> np.ndarray:
        return bird_rotation(state.u[index], state.theta[index])

    def grid_index(times: np.ndarray) -> np.ndarray:
        index = np.rint((times - t_start) / h).astype(np.int64)
        if np.any(np.abs(t_grid[index] - times) > 1e-6):
            raise SimulationError("internal: sensor times are not on the dynamics grid")
        return index

    # Bird IMU: exact increments over [t_k, t_k+1], then noise and biases.
    t_imu = _uniform_times(scenario.imu.rate, T)
    j_imu = grid_index(t_imu)
    step = int(round(scenario.dynamics_rate / scenario.imu.rate))
    j_next = j_imu + step
    j_increments = np.concatenate([j_imu, j_next[-1:]])
    R_GL_imu = bird_attitude(j_increments)
    v_L_imu = bird_velocity(j_increments)
    gyro, accel = imu_increments(R_GL_imu, v_L_imu, 1.0 / scenario.imu.rate)
    imu = simulate_imu(rng_imu, gyro, accel, data.imu, perfect)

    t_ahrs = _uniform_times(scenario.ahrs.rate, T)
    ahrs_q = simulate_ahrs(rng_ahrs, bird_attitude(grid_index(t_ahrs)), data.ahrs, perfect)
    t_gnss = _uniform_times(scenario.gnss.rate, T)
    j_gnss = grid_index(t_gnss)
    gnss_p, gnss_q = simulate_gnss_ins(rng_gnss, path.rotation(t_grid[j_gnss]), grid_B[j_gnss], data.gnss, perfect)
    report(0.65)

    # Ground truth shared with the renderer.
    R_BC_true = Rotation.from_rotvec(hidden.camera_rotation).as_matrix() @ config.extrinsics.R_BC
    p_BC_true = config.extrinsics.p_BC + hidden.lever_arm
    world = World(
        config=config,
        uav=PoseSeries(t_grid, grid_B, q_B),
        bird=PoseSeries(t_grid, p_L, q_L),
        R_BC=R_BC_true,
        p_BC=p_BC_true,
        time_offset=hidden.time_offset,
        t_LF={m.id: np.asarray(m.t_LF, float) for m in scenario.markers},
        rope_length=length,
        p_BA=p_BA.copy(),
        bird_top_height=scenario.bird.top_height,
        metadata={"scenario": scenario.name, "seed": seed, "perfect": perfect, "wind_mean": wind_mean.tolist()},
    )

    # Camera frames and conics.
    cam = scenario.camera
    stamps = np.arange(cam.start, T - 0.5 * cam.readout - abs(hidden.time_offset) - 1e-9, 1.0 / cam.fps)
    frames = FrameIndex(np.arange(len(stamps), dtype=np.int64), stamps)
    conics = simulate_conics(
        world, frames, data.conics, rng_conics, exposure=cam.exposure, perfect=perfect, progress=lambda f: report(0.65 + 0.33 * f)
    )

    # Truth at the IMU times.
    R_CB_nominal = config.extrinsics.R_BC.T
    dt_CB = -R_CB_nominal @ (p_BC_true - config.extrinsics.p_BC)
    n = len(t_imu)
    columns = {"rope_length": np.full(n, length)}
    for k, axis in enumerate("xyz"):
        columns[f"dt_{axis}"] = np.full(n, dt_CB[k])
    for m in scenario.markers:
        for k, axis in enumerate("xyz"):
            columns[f"tf{m.id}_{axis}"] = np.full(n, m.t_LF[k])
    for k, axis in enumerate("xyz"):
        columns[f"bg_{axis}"] = imu.gyro_bias[:, k]
    for k, axis in enumerate("xyz"):
        columns[f"ba_{axis}"] = imu.accel_bias[:, k]
    columns["swing"] = swing_angle(state.u[j_imu])
    truth = Trajectory(t_imu, p_L[j_imu], matrix_to_quaternion(R_GL_imu[:-1]), v_L_imu[:-1], columns)

    flight = Flight(
        config=config,
        master=PoseSeries(t_gnss, gnss_p, gnss_q, _master_std(scenario, len(t_gnss))),
        imu=ImuSeries(t_imu, imu.gyro, imu.accel),
        ahrs=AttitudeSeries(t_ahrs, ahrs_q),
        frames=frames,
        conics=conics.conics,
        truth=truth,
    )
    report(1.0)
    return Simulation(flight, world, conics.truth, scenario, seed, hidden, path, state, conics.visible)


def truth_frame(simulation: Simulation) -> pd.DataFrame:
    """truth.csv as a DataFrame (convenience for notebooks)."""
    return simulation.flight.truth.to_frame()
