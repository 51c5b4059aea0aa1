"""The smoother's entry points: :func:`run_smoother` and :func:`cramer_rao_bound`."""

from __future__ import annotations

import time
from dataclasses import asdict
from typing import Callable

import gtsam
import numpy as np

from fgloc.base.errors import EstimationError
from fgloc.base.flight import Flight, Trajectory
from fgloc.estimation.measurements import ConicObservations, conic_observations, fiducial_fixes
from fgloc.estimation.measurements.explained import FixTable
from fgloc.estimation.measurements.heading import align_flight_heading
from fgloc.estimation.smoothing.batch import first_line, marginal_covariances, solve_batch
from fgloc.estimation.smoothing.graph import FlightGraph, StateAnchor
from fgloc.estimation.smoothing.initialization import InitialStates, trajectory_initial_states, trajectory_initial_values, truth_values, vision_initial_states
from fgloc.estimation.smoothing.keyframes import build_keyframes
from fgloc.estimation.smoothing.options import BatchSolver, FixedLagSolver, SmootherMethod, SmootherOptions, SmootherResult, VisionFactor
from fgloc.estimation.smoothing.output import values_to_trajectory

Progress = Callable[[float], None]


def build_graph(flight: Flight, options: SmootherOptions, observations: ConicObservations | None = None,
                anchors: tuple[StateAnchor, ...] = ()) -> FlightGraph:
    """Keyframes and factors of a flight (nothing optimized yet); ``observations``: the flight's conic
    geometry when already computed; ``anchors``: position/velocity priors (a bridged batch window's)."""
    return FlightGraph(flight, build_keyframes(flight, options, observations), options, anchors)


def initial_values(graph: FlightGraph, initial: Trajectory | None = None) -> gtsam.Values:
    """Initial values: from ``initial`` (e.g. the UKF's estimate) when given, else vision plus AHRS."""
    return initial_states(graph, initial).values()


def initial_states(graph: FlightGraph, initial: Trajectory | None = None) -> InitialStates:
    """:func:`initial_values` as arrays (one keyframe's gtsam.Values at a time, for the sliding window)."""
    return vision_initial_states(graph) if initial is None else trajectory_initial_states(graph, initial)


def run_smoother(
    flight: Flight,
    method: SmootherMethod | str = SmootherMethod.BATCH,
    options: SmootherOptions = SmootherOptions(),
    initial: Trajectory | None = None,
    progress: Progress | None = None,
    anchors: tuple[StateAnchor, ...] = (),
    keep_fixes: bool = False,
) -> SmootherResult:
    """Smooth a flight with the factor graph: full batch (Levenberg-Marquardt over all keyframes) or
    fixed lag (incremental smoother over a ``options.lag`` s window). ``initial`` (a previous
    estimate, e.g. the UKF's) seeds the batch; otherwise vision plus AHRS does. ``progress(fraction)``
    is called with increasing fractions. ``anchors``: position/velocity priors added to the graph
    (what a batch window without vision takes from its neighbours). ``keep_fixes``: the result keeps
    the fixes the run was fed as arrays (``SmootherResult.fixes``; not for the windowed batch), so
    that the estimate can be judged on them without making them again. Raises :class:`EstimationError` when the flight cannot be
    estimated (no keyframes, no measurements, a singular graph that cannot be recovered)."""
    method = SmootherMethod(method)
    report = progress or (lambda fraction: None)
    start = time.perf_counter()
    window = options.batch_window
    if method is SmootherMethod.BATCH and window is not None and flight.end - flight.start > window:
        return _run_windowed(flight, options, initial, report, start)
    if method is not SmootherMethod.BATCH:
        from dataclasses import replace

        options = replace(options, keyframe_stride=options.fixed_lag_stride, parameter_segment=options.fixed_lag_parameter_segment)
        if method is SmootherMethod.ISAM2:  # gtsam's ISAM2 over the whole flight (a sliding window of it would be the batch)
            options = replace(options, lag=float(flight.end - flight.start) + 1.0, fixed_lag_solver=FixedLagSolver.ISAM2)
        if FixedLagSolver(options.fixed_lag_solver) is FixedLagSolver.SLIDING_WINDOW:
            if options.radius_scale_state:
                # Its window keeps a fixed 18-dimensional state per keyframe; ISAM2 takes any graph.
                raise EstimationError("radius_scale_state: the fixed-lag smoother's sliding-window solver has no radius-scale "
                                      "states; use the isam2 solver (fgloc smooth --solver isam2) or the batch smoother")
            options = replace(options, radius_scale_state=False)
    # The fix front end's per-conic geometry, once for the run: the heading alignment and the keyframes share it.
    observations = conic_observations(flight, options.measurements) if flight.conics is not None else None
    flight, alignment = align_flight_heading(flight, options.measurements, observations)
    # The fixes first, then the conic geometry goes (a 30-minute flight's is ~180 MB, which the
    # keyframes' records would otherwise join at the peak).
    fixes = fiducial_fixes(flight, options.measurements, observations) if flight.conics is not None else []
    del observations
    graph = FlightGraph(flight, build_keyframes(flight, options, fixes=fixes), options, anchors)
    fed = FixTable.of(fixes) if keep_fixes else None
    del fixes
    report(0.1)
    counts = _counts(graph)  # before the run: the fixed lag drops the keyframes' fix records as it goes
    if method is SmootherMethod.BATCH:
        result = _run_batch(graph, initial, report)
    else:
        from fgloc.estimation.smoothing.fixed_lag import run_fixed_lag
        from fgloc.estimation.smoothing.sliding_window import run_sliding_window

        solver = FixedLagSolver(options.fixed_lag_solver)
        if solver is FixedLagSolver.SLIDING_WINDOW:
            states = initial_states(graph, initial)
            # The fixes made the initial values; the window reads the keyframes' observations only
            # (a 30-minute flight's fix records with their conics are ~100 MB).
            graph.fixes = []
            result = run_sliding_window(graph, states, report, release_fixes=True)
        else:
            result = run_fixed_lag(graph, initial_values(graph, initial), report)
    result.runtime = time.perf_counter() - start
    result.fixes = fed
    result.diagnostics.update(counts)
    result.diagnostics["heading_alignment"] = None if alignment is None else asdict(alignment)
    result.diagnostics["imu_gaps"] = flight.imu.gaps(options.max_imu_gap).tolist()
    report(1.0)
    return result


def _run_windowed(flight: Flight, options: SmootherOptions, initial: Trajectory | None, report: Progress, start: float) -> SmootherResult:
    """The batch over overlapping windows of ``options.batch_window`` s
    (:mod:`fgloc.estimation.smoothing.windows`), each window this function's own batch."""
    from dataclasses import replace

    from fgloc.estimation.smoothing.windows import run_windowed_batch

    whole = replace(options, batch_window=None)
    kept: dict = {}

    def batch(part: Flight, part_initial: Trajectory | None, part_progress: Progress, anchors: tuple = ()) -> SmootherResult:
        result = run_smoother(part, SmootherMethod.BATCH, whole, part_initial, part_progress, anchors)
        kept.setdefault("heading_alignment", result.diagnostics.get("heading_alignment"))
        kept["converged"] = kept.get("converged", True) and bool(result.diagnostics.get("converged"))
        return result

    result = run_windowed_batch(flight, batch, options.batch_window, options.batch_window_overlap, initial, report,
                                options.rope_walk, options.marker_walk)
    result.diagnostics.update(kept)
    result.diagnostics["imu_gaps"] = flight.imu.gaps(options.max_imu_gap).tolist()
    result.runtime = time.perf_counter() - start
    report(1.0)
    return result


def _counts(graph: FlightGraph) -> dict:
    return {
        "keyframes": len(graph),
        "position_factors": sum(len(kf.positions) for kf in graph.keyframes),
        "conic_factors": sum(len(kf.conics) for kf in graph.keyframes),
        "keyframes_with_vision": sum(kf.has_vision for kf in graph.keyframes),
        "imu_gaps": len(graph.imu_gaps()),
        "edge_noise_px": graph.edge_noise_px,
        "measurement": graph.options.measurement.value,
        "robust": graph.options.robust.value,
    }


def _all_keys(graph: FlightGraph) -> list[int]:
    return [key for k in range(len(graph)) for key in graph.keys.of_keyframe(k)]


def _run_batch(graph: FlightGraph, initial: Trajectory | None, report: Progress) -> SmootherResult:
    options = graph.options
    values0 = initial_values(graph, initial)
    diagnostics_pre = {}
    if options.measurement is VisionFactor.CONIC and any(kf.has_vision for kf in graph.keyframes):
        # The conic factor's Sampson residuals converge slowly from a rough start (measured on flight2:
        # 30 iterations not enough); the position-fix graph of the same keyframes converges in about
        # eight and puts the conic problem next to its minimum.
        from dataclasses import replace

        position_graph = FlightGraph(graph.flight, build_keyframes(graph.flight, replace(options, measurement=VisionFactor.POSITION)), replace(options, measurement=VisionFactor.POSITION))
        values0, pre = solve_batch(position_graph, values0, position_graph.options)
        diagnostics_pre = {"position_warm_start_iterations": pre.iterations}
    report(0.2)
    problem = None
    if BatchSolver(options.solver) is BatchSolver.SPARSE_LM:
        from fgloc.estimation.smoothing.sparse_lm import SparseProblem

        problem = SparseProblem(graph, values0)  # built once: the marginals reuse its final linearization
    values, batch_report = solve_batch(graph, values0, options, problem)
    report(0.8)
    covariances = None
    diagnostics = {"iterations": batch_report.iterations, "initial_error": batch_report.initial_error,
                   "final_error": batch_report.final_error, "converged": batch_report.converged,
                   "solver": batch_report.solver, "optimize_seconds": batch_report.seconds, **diagnostics_pre}
    diagnostics["normalized_residuals"] = residual_statistics(graph, values, problem)
    if problem is not None and not options.marginals:
        problem.release()
    if options.marginals:
        marginal_start = time.perf_counter()
        try:
            covariances = flight_marginals(graph, values, problem)
        except (RuntimeError, np.linalg.LinAlgError) as error:  # singular information matrix
            diagnostics["marginals_error"] = first_line(error)
        diagnostics["marginals_seconds"] = time.perf_counter() - marginal_start
    trajectory = values_to_trajectory(
        np.array([kf.t for kf in graph.keyframes]), list(range(len(graph))), values, graph.keys, covariances,
    )
    return SmootherResult(trajectory, 0.0, diagnostics)


RESIDUAL_QUANTILE = 0.95  # the chi-square quantile whose exceedance share residual_statistics reports


def residual_statistics(graph: FlightGraph, values: gtsam.Values, problem=None) -> dict[str, dict]:
    """Per measurement kind with a vectorized form, the whitened residuals at the solution: count,
    dimension, mean ``|r|^2 / dim`` and the share above the chi-square 95 % quantile. Without a
    truth, they say whether the measurements' stated sigmas fit what the solution left over (much
    above 1: sigmas too small; post-fit residuals sit somewhat below 1 as the solution absorbs part
    of the noise)."""
    from scipy.stats import chi2

    from fgloc.estimation.measurements.registry import smoother_measurements
    from fgloc.estimation.smoothing.vectorized import gather

    state = gather(graph, values) if problem is None else problem.state(values)
    out: dict[str, dict] = {}
    for measurement in smoother_measurements(graph.options.measurement.kind):
        if measurement.vectorized is None:
            continue
        residuals = [b.residual for b in measurement.vectorized(graph).blocks(state, with_jacobians=False) if len(b.residual)]
        if not residuals:
            continue
        dim = residuals[0].shape[1]
        squared = np.concatenate([np.sum(r**2, axis=1) for r in residuals if r.shape[1] == dim])
        out[measurement.kind.value] = {"count": int(len(squared)), "dof": int(dim), "mean": float(np.mean(squared) / dim),
                                       "above_95": float(np.mean(squared > chi2.ppf(RESIDUAL_QUANTILE, dim)))}
    return out


def flight_marginals(graph: FlightGraph, values: gtsam.Values, problem=None) -> dict[int, np.ndarray]:
    """Marginal covariances of every variable at ``values``: the banded Cholesky and its selected
    inversion (fgloc.estimation.smoothing.sparse_lm.banded_marginals). The information matrix's condition
    number reaches 1e13-1e14 (bias random walks over 33 ms next to metre-level states), where gtsam's
    multifrontal Cholesky and QR report indeterminate systems; LAPACK's banded Cholesky does not
    (checked against a dense inverse to 1e-7 relative). gtsam's Bayes tree is the fallback.
    ``problem``: the sparse solver's problem, whose final linearization at ``values`` is reused."""
    from fgloc.estimation.smoothing.sparse_lm import banded_marginals

    try:
        return banded_marginals(graph, values, problem)
    except np.linalg.LinAlgError:
        return marginal_covariances(graph.full_graph(values), values, graph.ordering(), _all_keys(graph))


def cramer_rao_bound(flight: Flight, options: SmootherOptions = SmootherOptions()) -> Trajectory:
    """The Cramer-Rao bound of the smoothing problem as modelled: the batch graph (robust kernels off)
    linearized at the truth; its marginal covariances are the inverse Fisher information of the
    modelled measurements and priors. Returns the truth at the keyframes with ``std`` columns = the
    bound's one-sigma per time and axis (the UAV's position error is a state of the graph, so
    east/north/up include it). Needs ``flight.truth``; the UAV's position error at the truth is
    taken as zero (it is not in truth.csv) and the bound does not depend on it."""
    if flight.truth is None:
        raise EstimationError("the Cramer-Rao bound needs the flight's truth (truth.csv)")
    from dataclasses import replace

    from factors.common import RobustKernel

    window = options.batch_window
    if window is not None and flight.end - flight.start > window:
        # As the batch: window by window, each window's bound kept up to mid-overlap (a window
        # lacks the information beyond its ends, which mid-overlap is negligible: see windows.py).
        from fgloc.estimation.smoothing.windows import run_windowed_batch

        whole = replace(options, batch_window=None)
        return run_windowed_batch(flight, lambda part, *_: SmootherResult(cramer_rao_bound(part, whole), 0.0),
                                  window, options.batch_window_overlap).trajectory
    options = replace(options, robust=RobustKernel.NONE)
    graph = build_graph(flight, options)
    values = truth_values(graph, flight.truth)
    try:
        covariances = flight_marginals(graph, values)
    except (RuntimeError, np.linalg.LinAlgError) as error:
        raise EstimationError(f"the graph linearized at the truth is singular: {first_line(error)}") from error
    return values_to_trajectory(
        np.array([kf.t for kf in graph.keyframes]), list(range(len(graph))), values, graph.keys, covariances,
    )


def cramer_rao_information(flight: Flight, options: SmootherOptions = SmootherOptions(), at: Trajectory | None = None):
    """The bound of :func:`cramer_rao_bound` with what a plan needs beside it
    (:class:`fgloc.estimation.smoothing.observability.Information`: the parameters' joint covariance
    and priors), and the graph and values it was linearized at (for sliding windows). Linearized at
    ``at`` (an estimate of a flown flight) when given, else at the flight's truth."""
    from dataclasses import replace

    from factors.common import RobustKernel
    from fgloc.estimation.smoothing.observability import information_at

    reference = flight.truth if at is None else at
    if reference is None:
        raise EstimationError("the information needs a trajectory to linearize at: the flight's truth or an estimate")
    graph = build_graph(flight, replace(options, robust=RobustKernel.NONE))
    values = truth_values(graph, reference) if at is None else trajectory_initial_values(graph, at)
    return information_at(graph, values), graph, values
