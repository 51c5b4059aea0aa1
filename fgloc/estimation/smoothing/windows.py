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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from fgloc.base.errors import EstimationError
from fgloc.base.flight import Flight, Trajectory
from fgloc.estimation.smoothing.options import SmootherResult

AXES = ("east", "north", "up")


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


def run_windowed_batch(
    flight: Flight,
    batch: Callable[[Flight, Trajectory | None, Callable[[float], None]], SmootherResult],
    length: float,
    overlap: float,
    initial: Trajectory | None = None,
    progress: Callable[[float], None] = lambda fraction: None,
) -> SmootherResult:
    """Smooth ``flight`` window by window with ``batch(part, initial_part, progress)`` (the
    whole-flight batch) and join the windows (module docstring). ``diagnostics`` holds each window's
    own under ``windows`` and the :class:`Junction` records under ``junctions``."""
    spans = window_spans(flight.start, flight.end, length, overlap)
    parts, windows, junctions, previous = [], [], [], None
    for i, span in enumerate(spans):
        part_initial = None if initial is None else initial.select((initial.t >= span.start - 1.0) & (initial.t <= span.end + 1.0))
        result = batch(flight.between(span.start, span.end), part_initial,
                       lambda f, i=i: progress((i + f) / len(spans)))
        estimate = result.trajectory
        if previous is not None:
            half = 0.25 * (previous_span.end - span.start)
            junctions.append(junction(previous, estimate, span.keep_start, (span.keep_start - half, span.keep_start + half), i - 1))
        parts.append(estimate.select((estimate.t >= span.keep_start) & (estimate.t < span.keep_end)))
        windows.append({"start": span.start, "end": span.end, **{k: v for k, v in result.diagnostics.items() if not isinstance(v, (dict, list))}})
        previous, previous_span = estimate, span
        del result
    diagnostics = {
        "windows": windows,
        "junctions": [j.__dict__ for j in junctions],
        "window_length": length,
        "window_overlap": overlap,
        "keyframes": int(sum(len(p) for p in parts)),
    }
    return SmootherResult(Trajectory.concatenate(parts), 0.0, diagnostics)
