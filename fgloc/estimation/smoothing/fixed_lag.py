"""Fixed-lag smoothing: gtsam's IncrementalFixedLagSmoother (ISAM2 over a sliding window).

Keyframes arrive in time order with their factors; variables older than ``options.lag`` s behind the
newest keyframe are marginalized. Two estimates come out: the **head** (each keyframe's estimate
when it was the newest, i.e. a filter with IMU preintegration) and the **lagged** one (each
keyframe's estimate just before it leaves the window, i.e. smoothed with ``lag`` s of future
measurements); the latter is ``SmootherResult.trajectory``.

Slowly varying parameters (rope length, dt, time offset, marker centres): with
``options.parameter_segment`` (run_smoother sets it from ``fixed_lag_parameter_segment``) the
keyframes of a segment share one variable of each; a variable's timestamp is refreshed by every
keyframe that uses it, so it stays in the window until its segment's last keyframe leaves (inf:
never) and marginalizing older keyframes folds their information into it. Without segments each
keyframe has its own, tied by random walks. The outputs are per keyframe either way: a keyframe's
parameters are the estimate of its variables at the moment its estimate is taken.

Recovery: an IndeterminantLinearSystem from ISAM2 (e.g. an IMU dropout leaves the new keyframe's
velocity and bias unconstrained) must not end a run. The smoother is rebuilt around the last good
head keyframe with priors from its estimate and marginal covariance (re-anchoring); if the new
keyframe is still singular, loose priors around its prediction close the gap. Each recovery is
reported in ``diagnostics["recoveries"]``.
"""

from __future__ import annotations

import gtsam
import numpy as np

from fgloc.estimation.smoothing.batch import first_line
from fgloc.estimation.smoothing.graph import FlightGraph, Keys
from fgloc.estimation.smoothing.options import FixedLagSolver, SmootherResult
from fgloc.estimation.smoothing.output import values_to_trajectory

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
        # Every variable keyframe k uses is stamped with its time, the parameters it shares with
        # earlier keyframes (parameter segments) too: they stay while a keyframe in the window uses
        # them (a shared one is keyframe k-1's, stamped one keyframe ago, so still held).
        timestamps = {key: t for key in values.keys()}
        for key in self.graph.keys.parameters_of(k):
            timestamps[key] = t
        self.smoother.update(factors, values, timestamps)
        for _ in range(self.graph.options.fixed_lag_iterations - 1):  # further Gauss-Newton steps on the window
            self.smoother.update()
        if not self.keyframes or self.keyframes[-1] != k:
            self.keyframes.append(k)


def _loose_priors(graph: FlightGraph, k: int, values: gtsam.Values) -> gtsam.NonlinearFactorGraph:
    """Loose priors on keyframe k's variables that ``values`` holds (parameters shared with an
    earlier keyframe are not among a new keyframe's values)."""
    keys = graph.keys
    noise = lambda s, d=None: gtsam.noiseModel.Diagonal.Sigmas(np.full(d, s) if d else np.asarray(s, float))  # noqa: E731
    table = [
        (keys.pose(k), gtsam.PriorFactorPose3, values.atPose3, noise(_LOOSE["pose"])),
        (keys.velocity(k), gtsam.PriorFactorVector, values.atVector, noise(_LOOSE["velocity"], 3)),
        (keys.bias(k), gtsam.PriorFactorConstantBias, values.atConstantBias, noise(_LOOSE["bias"])),
        (keys.rope(k), gtsam.PriorFactorDouble, values.atDouble, noise(_LOOSE["rope"], 1)),
        (keys.offset(k), gtsam.PriorFactorPoint3, values.atPoint3, noise(_LOOSE["offset"], 3)),
        (keys.time_offset(k), gtsam.PriorFactorDouble, values.atDouble, noise(_LOOSE["time_offset"], 1)),
        (keys.gnss(k), gtsam.PriorFactorPoint3, values.atPoint3, noise(_LOOSE["gnss"], 3)),
        *((keys.marker(k, m), gtsam.PriorFactorPoint3, values.atPoint3, noise(_LOOSE["marker"], 3)) for m in keys.marker_ids),
    ]
    priors = gtsam.NonlinearFactorGraph()
    for key, cls, getter, model in table:
        if values.exists(key):
            priors.add(cls(key, getter(key), model))
    return priors


def _anchor_priors(graph: FlightGraph, k: int, values: gtsam.Values, covariances: dict[int, np.ndarray],
                   joint: tuple[list[int], np.ndarray] | None = None) -> gtsam.NonlinearFactorGraph:
    """Priors holding keyframe k at ``values`` with its marginal covariances (loose where missing);
    ``joint`` (keys, covariance), when given, is one prior on those vector-valued keys together."""
    loose = _loose_priors(graph, k, values)
    priors = gtsam.NonlinearFactorGraph()
    jointly = set(joint[0]) if joint is not None and all(values.exists(key) for key in joint[0]) else set()
    if jointly:
        priors.add(_joint_prior(joint[0], values, joint[1]))
    for i in range(loose.size()):
        factor = loose.at(i)
        key = factor.keys()[0]
        if key in jointly:
            continue
        covariance = covariances.get(key)
        if covariance is None:
            priors.add(factor)
            continue
        model = gtsam.noiseModel.Gaussian.Covariance(0.5 * (covariance + covariance.T) + 1e-12 * np.eye(len(covariance)))
        priors.add(_prior_like(factor, values, key, model))
    return priors


def _joint_prior(keys: list[int], values: gtsam.Values, covariance: np.ndarray) -> gtsam.CustomFactor:
    """One Gaussian prior on several vector-valued variables (doubles and Point3s) at ``values``
    with their joint covariance: the rope length and dt are strongly correlated (both move the
    bird along the rope), so separate marginal priors would claim information the smoother never
    had."""
    vector = lambda v, key: np.atleast_1d(np.asarray(value_of(v, key), dtype=float))  # noqa: E731
    mean = [vector(values, key) for key in keys]
    dims = [len(m) for m in mean]
    starts = np.cumsum([0] + dims)
    x0 = np.concatenate(mean)
    model = gtsam.noiseModel.Gaussian.Covariance(0.5 * (covariance + covariance.T) + 1e-12 * np.eye(len(covariance)))

    def error(this: gtsam.CustomFactor, v: gtsam.Values, H: list | None) -> np.ndarray:
        if H is not None:
            for i in range(len(keys)):
                block = np.zeros((len(x0), dims[i]))
                block[starts[i] : starts[i + 1]] = np.eye(dims[i])
                H[i] = block
        return np.concatenate([vector(v, key) for key in keys]) - x0

    return gtsam.CustomFactor(model, keys, error)


def _joint_covariance(smoother: gtsam.IncrementalFixedLagSmoother, keys: list[int]) -> tuple[list[int], np.ndarray] | None:
    """Joint marginal covariance of ``keys`` in the window (None when ISAM2 cannot give it)."""
    vector = gtsam.KeyVector()
    for key in keys:
        vector.append(key)
    try:
        return list(keys), smoother.getISAM2().jointMarginalCovariance(vector).fullMatrix()
    except (RuntimeError, IndexError):
        return None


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


def predict_keyframe(graph: FlightGraph, k: int, estimate: gtsam.Values, initial: gtsam.Values, values=None) -> gtsam.Values:
    """Values of keyframe k: the IMU prediction from the estimate of k-1 where the IMU link exists,
    the previous parameters for the slowly varying states, the initialization otherwise; into
    ``values`` when given (anything with ``insert``; default a new gtsam.Values)."""
    keys = graph.keys
    values = gtsam.Values() if values is None else values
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
        values.insert(keys.gnss(k), estimate.atPoint3(keys.gnss(k - 1)))
        for m in keys.marker_ids if keys.radius_scale else ():  # a Gauss-Markov process: the previous value
            values.insert(keys.scale(k, m), estimate.atDouble(keys.scale(k - 1, m)))
        for key, previous in zip(keys.parameters_of(k), keys.parameters_of(k - 1)):
            if not estimate.exists(key):  # a new parameter segment (or keyframe) starts at the previous value
                values.insert(key, value_of(estimate, previous))
        return values
    for key in keys.of_keyframe(k):
        if key == keys.pose(k):
            values.insert(key, initial.atPose3(key))
        elif not estimate.exists(key):  # parameters shared with a keyframe in the window are there
            values.insert(key, value_of(initial, key))
    return values


def value_of(values: gtsam.Values, key: int):
    """The value of a vector, bias, double or Point3 key (whichever type it holds)."""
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


def hold_covariances(graph: FlightGraph, keys: Keys, covariances: dict[int, np.ndarray]) -> None:
    """Fill the covariances (under the per-keyframe ``keys``) between the keyframes where they were
    computed with the latest computed one (sampled every covariance_interval; the pose's is held in
    the body frame)."""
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
    """Run gtsam's IncrementalFixedLagSmoother over the flight (see the module docstring; the other
    solver is :func:`fgloc.estimation.smoothing.sliding_window.run_sliding_window`)."""
    options, keys = graph.options, graph.keys
    # The outputs are per keyframe even where keyframes share parameter variables.
    out_keys = Keys(keys.marker_ids)
    n = len(graph)
    window = _Window(graph)
    lagged_values, head_values = gtsam.Values(), gtsam.Values()
    lagged_cov: dict[int, np.ndarray] = {}
    head_cov: dict[int, np.ndarray] = {}
    estimate = gtsam.Values()
    last_good_cov: dict[int, np.ndarray] = {}
    parameter_joint: tuple[list[int], np.ndarray] | None = None
    recoveries: list[dict] = []
    times = np.array([kf.t for kf in graph.keyframes])

    last_parameter_time = -np.inf
    last_head_parameter_time = -np.inf

    def store(target: gtsam.Values, j: int) -> None:
        store_keyframe(keys, out_keys, target, estimate, j)

    def renamed(covariances: dict[int, np.ndarray], j: int) -> dict[int, np.ndarray]:
        return renamed_covariances(keys, out_keys, covariances, j)

    def retire(indices: list[int]) -> None:
        nonlocal last_parameter_time
        for j in indices:
            store(lagged_values, j)
            if options.marginals and times[j] - last_parameter_time >= options.covariance_interval - 1e-9:
                # A marginal of the window's oldest keyframe costs milliseconds in ISAM2 (it sits deepest
                # in the Bayes tree): one keyframe every covariance_interval, held in between.
                lagged_cov.update(renamed(_covariances(window.smoother, keys.of_keyframe(j)), j))
                last_parameter_time = times[j]

    for k in range(n):
        leaving = [j for j in window.keyframes if times[j] < times[k] - options.lag]
        retire(leaving)
        window.keyframes = [j for j in window.keyframes if j not in leaving]
        factors = graph.keyframe_factors(k, initial)
        values = predict_keyframe(graph, k, estimate, initial)
        try:
            window.update(factors, values, k)
        except RuntimeError as error:
            if not is_indeterminant(error):
                raise
            recoveries.append({"keyframe": k, "t": float(times[k]), "error": first_line(error)})
            window = _recover(graph, k, estimate, last_good_cov, factors, values, window, retire, parameter_joint)
        estimate = window.smoother.calculateEstimate()
        store(head_values, k)
        if options.head_covariance:
            last_good_cov = _covariances(window.smoother, [keys.pose(k), keys.velocity(k)])
            head_cov.update(last_good_cov)
        if keys.segments is not None and times[k] - last_head_parameter_time >= options.covariance_interval - 1e-9:
            # What the shared parameters have accumulated must survive a recovery (re-anchoring):
            # their marginals (cheap: they sit at the Bayes tree's root) every covariance_interval.
            parameter_joint = _joint_covariance(window.smoother, keys.parameters_of(k))
            last_head_parameter_time = times[k]
        if k % 50 == 0:
            report(0.1 + 0.85 * k / n)
    retire(window.keyframes)
    return fixed_lag_result(graph, lagged_values, head_values, lagged_cov, head_cov,
                            {"solver": FixedLagSolver.ISAM2.value, "recoveries": recoveries, "lag": options.lag})


def store_keyframe(keys: Keys, out_keys: Keys, target: gtsam.Values, estimate: gtsam.Values, j: int) -> None:
    """Keyframe j's variables of ``estimate`` into ``target`` under the per-keyframe ``out_keys``."""
    for key, out in zip(keys.of_keyframe(j), out_keys.of_keyframe(j)):
        target.insert(out, estimate.atPose3(key) if key == keys.pose(j) else value_of(estimate, key))


def renamed_covariances(keys: Keys, out_keys: Keys, covariances: dict[int, np.ndarray], j: int) -> dict[int, np.ndarray]:
    """Keyframe j's covariances under the per-keyframe ``out_keys``."""
    return {out: covariances[key] for key, out in zip(keys.of_keyframe(j), out_keys.of_keyframe(j)) if key in covariances}


def fixed_lag_result(graph: FlightGraph, lagged_values: gtsam.Values, head_values: gtsam.Values, lagged_cov: dict,
                     head_cov: dict, diagnostics: dict) -> SmootherResult:
    """The lagged and head trajectories of a fixed-lag run (either solver)."""
    options = graph.options
    out_keys = Keys(graph.keys.marker_ids)
    times = np.array([kf.t for kf in graph.keyframes])
    indices = list(range(len(graph)))
    if options.marginals:
        hold_covariances(graph, out_keys, lagged_cov)
    lagged = values_to_trajectory(times, indices, lagged_values, out_keys, lagged_cov if options.marginals else None)
    head = values_to_trajectory(times, indices, head_values, out_keys, head_cov if options.head_covariance else None)
    return SmootherResult(lagged, 0.0, diagnostics, head)


def _recover(graph, k, estimate, last_good_cov, factors, values, window, retire, parameter_joint=None) -> _Window:
    """Rebuild the smoother around the last good head keyframe (k-1) and add keyframe k again
    (the shared parameters, if any, with their last joint covariance)."""
    keys = graph.keys
    # Keyframes still in the old window other than the anchor leave now, with their last estimates.
    anchor = k - 1 if k > 0 and estimate.exists(keys.pose(k - 1)) else None
    retire([j for j in window.keyframes if j != anchor and j != k])
    fresh = _Window(graph)
    if anchor is not None:
        anchor_values = gtsam.Values()
        for key in keys.of_keyframe(anchor):
            anchor_values.insert(key, value_of(estimate, key) if key != keys.pose(anchor) else estimate.atPose3(key))
        fresh.update(_anchor_priors(graph, anchor, anchor_values, last_good_cov, parameter_joint), anchor_values, anchor)
    try:
        fresh.update(factors, values, k)
    except RuntimeError as error:
        if not is_indeterminant(error):
            raise
        fresh = _Window(graph)
        if anchor is not None:
            fresh.update(_anchor_priors(graph, anchor, anchor_values, last_good_cov, parameter_joint), anchor_values, anchor)
        closed = gtsam.NonlinearFactorGraph()
        closed.push_back(factors)
        closed.push_back(_loose_priors(graph, k, values))
        fresh.update(closed, values, k)
    return fresh
