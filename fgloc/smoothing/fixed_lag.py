"""Fixed-lag smoothing: gtsam's IncrementalFixedLagSmoother (ISAM2 over a sliding window).

Keyframes arrive in time order with their factors; variables older than ``options.lag`` s behind the
newest keyframe are marginalized. Two estimates come out: the **head** (each keyframe's estimate
when it was the newest, i.e. a filter with IMU preintegration) and the **lagged** one (each
keyframe's estimate just before it leaves the window, i.e. smoothed with ``lag`` s of future
measurements); the latter is ``SmootherResult.trajectory``.

Recovery: an IndeterminantLinearSystem from ISAM2 (e.g. an IMU dropout leaves the new keyframe's
velocity and bias unconstrained) must not end a run. The smoother is rebuilt around the last good
head keyframe with priors from its estimate and marginal covariance (re-anchoring); if the new
keyframe is still singular, loose priors around its prediction close the gap. Each recovery is
reported in ``diagnostics["recoveries"]``.
"""

from __future__ import annotations

import gtsam
import numpy as np

from fgloc.smoothing.batch import first_line
from fgloc.smoothing.graph import FlightGraph
from fgloc.smoothing.options import SmootherResult
from fgloc.smoothing.output import values_to_trajectory

# Loose sigmas of the priors that close an unconstrained keyframe after a failure (per tangent
# block: pose rotation/translation, velocity, bias acc/gyro, rope, dt, time offset, UAV error, marker).
_LOOSE = {"pose": [0.5] * 3 + [1.0] * 3, "velocity": 5.0, "bias": [0.1] * 3 + [0.01] * 3, "rope": 0.5,
          "offset": 0.2, "time_offset": 0.05, "gnss": 0.1, "marker": 0.1}


def is_indeterminant(error: Exception) -> bool:
    """True for gtsam's IndeterminantLinearSystemException (raised as RuntimeError in Python)."""
    return "ndetermina" in str(error)  # gtsam spells it both "Indeterminant" and "Indeterminate"


def _params(options) -> gtsam.ISAM2Params:
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(options.relinearize_threshold)
    # Relinearizing the whole window at every keyframe re-runs every vision factor's Python callback
    # with a copy of the window's Values and re-eliminates the window (measured: 53 ms per keyframe);
    # checking every few keyframes keeps the work proportional to what is new.
    params.relinearizeSkip = options.relinearize_skip
    # Marginalization removes factors every step; without reusing their slots the factor index grows
    # without bound (and so does ISAM2's bookkeeping).
    params.findUnusedFactorSlots = True
    # Cholesky on the normal equations squares the conditioning; with sub-millisecond time-offset and
    # millimetre parameter random walks next to metre-level states it reports near-singular systems
    # that QR (on the Jacobians) solves fine (measured on flight2: Cholesky fails at keyframe 1).
    params.setFactorization("QR")
    return params


class _Window:
    """The smoother and what it holds."""

    def __init__(self, graph: FlightGraph):
        self.graph = graph
        self.smoother = gtsam.IncrementalFixedLagSmoother(graph.options.lag, _params(graph.options))
        self.keyframes: list[int] = []  # keyframe indices inside the window, oldest first

    def update(self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values, k: int) -> None:
        t = self.graph.keyframes[k].t
        timestamps = {key: t for key in values.keys()}
        self.smoother.update(factors, values, timestamps)
        if not self.keyframes or self.keyframes[-1] != k:
            self.keyframes.append(k)


def _loose_priors(graph: FlightGraph, k: int, values: gtsam.Values) -> gtsam.NonlinearFactorGraph:
    keys = graph.keys
    noise = lambda s, d=None: gtsam.noiseModel.Diagonal.Sigmas(np.full(d, s) if d else np.asarray(s, float))  # noqa: E731
    priors = gtsam.NonlinearFactorGraph()
    priors.add(gtsam.PriorFactorPose3(keys.pose(k), values.atPose3(keys.pose(k)), noise(_LOOSE["pose"])))
    priors.add(gtsam.PriorFactorVector(keys.velocity(k), values.atVector(keys.velocity(k)), noise(_LOOSE["velocity"], 3)))
    priors.add(gtsam.PriorFactorConstantBias(keys.bias(k), values.atConstantBias(keys.bias(k)), noise(_LOOSE["bias"])))
    priors.add(gtsam.PriorFactorDouble(keys.rope(k), values.atDouble(keys.rope(k)), noise(_LOOSE["rope"], 1)))
    priors.add(gtsam.PriorFactorPoint3(keys.offset(k), values.atPoint3(keys.offset(k)), noise(_LOOSE["offset"], 3)))
    priors.add(gtsam.PriorFactorDouble(keys.time_offset(k), values.atDouble(keys.time_offset(k)), noise(_LOOSE["time_offset"], 1)))
    priors.add(gtsam.PriorFactorPoint3(keys.gnss(k), values.atPoint3(keys.gnss(k)), noise(_LOOSE["gnss"], 3)))
    for m in keys.marker_ids:
        priors.add(gtsam.PriorFactorPoint3(keys.marker(k, m), values.atPoint3(keys.marker(k, m)), noise(_LOOSE["marker"], 3)))
    return priors


def _anchor_priors(graph: FlightGraph, k: int, values: gtsam.Values, covariances: dict[int, np.ndarray]) -> gtsam.NonlinearFactorGraph:
    """Priors holding keyframe k at ``values`` with its marginal covariances (loose where missing)."""
    loose = _loose_priors(graph, k, values)
    priors = gtsam.NonlinearFactorGraph()
    for i in range(loose.size()):
        factor = loose.at(i)
        key = factor.keys()[0]
        covariance = covariances.get(key)
        if covariance is None:
            priors.add(factor)
            continue
        model = gtsam.noiseModel.Gaussian.Covariance(0.5 * (covariance + covariance.T) + 1e-12 * np.eye(len(covariance)))
        priors.add(_prior_like(factor, values, key, model))
    return priors


def _prior_like(factor, values: gtsam.Values, key: int, model) -> gtsam.NonlinearFactor:
    for cls, getter in (
        (gtsam.PriorFactorPose3, values.atPose3),
        (gtsam.PriorFactorVector, values.atVector),
        (gtsam.PriorFactorConstantBias, values.atConstantBias),
        (gtsam.PriorFactorPoint3, values.atPoint3),
        (gtsam.PriorFactorDouble, values.atDouble),
    ):
        if isinstance(factor, cls):
            return cls(key, getter(key), model)
    raise TypeError(type(factor))


def _predict(graph: FlightGraph, k: int, estimate: gtsam.Values, initial: gtsam.Values) -> gtsam.Values:
    """Values of keyframe k: the IMU prediction from the estimate of k-1 where the IMU link exists,
    the previous parameters for the slowly varying states, the initialization otherwise."""
    keys = graph.keys
    values = gtsam.Values()
    pim = graph.pims[k] if k > 0 else None
    if k > 0 and estimate.exists(keys.pose(k - 1)):
        bias = estimate.atConstantBias(keys.bias(k - 1))
        if pim is not None:
            state = pim.predict(gtsam.NavState(estimate.atPose3(keys.pose(k - 1)), estimate.atVector(keys.velocity(k - 1))), bias)
            values.insert(keys.pose(k), state.pose())
            values.insert(keys.velocity(k), state.velocity())
        else:
            values.insert(keys.pose(k), initial.atPose3(keys.pose(k)))
            values.insert(keys.velocity(k), initial.atVector(keys.velocity(k)))
        values.insert(keys.bias(k), bias)
        values.insert(keys.rope(k), estimate.atDouble(keys.rope(k - 1)))
        values.insert(keys.offset(k), estimate.atPoint3(keys.offset(k - 1)))
        values.insert(keys.time_offset(k), estimate.atDouble(keys.time_offset(k - 1)))
        values.insert(keys.gnss(k), estimate.atPoint3(keys.gnss(k - 1)))
        for m in keys.marker_ids:
            values.insert(keys.marker(k, m), estimate.atPoint3(keys.marker(k - 1, m)))
        return values
    for key in keys.of_keyframe(k):
        values.insert(key, initial.atPose3(key) if key == keys.pose(k) else _any(initial, key))
    return values


def _any(values: gtsam.Values, key: int):
    for getter in (values.atVector, values.atConstantBias, values.atDouble, values.atPoint3):
        try:
            return getter(key)
        except RuntimeError:
            continue
    raise KeyError(key)


def _covariances(smoother: gtsam.IncrementalFixedLagSmoother, keys: list[int]) -> dict[int, np.ndarray]:
    out = {}
    for key in keys:
        try:
            out[key] = smoother.marginalCovariance(key)
        except (RuntimeError, IndexError):  # a smoother that just failed may have lost the key
            continue
    return out


def _hold_parameter_covariances(graph: FlightGraph, covariances: dict[int, np.ndarray]) -> None:
    """Fill the covariances between the keyframes where they were computed with the latest computed
    one (sampled every covariance_interval; the pose's is held in the body frame)."""
    keys = graph.keys
    latest: dict[str, np.ndarray] = {}
    for k in range(len(graph)):
        for name, key in (("pose", keys.pose(k)), ("velocity", keys.velocity(k)), ("bias", keys.bias(k)), ("rope", keys.rope(k)), ("offset", keys.offset(k)),
                          ("tau", keys.time_offset(k)), ("gnss", keys.gnss(k)),
                          *((f"m{m}", keys.marker(k, m)) for m in keys.marker_ids)):
            if key in covariances:
                latest[name] = covariances[key]
            elif name in latest:
                covariances[key] = latest[name]


def run_fixed_lag(graph: FlightGraph, initial: gtsam.Values, report=lambda fraction: None) -> SmootherResult:
    """Run the fixed-lag smoother over the flight (see the module docstring)."""
    options, keys = graph.options, graph.keys
    n = len(graph)
    window = _Window(graph)
    lagged_values, head_values = gtsam.Values(), gtsam.Values()
    lagged_cov: dict[int, np.ndarray] = {}
    head_cov: dict[int, np.ndarray] = {}
    estimate = gtsam.Values()
    last_good_cov: dict[int, np.ndarray] = {}
    recoveries: list[dict] = []
    times = np.array([kf.t for kf in graph.keyframes])

    last_parameter_time = -np.inf

    def retire(indices: list[int]) -> None:
        nonlocal last_parameter_time
        for j in indices:
            kf_keys = keys.of_keyframe(j)
            for key in kf_keys:
                lagged_values.insert(key, _any(estimate, key) if key != keys.pose(j) else estimate.atPose3(key))
            if options.marginals and times[j] - last_parameter_time >= options.covariance_interval - 1e-9:
                # A marginal of the window's oldest keyframe costs milliseconds in ISAM2 (it sits deepest
                # in the Bayes tree): one keyframe every covariance_interval, held in between.
                lagged_cov.update(_covariances(window.smoother, kf_keys))
                last_parameter_time = times[j]

    for k in range(n):
        leaving = [j for j in window.keyframes if times[j] < times[k] - options.lag]
        retire(leaving)
        window.keyframes = [j for j in window.keyframes if j not in leaving]
        factors = graph.keyframe_factors(k, initial)
        values = _predict(graph, k, estimate, initial)
        try:
            window.update(factors, values, k)
        except RuntimeError as error:
            if not is_indeterminant(error):
                raise
            recoveries.append({"keyframe": k, "t": float(times[k]), "error": first_line(error)})
            window = _recover(graph, k, estimate, last_good_cov, factors, values, window, retire)
        estimate = window.smoother.calculateEstimate()
        head_keys = keys.of_keyframe(k)
        for key in head_keys:
            head_values.insert(key, _any(estimate, key) if key != keys.pose(k) else estimate.atPose3(key))
        if options.head_covariance:
            last_good_cov = _covariances(window.smoother, [keys.pose(k), keys.velocity(k)])
            head_cov.update(last_good_cov)
        if k % 50 == 0:
            report(0.1 + 0.85 * k / n)
    retire(window.keyframes)
    indices = list(range(n))
    if options.marginals:
        _hold_parameter_covariances(graph, lagged_cov)
    lagged = values_to_trajectory(times, indices, lagged_values, keys, lagged_cov if options.marginals else None)
    head = values_to_trajectory(times, indices, head_values, keys, head_cov if options.head_covariance else None)
    return SmootherResult(lagged, 0.0, {"recoveries": recoveries, "lag": options.lag}, head)


def _recover(graph, k, estimate, last_good_cov, factors, values, window, retire) -> _Window:
    """Rebuild the smoother around the last good head keyframe (k-1) and add keyframe k again."""
    keys = graph.keys
    # Keyframes still in the old window other than the anchor leave now, with their last estimates.
    anchor = k - 1 if k > 0 and estimate.exists(keys.pose(k - 1)) else None
    retire([j for j in window.keyframes if j != anchor and j != k])
    fresh = _Window(graph)
    if anchor is not None:
        anchor_values = gtsam.Values()
        for key in keys.of_keyframe(anchor):
            anchor_values.insert(key, _any(estimate, key) if key != keys.pose(anchor) else estimate.atPose3(key))
        fresh.update(_anchor_priors(graph, anchor, anchor_values, last_good_cov), anchor_values, anchor)
    try:
        fresh.update(factors, values, k)
    except RuntimeError as error:
        if not is_indeterminant(error):
            raise
        fresh = _Window(graph)
        if anchor is not None:
            fresh.update(_anchor_priors(graph, anchor, anchor_values, last_good_cov), anchor_values, anchor)
        closed = gtsam.NonlinearFactorGraph()
        closed.push_back(factors)
        closed.push_back(_loose_priors(graph, k, values))
        fresh.update(closed, values, k)
    return fresh
