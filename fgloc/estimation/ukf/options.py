"""Method names, knobs and the result record of the UKF (:func:`fgloc.estimation.ukf.filter.run_filter`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from fgloc.base.flight import Trajectory
from fgloc.estimation.measurements import CALIBRATED_FIXES, PRIORS, FiducialFix, MeasurementOptions
from fgloc.estimation.measurements.heading import HeadingAlignment
from fgloc.estimation.ukf.core import Diagnostics, UnscentedParameters


class FilterMethod(str, Enum):
    """``ukf``: the paper's UKF on Lie groups with exactly the paper's state; ``ukf-bias``: the same
    filter with gyro and accel bias states added (extension); ``ukf-vector``: the additive-quaternion
    baseline (paper's state)."""

    UKF = "ukf"
    UKF_BIAS = "ukf-bias"
    UKF_VECTOR = "ukf-vector"


# The parameters' random-walk density [m/sqrt(s)] the UKF used before the rig was taken as constant
# within a flight (sessions 1-7); FilterOptions(rope_density=..., dt_density=..., tf_density=...) with it
# reproduces that filter.
DRIFTING_RIG_DENSITY = 1e-4


UKF_ROPE_SIGMA = PRIORS.rope_sigma
"""The UKF's rope constraint (m), 5 mm, wider than the simulated rope (inextensible: flight.yaml
``rope.stretch_sigma`` 0), and deliberately so until the UKF carries the UAV's position error as
the slow error it is. The filter models that error as white per frame (shared by a frame's fixes
and the rope); the GNSS/INS's is Gauss-Markov over ~20 s, as long as a survey leg, so it aliases
into the camera offset (dt flips with the heading, the error does not) and into l - dt_z. With the
flight's rope the UKF's dt_x/y sigma halves while that error stays: over 12 seeds at the flight's
end NEES dt_x / dt_y 3.52 / 4.37 (flight1) and 2.49 / 2.24 (flight2), l 2.70 / 3.15
(consistency_parameters_true_rope.json); without the simulated GNSS/INS position error the same
flight1 run is consistent (CHANGELOG, ninth session). The 5 mm slack keeps the filter conservative
(dt_x NEES 0.35-1.07) instead of overconfident. The smoothers carry the error as a Gauss-Markov
state and take the flight's rope."""


@dataclass(frozen=True)
class FilterOptions:
    """Knobs of :func:`run_filter` (units in brackets).

    Rates: ``output_rate`` [Hz], ``max_interval`` [s] longest propagation step, ``ahrs_interval`` [s]
    between used AHRS samples, ``rope_interval`` [s] between rope pseudo-measurements.
    Noise: ``rope_sigma`` [m] of the rope constraint: :data:`UKF_ROPE_SIGMA` by default, None the
    flight's rope (:func:`fgloc.estimation.measurements.rope.rope_constraint_sigma`, what the
    smoothers take); random-walk densities ``rope_density``,
    ``dt_density``, ``tf_density`` [m/sqrt(s)] of the rope length, camera offset and marker centres,
    0 by default: a rig's rope, lever arm and markers are constant within a flight (so the
    simulator draws them, and the fixed lag keeps one variable each). A walk only makes the filter
    forget: the marker walk alone (1e-4, the old default, :data:`DRIFTING_RIG_DENSITY`) doubled the
    reported dt_x/dt_y sigma at 30 s (benchmarks/consistency_densities.py). Set them for a rig
    that really drifts; ``imu_noise_scale`` multiplies flight.yaml's densities.
    Priors (one sigma): ``initial_velocity_sigma`` [m/s], ``initial_rope_sigma``, ``initial_dt_sigma``,
    ``initial_tf_sigma`` [m] about the nominal values of flight.yaml (dt about 0); None (default):
    flight.yaml's ``priors`` (:class:`fgloc.base.flight.Priors`).
    Initial attitude: the AHRS sample at the first fix with the AHRS's flight.yaml sigmas, or
    ``initial_attitude_sigma`` [rad] per axis (about G's axes) when set; ``initial_attitude_error``
    [rad] is a rotation vector about G's axes applied to that sample (an experiment knob: start the
    filter from a known wrong attitude, e.g. an AHRS not yet aligned; zero in normal use).
    Measurement noise of a fix: its vision covariance, plus ``vision_floor`` (one-sigma in m per
    camera axis of white noise the covariance misses; None measures it from the flight as the
    smoothers do, :func:`fgloc.estimation.measurements.floor.vision_noise_floor`; off by default,
    since on the excited flight it made the rope length's errors larger, not its sigma honest:
    CHANGELOG, sixth session), plus (``master_in_measurements``) the
    master pose uncertainty it is transformed with (position sigma and attitude sigmas times the
    lever), plus, without the time-offset state, the residual camera time-sync uncertainty
    ``time_sync_sigma`` [s] times the rate of change of the fix (UAV rotation and bird-UAV relative
    velocity) as white noise.
    Camera time offset (``time_offset_state``, default on; an extension beyond the paper's state):
    the residual offset ``tau`` [s] is a state with prior ``time_offset_prior_sigma`` [s] and
    random-walk density ``time_offset_density`` [s/sqrt(s)] (the smoothers' defaults), and each fix
    is predicted at its exposure ``tau`` after the stamp. Off, the paper's state: a constant offset
    of 2-6 ms then enters every fix as the same error per unit rate, which the white
    ``time_sync_sigma`` term treats as independent from frame to frame
    (benchmarks/consistency_sources.py measures what that does to the parameters' NEES).
    Radius scales (``radius_scale_state``, an extension beyond the paper's state; None: on for conics
    measured in images, off for the conic simulator's,
    :func:`fgloc.estimation.measurements.fiducial.radius_scale_wanted`): one apparent-radius
    scale per marker (relative; the fix is ``1 + s`` times the model's, along its line of sight), a
    first-order Gauss-Markov process of stationary sigma ``radius_scale_sigma`` and correlation time
    ``radius_scale_time`` [s]. The defaults are measured on rendered GoPro video against truth
    (benchmarks/radius_error.py: the fixes' range error about its flight mean is 0.08-0.19 %, of which
    ~30 % of the variance is a slow part decaying over ~1 s; the rest is white and in the fix
    covariance): a per-flight constant or a pre-flight calibration would leave the slow part, which
    is what moved dt_x (docs/real-flights.md).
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
    Vision outages: where no frame comes for more than twice ``rope_outage_interval`` [s], the rope
    is applied alone every ``rope_outage_interval``.
    IMU gaps (samples more than ``max_imu_gap`` [s] apart): the bird is propagated with zero rate
    and its last specific force, with the process densities raised to ``gap_acceleration``
    [m/s^2/sqrt(Hz)] and ``gap_rotation_rate`` [rad/s/sqrt(Hz)] (a swinging bird's accelerations and
    rates, unknown without the IMU): vision and the AHRS carry the state across the gap and its
    covariance grows as honestly as the motion allows.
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
    rope_sigma: float | None = UKF_ROPE_SIGMA
    rope_density: float = 0.0
    dt_density: float = 0.0
    tf_density: float = 0.0
    imu_noise_scale: float = 1.0
    initial_velocity_sigma: float = 1.0
    initial_rope_sigma: float | None = None
    initial_dt_sigma: float | None = None
    initial_tf_sigma: float | None = None
    time_sync_sigma: float = 0.005
    time_offset_state: bool = True
    time_offset_prior_sigma: float = 0.02
    time_offset_density: float = 1e-5
    radius_scale_state: bool | None = None
    radius_scale_sigma: float = PRIORS.radius_scale_sigma
    radius_scale_time: float = PRIORS.radius_scale_time
    vision_floor: tuple[float, float, float] | None = (0.0, 0.0, 0.0)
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
    rope_outage_interval: float = 0.1
    max_imu_gap: float = 0.1
    gap_acceleration: float = 3.0
    gap_rotation_rate: float = 0.5


@dataclass
class FilterResult:
    """Output of :func:`run_filter`: the estimate (``Trajectory`` with std columns), per-stream counts
    of used and gated measurements, forced acceptances, wall-clock ``runtime`` [s], the full
    position covariance at each output sample (N, 3, 3) [m^2], numerical diagnostics, the edge noise
    the fix covariances used [px], and per-update records ``(t, kind, nis, accepted, dof)``."""

    trajectory: Trajectory
    method: FilterMethod
    used: dict[str, int]
    gated: dict[str, int]
    forced: dict[str, int]
    runtime: float
    position_covariance: np.ndarray
    diagnostics: Diagnostics
    edge_noise_px: float
    vision_floor: np.ndarray | None = None  # (3,) m per camera axis, added to each fix's covariance
    updates: list[tuple[float, str, float, bool, int]] = field(default_factory=list, repr=False)
    heading_alignment: HeadingAlignment | None = None  # the AHRS heading against vision (and whether corrected)
    imu_gaps: np.ndarray | None = None  # (G, 2) start and end (s) of the IMU gaps bridged
    # The fixes the run was fed (``run_filter(..., keep_fixes=True)``), for judging the estimate
    # against them without making them again; None otherwise (107k records at 30 minutes).
    fixes: list[FiducialFix] | None = field(default=None, repr=False)
