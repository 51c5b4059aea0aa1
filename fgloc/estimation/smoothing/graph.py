"""The factor graph of a flight: variables per keyframe and the factors that tie them.

Variables at keyframe k: bird pose ``X(k)`` (R_GL, p_L), velocity ``V(k)``, IMU bias ``B(k)``, rope
length ``L(k)`` (double), camera-frame offset ``D(k)`` (Point3), residual camera time offset
``T(k)`` (double, s), the UAV's GNSS/INS position error ``G(k)`` (Point3, G) and one marker centre
``M(k, i)`` (Point3) per marker; with ``options.radius_scale_state`` one apparent-radius scale
``S(k, i)`` (double, relative) per marker, a Gauss-Markov chain the fiducial factors take.

Why a UAV position-error state: every vision and rope factor is relative to the UAV's reported
pose, so its slowly varying error (flight.yaml ``gnss.position_sigma``, correlated over
``gnss.position_correlation_time``) moves the bird one to one. Left out, the graph explains the error's drift
with whatever else can move the bird (dt, which turns with the UAV) and the estimate drifts by
decimetres; as a Gauss-Markov state it is explained as what it is and its variance ends up in the
bird's marginal covariance. Factors, grouped by the newest keyframe they touch (so the fixed-lag smoother
can add them as keyframes arrive):

* k = 0: priors on everything (the position/velocity around the initialization, the rope length and
  the marker centres around flight.yaml, dt and the biases around zero);
* IMU preintegration k-1 -> k (CombinedImuFactor: pose, velocity, bias; the bias random walk is in
  it); an IMU gap longer than ``max_imu_gap`` gets a bias random-walk factor and a loose velocity
  continuity factor instead;
* random walks k-1 -> k of the rope length, dt, the time offset and each marker centre (built-in
  BetweenFactors), a Gauss-Markov factor on the UAV position error (and on each radius scale). With parameter segments
  (``options.parameter_segment`` s, :class:`Keys`) the keyframes of a segment share one variable of
  each parameter and the walks tie consecutive segments only (inf: one variable for the flight);
* the rope-length constraint at every keyframe; an AHRS rotation factor every ``ahrs_interval``;
* the vision factors of the keyframe's frame (fiducial position or direct conic), optionally robust.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from factors.common import sigmas
from factors.gauss_markov import gauss_markov_factor, scalar_gauss_markov_factor
from factors.imu import combined_imu_factor, preintegrate, preintegration_params
from factors.random_walk import point_walk_factor, scalar_walk_factor, walk_sigma
from fgloc.base.flight import Flight
from fgloc.estimation.measurements.fiducial import radius_scale_wanted
from fgloc.estimation.measurements.registry import smoother_measurements
from fgloc.estimation.measurements.rope import rope_constraint_sigma
from fgloc.estimation.smoothing.keyframes import KeyframeSet
from fgloc.estimation.smoothing.options import SmootherOptions, VisionFactor

_MARKER_SLOTS = 100


@dataclass(frozen=True)
class StateAnchor:
    """A prior on the bird's position and velocity (G, m and m/s, one-sigma per axis) at the keyframe
    nearest ``t``: what a window of the windowed batch without vision takes from a neighbour's
    estimate at its end (:mod:`fgloc.estimation.smoothing.windows`)."""

    t: float
    position: tuple[float, float, float]
    position_sigma: tuple[float, float, float]
    velocity: tuple[float, float, float]
    velocity_sigma: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]  # w-x-y-z, the neighbour's attitude (the prior's mean rotation)


@dataclass(frozen=True)
class Keys:
    """gtsam keys of the variables at each keyframe. ``segments`` (one index per keyframe, None: the
    keyframe's own index) names the variable of the slowly varying parameters (rope length, dt,
    time offset, marker centres) that keyframe k uses: keyframes of one segment share it."""

    marker_ids: tuple[int, ...]
    segments: tuple[int, ...] | None = None
    radius_scale: bool = False

    def segment(self, k: int) -> int:
        """Index of the parameter variables keyframe k uses."""
        return k if self.segments is None else self.segments[k]

    @staticmethod
    def pose(k: int) -> int:
        return gtsam.symbol("x", k)

    @staticmethod
    def velocity(k: int) -> int:
        return gtsam.symbol("v", k)

    @staticmethod
    def bias(k: int) -> int:
        return gtsam.symbol("b", k)

    def rope(self, k: int) -> int:
        return gtsam.symbol("l", self.segment(k))

    def offset(self, k: int) -> int:
        return gtsam.symbol("d", self.segment(k))

    def time_offset(self, k: int) -> int:
        return gtsam.symbol("t", self.segment(k))

    @staticmethod
    def gnss(k: int) -> int:
        return gtsam.symbol("g", k)

    def marker(self, k: int, marker_id: int) -> int:
        return gtsam.symbol("m", self.segment(k) * _MARKER_SLOTS + self.marker_ids.index(marker_id))

    def scale(self, k: int, marker_id: int) -> int:
        """The marker's radius scale at keyframe k (one per keyframe: a process, not a parameter)."""
        return gtsam.symbol("s", k * _MARKER_SLOTS + self.marker_ids.index(marker_id))

    def of_keyframe(self, k: int) -> list[int]:
        """Every key of keyframe k, in a fixed order."""
        return [self.pose(k), self.velocity(k), self.bias(k), self.rope(k), self.offset(k), self.time_offset(k), self.gnss(k)] + [
            self.marker(k, m) for m in self.marker_ids
        ] + ([self.scale(k, m) for m in self.marker_ids] if self.radius_scale else [])

    def parameters_of(self, k: int) -> list[int]:
        """The slowly varying parameters' keys of keyframe k (shared within its segment)."""
        return [self.rope(k), self.offset(k), self.time_offset(k)] + [self.marker(k, m) for m in self.marker_ids]


def parameter_segments(times: np.ndarray, segment: float | None) -> tuple[int, ...] | None:
    """Segment index per keyframe for parameter variables ``segment`` s long (from the first
    keyframe); None or 0: one per keyframe (None returned); inf: one for the whole flight."""
    if segment is None or segment <= 0.0:
        return None
    if np.isinf(segment):
        return tuple(0 for _ in times)
    return tuple(int(i) for i in np.floor((np.asarray(times) - times[0]) / segment + 1e-9))


class FlightGraph:
    """Builds the factors of a flight keyframe by keyframe (see the module docstring)."""

    def __init__(self, flight: Flight, keyframe_set: KeyframeSet, options: SmootherOptions, anchors: tuple[StateAnchor, ...] = ()):
        self.flight = flight
        self.keyframes = keyframe_set.keyframes
        self.fixes = keyframe_set.fixes
        self.edge_noise_px = keyframe_set.edge_noise_px
        # The rings' radial edge bias as the fix front-end calibrated it (0 when it is not modelled).
        self.edge_bias_px = float(self.fixes[0].edge_bias_px) if self.fixes else 0.0
        self.options = options
        self.rope_sigma = rope_constraint_sigma(flight.config, options.rope_sigma)  # the flight's rope, unless the options say
        self.keys = Keys(flight.config.marker_ids, parameter_segments(np.array([kf.t for kf in self.keyframes]), options.parameter_segment),
                         radius_scale_wanted(flight.conics, options.radius_scale_state))
        self.params = preintegration_params(flight.config.imu)
        self.pims: list[gtsam.PreintegratedCombinedMeasurements | None] = [None]
        imu_t = flight.imu.t
        for k in range(1, len(self.keyframes)):
            t0, t1 = self.keyframes[k - 1].t, self.keyframes[k].t
            lo, hi = np.searchsorted(imu_t, [t0, t1])
            samples = imu_t[max(lo - 1, 0) : min(hi + 1, len(imu_t))]
            gap = float(np.max(np.diff(samples))) if len(samples) > 1 else np.inf
            if gap > options.max_imu_gap:
                self.pims.append(None)
            else:
                self.pims.append(preintegrate(self.params, flight.imu, t0, t1, gtsam.imuBias.ConstantBias(), start_index=int(lo)))
        self.ahrs_keyframes = self._ahrs_schedule()
        times = np.array([kf.t for kf in self.keyframes])
        self.anchors: dict[int, list[StateAnchor]] = {}
        for anchor in anchors:
            self.anchors.setdefault(int(np.argmin(np.abs(times - anchor.t))), []).append(anchor)
        self.vision_floor = np.diag(np.asarray(keyframe_set.vision_floor, dtype=float) ** 2)

    def __len__(self) -> int:
        return len(self.keyframes)

    def _ahrs_schedule(self) -> dict[int, float]:
        """Keyframes that carry an AHRS factor, each with the time (s) since the previous one (inf
        for the first)."""
        chosen, last = {}, -np.inf
        for kf in self.keyframes:
            if kf.t - last >= self.options.ahrs_interval - 1e-9:
                chosen[kf.index] = kf.t - last
                last = kf.t
        return chosen

    def ahrs_sigmas(self, interval: float) -> tuple[float, float]:
        """Roll/pitch and heading sigmas (rad) of an AHRS factor ``interval`` s after the previous one.

        The AHRS errors are slow Gauss-Markov drifts (5 s tilt, 60 s heading for an AHRS-class unit):
        factors one second apart are far from independent, and fused at the plain sigmas they would
        average a heading error that has not changed as if it had been measured a hundred times. Each
        factor's variance is multiplied by :func:`fgloc.base.flight.correlated_sample_factor`, as the
        UKF does, so the graph takes from the stream the information it really carries over long
        spans (the first factor keeps the plain sigmas)."""
        o = self.options
        return self.flight.config.ahrs.fused_sigmas(interval, o.ahrs_tilt_correlation, o.ahrs_heading_correlation)

    def imu_gaps(self) -> list[int]:
        """Keyframes k whose IMU link k-1 -> k is broken by a gap."""
        return [k for k in range(1, len(self.pims)) if self.pims[k] is None]

    # ----------------------------------------------------------------------------------------

    def prior_factors(self, initial: gtsam.Values) -> gtsam.NonlinearFactorGraph:
        """Priors at the first keyframe (see the module docstring)."""
        o, keys, config = self.options, self.keys, self.flight.config
        graph = gtsam.NonlinearFactorGraph()
        pose = initial.atPose3(keys.pose(0))
        # The rotation is left to the AHRS factor (a loose pi-sigma keeps the prior full rank).
        graph.add(gtsam.PriorFactorPose3(keys.pose(0), pose, sigmas([np.pi] * 3 + [o.position_prior_sigma] * 3)))
        graph.add(gtsam.PriorFactorVector(keys.velocity(0), initial.atVector(keys.velocity(0)), sigmas(o.velocity_prior_sigma, 3)))
        graph.add(
            gtsam.PriorFactorConstantBias(
                keys.bias(0), gtsam.imuBias.ConstantBias(), sigmas([o.accel_bias_prior_sigma] * 3 + [o.gyro_bias_prior_sigma] * 3)
            )
        )
        rope_sigma, offset_sigma, marker_sigma = self.parameter_prior_sigmas()
        graph.add(gtsam.PriorFactorDouble(keys.rope(0), config.rope.length, sigmas(rope_sigma, 1)))
        graph.add(gtsam.PriorFactorPoint3(keys.offset(0), np.zeros(3), sigmas(offset_sigma, 3)))
        graph.add(gtsam.PriorFactorDouble(keys.time_offset(0), 0.0, sigmas(o.time_offset_prior_sigma, 1)))
        graph.add(gtsam.PriorFactorPoint3(keys.gnss(0), np.zeros(3), self._gnss_sigma()))
        for marker in config.markers:
            graph.add(gtsam.PriorFactorPoint3(keys.marker(0, marker.id), marker.t_LF, sigmas(marker_sigma, 3)))
            if keys.radius_scale:  # the stationary process's own sigma
                graph.add(gtsam.PriorFactorDouble(keys.scale(0, marker.id), 0.0, sigmas(o.radius_scale_sigma, 1)))
        return graph

    def anchor_factors(self, k: int) -> gtsam.NonlinearFactorGraph:
        """The :class:`StateAnchor` priors at keyframe k: the pose's position (isotropic at the
        largest axis sigma, as the pose tangent's translation is in the body frame; the rotation
        left free) and the velocity."""
        graph = gtsam.NonlinearFactorGraph()
        for anchor in self.anchors.get(k, ()):
            # The rotation is free (pi sigma; the AHRS holds it) but is the neighbour's: a Pose3
            # prior's translation error is taken in the prior's frame, turned by the rotation error.
            w, x, y, z = anchor.quaternion
            pose = gtsam.Pose3(gtsam.Rot3.Quaternion(w, x, y, z), np.asarray(anchor.position, dtype=float))
            graph.add(gtsam.PriorFactorPose3(self.keys.pose(k), pose, sigmas([np.pi] * 3 + [max(anchor.position_sigma)] * 3)))
            graph.add(gtsam.PriorFactorVector(self.keys.velocity(k), np.asarray(anchor.velocity, dtype=float), sigmas(list(anchor.velocity_sigma))))
        return graph

    def parameter_prior_sigmas(self) -> tuple[float, float, float]:
        """One-sigma priors (m) of the rope length, each axis of dt and of each marker centre: the
        flight's (flight.yaml ``priors``), unless the options override them."""
        o, priors = self.options, self.flight.config.priors
        return (priors.rope_length if o.rope_prior_sigma is None else o.rope_prior_sigma,
                priors.lever_arm if o.offset_prior_sigma is None else o.offset_prior_sigma,
                priors.marker_position if o.marker_prior_sigma is None else o.marker_prior_sigma)

    def motion_factors(self, k: int, gauss_markov: bool = True) -> gtsam.NonlinearFactorGraph:
        """IMU and random-walk factors from keyframe k-1 to k (empty for k = 0); the UAV
        position-error factor unless ``gauss_markov`` is False."""
        graph = gtsam.NonlinearFactorGraph()
        if k == 0:
            return graph
        o, keys = self.options, self.keys
        dt = self.keyframes[k].t - self.keyframes[k - 1].t
        pim = self.pims[k]
        if pim is not None:
            graph.add(combined_imu_factor(keys.pose(k - 1), keys.velocity(k - 1), keys.pose(k), keys.velocity(k), keys.bias(k - 1), keys.bias(k), pim))
        else:
            imu = self.flight.config.imu
            walk = [walk_sigma(imu.accel_bias_random_walk, dt)] * 3 + [walk_sigma(imu.gyro_bias_random_walk, dt)] * 3
            graph.add(gtsam.BetweenFactorConstantBias(keys.bias(k - 1), keys.bias(k), gtsam.imuBias.ConstantBias(), sigmas(walk)))
            # Without the IMU the velocity is only held by continuity: the bird's accelerations stay
            # within gap_acceleration (m/s^2), so the change over dt is within that times dt.
            graph.add(gtsam.BetweenFactorVector(keys.velocity(k - 1), keys.velocity(k), np.zeros(3), sigmas(o.gap_acceleration * dt, 3)))
        # Parameter variables of consecutive segments (keyframes without segments): the walk over
        # the time between the segments' first keyframes; none inside a segment.
        walks = keys.segment(k) != keys.segment(k - 1)
        # (the segment's start is looked up only where walks are added: with one segment for the
        # flight the lookup would walk back to the first keyframe at every keyframe)
        span = self.keyframes[k].t - self.keyframes[self.segment_start(k - 1)].t if walks else 0.0
        if walks:
            graph.add(scalar_walk_factor(keys.rope(k - 1), keys.rope(k), walk_sigma(o.rope_walk, span)))
            graph.add(point_walk_factor(keys.offset(k - 1), keys.offset(k), walk_sigma(o.offset_walk, span)))
            graph.add(scalar_walk_factor(keys.time_offset(k - 1), keys.time_offset(k), walk_sigma(o.time_offset_walk, span)))
        if gauss_markov:
            gnss = self.flight.config.gnss
            graph.add(gauss_markov_factor(keys.gnss(k - 1), keys.gnss(k), gnss.position_sigma, self.gnss_correlation_time, dt))
            for m in keys.marker_ids if keys.radius_scale else ():
                graph.add(scalar_gauss_markov_factor(keys.scale(k - 1, m), keys.scale(k, m), o.radius_scale_sigma, o.radius_scale_time, dt))
        for m in keys.marker_ids if walks else ():
            graph.add(point_walk_factor(keys.marker(k - 1, m), keys.marker(k, m), walk_sigma(o.marker_walk, span)))
        return graph

    def segment_start(self, k: int) -> int:
        """The first keyframe of keyframe k's parameter segment."""
        if self.keys.segments is None:
            return k
        j = k
        while j > 0 and self.keys.segment(j - 1) == self.keys.segment(k):
            j -= 1
        return j

    def measurement_factors(self, k: int, measurement: VisionFactor | None = None) -> gtsam.NonlinearFactorGraph:
        """The registered measurements' factors at keyframe k (rope, AHRS and the vision factor of
        ``measurement``, default the options'), from :data:`fgloc.estimation.measurements.registry.REGISTRY`."""
        vision = VisionFactor(measurement or self.options.measurement).kind
        graph = gtsam.NonlinearFactorGraph()
        for entry in smoother_measurements(vision):
            for factor in entry.graph_factors(self, k):
                graph.add(factor)
        return graph

    def vision_keys(self, k: int, marker_id: int) -> tuple[int, int, int, int, int, int]:
        """Keys of a vision factor at keyframe k: pose, velocity, marker centre, dt, time offset, UAV
        position error."""
        keys = self.keys
        return (keys.pose(k), keys.velocity(k), keys.marker(k, marker_id), keys.offset(k), keys.time_offset(k), keys.gnss(k))

    def fix_keys(self, k: int, marker_id: int) -> tuple[int, ...]:
        """Keys of a fiducial position factor at keyframe k: :meth:`vision_keys`, then the marker's
        radius scale when the graph has it."""
        keys = self.vision_keys(k, marker_id)
        return keys + (self.keys.scale(k, marker_id),) if self.keys.radius_scale else keys

    @property
    def gnss_correlation_time(self) -> float:
        """Correlation time (s) of the UAV's position error: the option when set, else flight.yaml's."""
        chosen = self.options.gnss_correlation_time
        return self.flight.config.gnss.position_correlation_time if chosen is None else chosen

    def _gnss_sigma(self) -> gtsam.noiseModel.Base:
        return sigmas(max(self.flight.config.gnss.position_sigma, 1e-6), 3)

    def keyframe_factors(self, k: int, initial: gtsam.Values | None = None) -> gtsam.NonlinearFactorGraph:
        """All factors whose newest keyframe is k (priors too for k = 0, around ``initial``)."""
        graph = gtsam.NonlinearFactorGraph()
        if k == 0:
            if initial is None:
                raise ValueError("the first keyframe's priors need the initial values")
            graph.push_back(self.prior_factors(initial))
        graph.push_back(self.motion_factors(k))
        graph.push_back(self.measurement_factors(k))
        graph.push_back(self.anchor_factors(k))
        return graph

    def builtin_graph(self, initial: gtsam.Values) -> gtsam.NonlinearFactorGraph:
        """Every factor the vectorized batch solver does not evaluate itself
        (:mod:`fgloc.estimation.smoothing.vectorized`): priors, IMU, random walks, and the registered
        measurements without a vectorized form (the AHRS)."""
        graph = gtsam.NonlinearFactorGraph()
        for k in range(len(self.keyframes)):
            graph.push_back(self.builtin_factors(k, initial))
        return graph

    def builtin_factors(self, k: int, initial: gtsam.Values | None = None) -> gtsam.NonlinearFactorGraph:
        """The factors of :meth:`builtin_graph` whose newest keyframe is k (the priors too for k = 0,
        around ``initial``)."""
        graph = gtsam.NonlinearFactorGraph()
        if k == 0:
            if initial is None:
                raise ValueError("the first keyframe's priors need the initial values")
            graph.push_back(self.prior_factors(initial))
        graph.push_back(self.motion_factors(k, gauss_markov=False))
        for entry in smoother_measurements(self.options.measurement.kind):
            if entry.vectorized is None:
                for factor in entry.graph_factors(self, k):
                    graph.add(factor)
        graph.push_back(self.anchor_factors(k))
        return graph

    def full_graph(self, initial: gtsam.Values) -> gtsam.NonlinearFactorGraph:
        """The whole flight's graph."""
        graph = gtsam.NonlinearFactorGraph()
        for k in range(len(self.keyframes)):
            graph.push_back(self.keyframe_factors(k, initial))
        return graph

    def ordering(self) -> gtsam.Ordering:
        """Elimination order along time: the graph is a chain of keyframes, so eliminating keyframe
        by keyframe keeps the fill-in to one keyframe's separator (as good as COLAMD, no cost)."""
        ordering = gtsam.Ordering()
        for k in range(len(self.keyframes)):
            for key in self.keys.of_keyframe(k):
                ordering.push_back(key)
        return ordering
