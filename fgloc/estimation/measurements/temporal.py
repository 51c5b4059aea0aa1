"""Fixes that their own marker's track cannot explain: outliers found before any estimator sees them.

A conic fitted to something else in the image (a shadow, the other marker, a random blob) or a
marker identity swapped by the tracker gives a fix that is metres, or a marker baseline, away from
where the marker was a frame before and after. The estimators gate such fixes, but only once their
state is right: the UKF initializes from the first fix, a batch linearizes around vision, and an
outlier accepted there drags the rest. The bird hangs from the UAV, so its markers' positions
relative to the UAV (in G: ``r = R_GC (y - t_CB)``) move as a pendulum, smoothly: interpolated
between the medians of a fix's neighbours before and after it (within ``window`` s; at the ends
of a track, extrapolated from the nearer and farther halves of the side it has), the track may
miss a good fix by the pendulum's curvature over the window plus the fix's own noise, not more.

When a marker's two rings disagree, the same track tells which ring is right.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

MIN_SIDE = 2  # neighbours needed on each side to judge a fix


@dataclass(frozen=True)
class Track:
    """Where each fix's marker was expected, from its neighbours: ``expected`` (N, 3) m relative to
    the UAV, ``judged`` (N,) where there were enough neighbours to say, and the ``window`` (N,) s
    they came from (widened where the track is thin, e.g. after other rejects)."""

    expected: np.ndarray
    judged: np.ndarray
    window: np.ndarray


WIDENINGS = (1.0, 2.0, 4.0)  # windows tried, in units of the configured one


@njit(cache=True)
def _median(ordered: np.ndarray) -> float:
    """The median of values already sorted: the middle one, or the mean of the middle two (the same
    number np.median gives, without its partition and checks)."""
    n = len(ordered)
    return ordered[n // 2] if n % 2 else (ordered[n // 2 - 1] + ordered[n // 2]) / 2


@njit(cache=True)
def _expected_into(tr, rr, t, window, out) -> bool:
    """The track's position at ``t`` from the reference fixes (times ``tr`` sorted, positions
    ``rr``) within ``window``, written into ``out`` (3,); False when too few are near."""
    lo = np.searchsorted(tr, t - window, side="left")
    mid_lo = np.searchsorted(tr, t, side="left")
    mid_hi = np.searchsorted(tr, t, side="right")
    hi = np.searchsorted(tr, t + window, side="right")
    n_before, n_after = mid_lo - lo, hi - mid_hi
    if n_before >= MIN_SIDE and n_after >= MIN_SIDE:
        a0, a1, b0, b1 = lo, mid_lo, mid_hi, hi
    elif n_after >= 2 * MIN_SIDE:  # the start of a track: extrapolate back
        a0, a1, b0, b1 = mid_hi, mid_hi + n_after // 2, mid_hi + n_after // 2, hi
    elif n_before >= 2 * MIN_SIDE:  # its end: extrapolate forward
        a0, a1, b0, b1 = lo, lo + n_before // 2, lo + n_before // 2, mid_lo
    else:
        return False
    t0, t1 = _median(tr[a0:a1]), _median(tr[b0:b1])  # tr is sorted
    for k in range(3):
        r0 = _median(np.sort(rr[a0:a1, k]))
        r1 = _median(np.sort(rr[b0:b1, k]))
        out[k] = r0 + (r1 - r0) * (t - t0) / (t1 - t0) if t1 > t0 else 0.5 * (r0 + r1)
    return True


@njit(cache=True)
def _track_kernel(tr, rr, queries, windows, expected, used, rows):
    # One compiled pass over a marker's fixes (a Python loop of numpy calls per fix cost a quarter
    # of the fix front end): the first window of ``windows`` with enough neighbours.
    out = np.empty(3)
    for q in range(len(rows)):
        i = rows[q]
        for w in windows:
            if _expected_into(tr, rr, queries[q], w, out):
                expected[i] = out
                used[i] = w
                break


def track_expectation(t: np.ndarray, marker: np.ndarray, r: np.ndarray, reference: np.ndarray, window: float) -> Track:
    """For every fix (times ``t`` (N,) s, marker ids, positions ``r`` (N, 3) m relative to the UAV),
    the position its marker's ``reference`` fixes (a boolean mask; the fix itself excluded) within
    ``window`` s imply: linear between the medians before and after, or extrapolated from one side
    at the ends; where too few are near, the window is widened (:data:`WIDENINGS`)."""
    expected = np.full((len(t), 3), np.nan)
    used = np.full(len(t), np.nan)
    windows = np.array([widening * window for widening in WIDENINGS], dtype=float)
    t = np.asarray(t, dtype=float)
    r = np.asarray(r, dtype=float)
    for m in np.unique(marker):
        ref = np.flatnonzero((marker == m) & reference)
        ref = ref[np.argsort(t[ref], kind="stable")]
        rows = np.flatnonzero(marker == m)
        _track_kernel(np.ascontiguousarray(t[ref]), np.ascontiguousarray(r[ref]), np.ascontiguousarray(t[rows]), windows,
                      expected, used, rows)
    return Track(expected, ~np.isnan(used), used)


def tolerance(sigma: np.ndarray, window: np.ndarray | float, acceleration: float, sigmas: float) -> np.ndarray:
    """How far (m) a good fix of one-sigma size ``sigma`` may lie from its track: the pendulum's
    curvature over the window (``acceleration`` m/s^2) plus ``sigmas`` of its own noise."""
    return 0.5 * acceleration * np.asarray(window) ** 2 + sigmas * np.asarray(sigma)
