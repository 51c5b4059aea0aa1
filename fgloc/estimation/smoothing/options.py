"""Options, method names and the result record of the factor-graph smoother."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

from factors.common import RobustKernel
from fgloc.base.flight import Trajectory
from fgloc.estimation.measurements import CALIBRATED_FIXES, PRIORS, MeasurementKind, MeasurementOptions
from fgloc.estimation.measurements.explained import FixTable


# Random-walk density (m/sqrt(s); s/sqrt(s) for the time offset) of the batch's rig parameters when
# the rig is constant within a flight. The batch keeps one parameter variable per keyframe (its banded
# solver needs them) tied by walks; a zero walk makes its normal equations singular. 1e-5 is 0.13 mm
# over 180 s and gives the sigmas of 1e-6, which slowed Levenberg-Marquardt down to its iteration
# limit (stiff walks; benchmarks/batch_walks.py, CHANGELOG eighth session).
RIG_WALK_FLOOR = 1e-5


@dataclass(frozen=True)
class RigWalks:
    """Random-walk densities of the rope length, camera offset, marker centres (m/sqrt(s)) and
    camera time offset (s/sqrt(s)) between parameter segments."""

    rope: float
    offset: float
    marker: float
    time_offset: float


# A rig constant within a flight (default): all four at the floor. DRIFTING_RIG_WALKS are the walks
# of sessions 1-8, for a rig that creeps; with them the batch forgot dt against the marker centres
# (its dt sigmas too large, as the UKF's were with its walks).
CONSTANT_RIG_WALKS = RigWalks(RIG_WALK_FLOOR, RIG_WALK_FLOOR, RIG_WALK_FLOOR, RIG_WALK_FLOOR)
DRIFTING_RIG_WALKS = RigWalks(rope=1e-3, offset=1e-4, marker=1e-4, time_offset=1e-5)


class SmootherMethod(str, Enum):
    """Full batch (all keyframes at once, Levenberg-Marquardt), fixed-lag (incremental, bounded
    window) or ISAM2 (incremental over the whole flight: the fixed-lag machinery with an unbounded
    lag; each update re-runs the vision factors' callbacks with a copy of every value, so it slows
    down as the flight grows: for short flights and cross-checks)."""

    BATCH = "batch"
    FIXED_LAG = "fixed-lag"
    ISAM2 = "isam2"


class VisionFactor(str, Enum):
    """Which vision factor the smoother uses: marker-centre fixes (circle pose) or the direct conic
    (Sampson) factor; :attr:`kind` is the registered measurement kind it selects."""

    POSITION = "position"
    CONIC = "conic"

    @property
    def kind(self) -> MeasurementKind:
        return MeasurementKind.FIDUCIAL if self is VisionFactor.POSITION else MeasurementKind.CONIC


class BatchSolver(str, Enum):
    """How the batch graph is optimized (see :func:`fgloc.estimation.smoothing.batch.solve_batch`)."""

    SPARSE_LM = "sparse-lm"  # vectorized vision/rope linearization + banded Cholesky (default)
    PYTHON_LM = "python-lm"  # Levenberg-Marquardt driven from Python over gtsam's GaussianFactorGraph
    GTSAM_LM = "gtsam-lm"  # gtsam's LevenbergMarquardtOptimizer (copies Values per CustomFactor)


class FixedLagSolver(str, Enum):
    """How the fixed-lag smoother solves its window: the sliding-window solver over the same factors
    (banded Cholesky and Schur-complement marginalization with the batch's vectorized
    linearization, :mod:`fgloc.estimation.smoothing.sliding_window`) or gtsam's
    IncrementalFixedLagSmoother (ISAM2, :mod:`fgloc.estimation.smoothing.fixed_lag`)."""

    SLIDING_WINDOW = "sliding-window"
    ISAM2 = "isam2"


@dataclass(frozen=True)
class SmootherOptions:
    """Knobs of the smoother; every default is a physical prior, not a fit to a simulated seed.

    Measurement: ``measurement`` the vision factor (:class:`VisionFactor`), ``conic_points`` points sampled per ring, ``edge_noise_px``
    (None: self-calibrated from ring disagreement, see fgloc.estimation.measurements), ``robust`` kernel with
    its threshold at the ``robust_quantile`` of the chi-square of the factor's dimension (Huber by
    default: on flight2 seed 5 it leaves the clean batch as it is and keeps fixed lag within 2 % of
    its clean error with 5 % outlier conics or 10 % identity swaps, where no kernel gave 3x; Cauchy
    costs the clean runs 2-10 %; benchmarks/faults.py),
    ``conic_consistency_quantile``: a conic factor whose residuals at its own fix exceed this
    chi-square quantile gets its covariance scaled up to it (None: off; see
    :func:`fgloc.estimation.measurements.conic.covariance`).
    Process: random-walk densities (unit/sqrt(s)) of the rope length, the camera-frame offset
    ``dt``, the camera time offset (prior sigma ``time_offset_prior_sigma`` s around 0) and the
    marker centres, :data:`CONSTANT_RIG_WALKS` by default (a rig constant within the flight, at
    :data:`RIG_WALK_FLOOR`; :meth:`with_walks` for others); ``rope_sigma`` (m) of the rope constraint, 5 mm by default; None takes the flight's rope
    (flight.yaml ``rope.stretch_sigma``; the simulator's is exact, 0.5 mm at the floor), with which the
    batch is as consistent over 12 seeds but Levenberg-Marquardt needs its 30 iterations and more in a
    window without vision (CHANGELOG, ninth session) (a taut 7 m rope under the bird is
    straight to millimetres; the rope's entry point moves with the bird's tilt by a few). The rope,
    dt and marker priors are flight.yaml's ``priors`` (``rope_prior_sigma``, ``offset_prior_sigma``,
    ``marker_prior_sigma`` override them), as the UKF's are, so that filter and smoothers compare on
    the same prior knowledge. Priors at the first keyframe: rope length (around flight.yaml's
    nominal), ``dt`` (around 0), marker centres (around flight.yaml), biases (around 0), position and
    velocity (around the initialization). ``ahrs_interval`` (s): spacing of AHRS rotation factors;
    the AHRS errors are time-correlated, so each factor's variance is inflated for the correlation
    over that spacing (:meth:`FlightGraph.ahrs_sigmas`) with the correlation times
    ``ahrs_tilt_correlation`` / ``ahrs_heading_correlation`` (s; None: flight.yaml's). ``max_imu_gap`` (s): longer IMU gaps break the IMU chain
    (bridged by velocity continuity within ``gap_acceleration`` m/s^2).
    Fixed lag: ``fixed_lag_solver`` (:class:`FixedLagSolver`), ``lag`` (s), ``relinearize_threshold``
    and ``relinearize_skip`` (both solvers: every skip-th solve, variables whose tangent step exceeds
    the threshold are relinearized), ``fixed_lag_iterations`` (solves per keyframe; 1 as ISAM2's
    one update; more converge each window for cross-checks),
    ``head_covariance`` (pose and velocity sigmas of the head estimate), ``covariance_interval`` (s)
    between marginals of the lagged estimate (held in between), ``fixed_lag_stride``: the fixed-lag
    smoother's keyframe stride (1: every camera frame is a keyframe, as in the batch; n > 1: the
    frames in between are carried to their keyframe by its velocity and gyro over up to n/2 frame
    periods; measured with persistent parameters: 3 is ~3.5x cheaper but its up error is larger on
    every default flight, 2.8/4.3/3.1 cm against 2.4/3.8/3.1 cm with 1). Batch: ``max_iterations``,
    ``relative_tolerance``, ``solver``. ``marginals``: compute one-sigma columns. ``batch_window`` (s):
    a longer flight is smoothed in windows of at most this length that overlap by
    ``batch_window_overlap`` s (:mod:`fgloc.estimation.smoothing.windows`: memory of one window
    whatever the flight's length; None: one batch over the whole flight).
    ``keyframe_stride``: use every n-th camera frame as a keyframe. ``parameter_segment`` (s): the
    rope length, dt, time offset and marker centres are one variable per segment of this length,
    tied across segments by their random walks (None: one per keyframe; inf: one for the whole
    flight); the batch's banded solver needs None. ``fixed_lag_parameter_segment``: the fixed-lag
    smoother's (and ISAM2's) ``parameter_segment``; inf by default: the simulated and real rigs'
    rope, lever arm and markers do not change in flight, one variable each stays in the window and
    collects what marginalization folds in (measured: the same accuracy as per-keyframe walks, about
    3x faster, since a keyframe then carries 18 instead of 29 dimensions). ``gnss_correlation_time`` (s): of
    the UAV's position error; None takes flight.yaml's ``gnss.position_correlation_time``.
    ``vision_floor``: one-sigma (m, camera axes) of white noise that the fixes' covariances miss
    (UAV solution jitter, model error); None estimates it from the flight
    (:func:`fgloc.estimation.measurements.floor.vision_noise_floor`). ``measurements``: the fix front-end
    (:data:`fgloc.estimation.measurements.CALIBRATED_FIXES`, the UKF's, so filter and smoothers see the same fixes).
    ``radius_scale_state`` (None: on for conics measured in images, off for the conic simulator's;
    the sliding-window fixed lag has none): one apparent-radius scale ``S(k, i)`` per marker and keyframe, a
    Gauss-Markov chain of sigma ``radius_scale_sigma`` (relative) and correlation time
    ``radius_scale_time`` (s), taken by the fiducial factors (``(1 + s)`` times the prediction; the
    UKF's same state and defaults, :class:`fgloc.estimation.measurements.PriorKnowledge`).
    """

    measurement: VisionFactor = VisionFactor.POSITION
    measurements: MeasurementOptions = CALIBRATED_FIXES
    robust: RobustKernel = RobustKernel.HUBER
    robust_quantile: float = 0.99
    conic_points: int = 8
    edge_noise_px: float | None = None
    rope_sigma: float | None = PRIORS.rope_sigma  # None: the flight's rope (rope.stretch_sigma)
    rope_walk: float = CONSTANT_RIG_WALKS.rope
    offset_walk: float = CONSTANT_RIG_WALKS.offset
    time_offset_walk: float = CONSTANT_RIG_WALKS.time_offset
    time_offset_prior_sigma: float = 0.02
    marker_walk: float = CONSTANT_RIG_WALKS.marker
    rope_prior_sigma: float | None = None  # None: flight.yaml's priors (fgloc.base.flight.Priors)
    offset_prior_sigma: float | None = None
    marker_prior_sigma: float | None = None
    gyro_bias_prior_sigma: float = 1e-3
    accel_bias_prior_sigma: float = 0.02
    position_prior_sigma: float = 1.0
    velocity_prior_sigma: float = 2.0
    ahrs_interval: float = 1.0
    ahrs_tilt_correlation: float | None = None
    ahrs_heading_correlation: float | None = None
    max_imu_gap: float = 0.1
    gap_acceleration: float = 10.0
    fixed_lag_solver: FixedLagSolver = FixedLagSolver.SLIDING_WINDOW
    lag: float = 2.0
    fixed_lag_iterations: int = 1
    relinearize_threshold: float = 0.05
    relinearize_skip: int = 10
    covariance_interval: float = 0.5
    fixed_lag_stride: int = 1
    head_covariance: bool = True
    max_iterations: int = 30
    relative_tolerance: float = 1e-6
    solver: BatchSolver = BatchSolver.SPARSE_LM
    marginals: bool = True
    batch_window: float | None = 180.0
    batch_window_overlap: float = 30.0
    keyframe_stride: int = 1
    parameter_segment: float | None = None
    fixed_lag_parameter_segment: float | None = math.inf
    gnss_correlation_time: float | None = None
    vision_floor: tuple[float, float, float] | None = None
    conic_consistency_quantile: float | None = 0.99
    radius_scale_state: bool | None = None
    radius_scale_sigma: float = PRIORS.radius_scale_sigma
    radius_scale_time: float = PRIORS.radius_scale_time

    def with_walks(self, walks: RigWalks) -> SmootherOptions:
        """These options with the parameters' walks replaced (e.g. :data:`DRIFTING_RIG_WALKS`)."""
        return replace(self, rope_walk=walks.rope, offset_walk=walks.offset, marker_walk=walks.marker,
                       time_offset_walk=walks.time_offset)


@dataclass
class SmootherResult:
    """A smoother run: ``trajectory`` (batch: the smoothed estimate; fixed lag: each keyframe's
    estimate when it left the window), ``head`` (fixed lag: each keyframe's estimate when it was the
    newest; None for batch), ``runtime`` (s, wall clock of the estimation, graph building included),
    ``diagnostics`` (iterations, errors, recoveries, counts)."""

    trajectory: Trajectory
    runtime: float
    diagnostics: dict[str, Any] = field(default_factory=dict)
    head: Trajectory | None = None
    # The fixes the run was fed, as arrays (``run_smoother(..., keep_fixes=True)``), for judging the
    # estimate on them instead of making the fixes again (fgloc smooth).
    fixes: FixTable | None = field(default=None, repr=False)
