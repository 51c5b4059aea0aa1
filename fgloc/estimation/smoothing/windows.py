"""The batch smoother on a long flight: overlapping windows, each a whole batch, joined mid-overlap.

A whole-flight batch holds every keyframe's gtsam factors, the whitened Jacobian and the normal
band at once: about 120 MB per minute of flight at 30 keyframes/s (the band alone, 38 x 29 values
per keyframe, is 0.5 GB at 30 minutes, twice that with its damped copy). Split into windows of
``batch_window`` s that overlap by ``batch_window_overlap`` s, its memory is one window's, whatever
the flight's length. Each window is the batch of :func:`fgloc.estimation.smoothing.api.run_smoother`
on :meth:`Flight.between` of its span; the estimate takes each window's keyframes up to the middle
of its overlap with the next. Far from a window's ends a keyframe's estimate depends on the data
around it only (IMU random walks, the UAV's Gauss-Markov position error and the parameter walks
decorrelate within tens of seconds), so mid-overlap the two windows agree; the junctions record how
well (position difference against the estimated sigma), so a user sees whether they do.

A window without any conic (a long vision outage) bridges on the IMU, the rope and the UAV's
pose; what vision would have told it about the rigging it takes from its neighbours instead. The
windows with vision are smoothed first; each window without is then given, as its priors, the rope
length and marker centres its nearest neighbours estimated (each neighbour's estimate at its end
facing the window, widened by the parameter's random walk over the time in between, and the two
fused by their information), in place of flight.yaml's nominal values and sigmas. Without vision
the rope length moves the bird one to one, so the survey's own estimate of it, not a tape
measure's, is what such a window needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from fgloc.base.errors import EstimationError
from fgloc.base.flight import Flight, Trajectory
from fgloc.base.flight.types import Priors
from fgloc.estimation.smoothing.graph import StateAnchor
from fgloc.estimation.smoothing.options import SmootherResult

AXES = ("east", "north", "up")
ANCHOR_TOLERANCE = 0.5  # s: a neighbour's state is carried to a window's end only from a keyframe this close


@dataclass(frozen=True)
class WindowSpan:
    """One window: the data from ``start`` to ``end`` (s) are smoothed, keyframes in
    ``[keep_start, keep_end)`` go to the estimate."""

    start: float
    end: float
    keep_start: float
    keep_end: float


@dataclass(frozen=True)
class Junction:
    """Where window ``left`` hands over to the next: ``time`` (s, the first keyframe kept from the
    next window), the two windows' position difference there (m, per axis and 3D) and its largest
    ratio to the later window's one-sigma (nan without marginals), and the largest 3D difference
    over the middle half of the overlap (m)."""

    left: int
    time: float
    difference: tuple[float, float, float]
    difference_3d: float
    sigma_ratio: float
    max_overlap_difference: float


def window_spans(start: float, end: float, length: float, overlap: float) -> list[WindowSpan]:
    """Windows of equal length (at most ``length`` s) covering ``[start, end]``, consecutive ones
    overlapping by ``overlap`` s, each handing over to the next in the middle of their overlap."""
    if not (length > 0 and 0 <= overlap < length):
        raise EstimationError(f"batch windows need 0 <= overlap < length (got length {length} s, overlap {overlap} s)")
    total = end - start
    if total <= length:
        return [WindowSpan(start, end, -math.inf, math.inf)]
    count = math.ceil((total - overlap) / (length - overlap))
    advance = (total - overlap) / count
    starts = [start + i * advance for i in range(count)]
    ends = [min(s + overlap, end) for s in starts[1:]] + [end]
    keep = [-math.inf, *(s + 0.5 * overlap for s in starts[1:]), math.inf]  # mid-overlap with the next window
    return [WindowSpan(s, e, keep[i], keep[i + 1]) for i, (s, e) in enumerate(zip(starts, ends))]


def junction(left: Trajectory, right: Trajectory, at: float, span: tuple[float, float], index: int) -> Junction:
    """Compare two windows' estimates on the keyframes they share (:class:`Junction`)."""
    shared, il, ir = np.intersect1d(left.t, right.t, return_indices=True)
    if len(shared) == 0:
        raise EstimationError(f"batch windows {index} and {index + 1} share no keyframe: the overlap is too short")
    difference = right.position[ir] - left.position[il]
    row = min(int(np.searchsorted(shared, at)), len(shared) - 1)
    at_junction = difference[row]
    sigma = np.array([right.std[a][ir[row]] if a in right.std else np.nan for a in AXES])
    middle = (shared >= span[0]) & (shared <= span[1])
    spread = np.linalg.norm(difference[middle] if middle.any() else difference, axis=1)
    return Junction(index, float(shared[row]), tuple(float(v) for v in at_junction), float(np.linalg.norm(at_junction)),
                    float(np.max(np.abs(at_junction) / sigma)), float(spread.max()))


@dataclass(frozen=True)
class CarriedPrior:
    """Priors a window without vision takes from its neighbours: rope length (m) and marker centres
    (m, in L, by marker id) with their one-sigmas (the markers' the largest axis's)."""

    rope_length: float
    rope_sigma: float
    markers: dict[int, tuple[float, float, float]]
    marker_sigma: float


def _at_end(estimate: Trajectory, end: float, name: str) -> tuple[float, float]:
    """An estimate's column ``name`` and its sigma (nan without one) at its keyframe nearest ``end``."""
    row = int(np.argmin(np.abs(estimate.t - end)))
    sigma = estimate.std.get(name)
    return float(estimate.columns[name][row]), float(sigma[row]) if sigma is not None else math.nan


def _fuse(draws: list[tuple[float, float]], fallback_sigma: float) -> tuple[float, float]:
    """Information-weighted mean and sigma of ``(value, sigma)`` draws (a draw without a finite
    sigma counts with ``fallback_sigma``)."""
    sigmas = np.array([s if np.isfinite(s) and s > 0 else fallback_sigma for _, s in draws])
    weights = 1.0 / sigmas**2
    mean = float(np.sum(weights * np.array([v for v, _ in draws])) / np.sum(weights))
    return mean, float(1.0 / math.sqrt(np.sum(weights)))


def carried_prior(neighbours: list[tuple[Trajectory, float, float]], flight: Flight, rope_walk: float, marker_walk: float) -> CarriedPrior:
    """The :class:`CarriedPrior` from ``neighbours``: (estimate, the time of its end facing the
    window, the time in the window its value is carried to). Each neighbour's sigma is widened by
    the walk (unit/sqrt(s)) over the time between; flight.yaml's priors stand in for a missing sigma."""
    priors = flight.config.priors

    def draw(estimate: Trajectory, end: float, to: float, name: str, walk: float) -> tuple[float, float]:
        value, sigma = _at_end(estimate, end, name)
        return value, math.sqrt(sigma**2 + walk**2 * abs(to - end)) if np.isfinite(sigma) else math.nan

    rope = _fuse([draw(e, end, to, "rope_length", rope_walk) for e, end, to in neighbours], priors.rope_length)
    markers, marker_sigma = {}, 0.0
    for marker in flight.config.markers:
        axes = [_fuse([draw(e, end, to, f"tf{marker.id}_{a}", marker_walk) for e, end, to in neighbours], priors.marker_position)
                for a in "xyz"]
        markers[marker.id] = tuple(v for v, _ in axes)
        marker_sigma = max(marker_sigma, *(s for _, s in axes))
    return CarriedPrior(rope[0], rope[1], markers, marker_sigma)


def state_anchor(estimate: Trajectory, at: float) -> StateAnchor | None:
    """A neighbour's position and velocity (with their sigmas) at its keyframe nearest ``at``, as a
    :class:`StateAnchor`; None without sigmas (marginals off or failed)."""
    names = ("east", "north", "up", "ve", "vn", "vu")
    if estimate.velocity is None or any(n not in estimate.std for n in names):
        return None
    row = int(np.argmin(np.abs(estimate.t - at)))
    sigma = [float(estimate.std[n][row]) for n in names]
    if not all(np.isfinite(sigma)) or abs(estimate.t[row] - at) > ANCHOR_TOLERANCE:
        return None  # no sigma, or the neighbour does not reach the window's end (not adjacent)
    return StateAnchor(float(estimate.t[row]), tuple(map(float, estimate.position[row])), tuple(sigma[:3]),
                       tuple(map(float, estimate.velocity[row])), tuple(sigma[3:]), tuple(map(float, estimate.quaternion[row])))


def with_prior(part: Flight, prior: CarriedPrior) -> Flight:
    """``part`` with the carried rope length and marker centres as its nominal values and their
    sigmas as its priors (the smoother's priors are flight.yaml's unless the options override them)."""
    config = part.config
    markers = tuple(replace(m, t_LF=np.array(prior.markers[m.id], dtype=float)) for m in config.markers)
    priors = Priors(rope_length=prior.rope_sigma, lever_arm=config.priors.lever_arm, marker_position=prior.marker_sigma)
    return replace(part, config=replace(config, rope=replace(config.rope, length=prior.rope_length), markers=markers, priors=priors))


def run_windowed_batch(
    flight: Flight,
    batch: Callable[..., SmootherResult],
    length: float,
    overlap: float,
    initial: Trajectory | None = None,
    progress: Callable[[float], None] = lambda fraction: None,
    rope_walk: float = 1e-3,
    marker_walk: float = 1e-4,
) -> SmootherResult:
    """Smooth ``flight`` window by window with ``batch(part, initial_part, progress[, anchors])``
    (the whole-flight batch; ``anchors``, for a window without vision, the :class:`StateAnchor`
    priors of its neighbours' states at its ends) and join the windows (module docstring: windows without vision last, with
    priors carried from their neighbours; ``rope_walk``/``marker_walk``: the smoother's random-walk
    densities, unit/sqrt(s)). ``diagnostics`` holds each window's own under ``windows`` (with
    ``vision`` and, for a bridged window, its ``carried_prior``) and the :class:`Junction` records
    under ``junctions``."""
    spans = window_spans(flight.start, flight.end, length, overlap)
    conic_t = np.array([]) if flight.conics is None else np.asarray(flight.conics.t)
    vision = [bool(np.any((conic_t >= span.start) & (conic_t <= span.end))) for span in spans]
    estimates: list[Trajectory | None] = [None] * len(spans)
    windows: list[dict | None] = [None] * len(spans)
    done = 0
    # Windows with vision first (in time order), then those without, so each of these has both
    # neighbours' estimates when there are any.
    for i in [i for i in range(len(spans)) if vision[i]] + [i for i in range(len(spans)) if not vision[i]]:
        span = spans[i]
        part = flight.between(span.start, span.end)
        prior = None
        if not vision[i]:
            left = next((j for j in range(i - 1, -1, -1) if estimates[j] is not None), None)
            right = next((j for j in range(i + 1, len(spans)) if estimates[j] is not None), None)
            neighbours = ([(estimates[left], spans[left].end, span.start)] if left is not None else []) + \
                         ([(estimates[right], spans[right].start, span.end)] if right is not None else [])
            anchors = []
            if neighbours:
                prior = carried_prior(neighbours, flight, rope_walk, marker_walk)
                part = with_prior(part, prior)
                # The bird's state where the window meets its neighbours: without vision its
                # swing is otherwise held by the IMU and the rope alone. (The neighbour's estimate
                # there used the overlap's IMU, AHRS and rope data, which this window uses again.)
                ends = ([(left, part.start)] if left is not None else []) + ([(right, part.end)] if right is not None else [])
                anchors = [a for a in (state_anchor(estimates[j], at) for j, at in ends) if a is not None]
        part_initial = None if initial is None else initial.select((initial.t >= span.start - 1.0) & (initial.t <= span.end + 1.0))
        progress_of = lambda f, n=done: progress((n + f) / len(spans))
        result = batch(part, part_initial, progress_of, tuple(anchors)) if not vision[i] else batch(part, part_initial, progress_of)
        done += 1
        estimates[i] = result.trajectory
        windows[i] = {"start": span.start, "end": span.end, "vision": vision[i],
                      **({"carried_prior": prior.__dict__} if prior is not None else {}),
                      **{k: v for k, v in result.diagnostics.items() if not isinstance(v, (dict, list))}}
        del result
    parts, junctions = [], []
    for i, span in enumerate(spans):
        estimate = estimates[i]
        if i > 0:
            half = 0.25 * (spans[i - 1].end - span.start)
            junctions.append(junction(estimates[i - 1], estimate, span.keep_start, (span.keep_start - half, span.keep_start + half), i - 1))
            estimates[i - 1] = None
        parts.append(estimate.select((estimate.t >= span.keep_start) & (estimate.t < span.keep_end)))
    diagnostics = {
        "windows": windows,
        "junctions": [j.__dict__ for j in junctions],
        "window_length": length,
        "window_overlap": overlap,
        "windows_without_vision": int(sum(not v for v in vision)),
        "keyframes": int(sum(len(p) for p in parts)),
    }
    return SmootherResult(Trajectory.concatenate(parts), 0.0, diagnostics)
