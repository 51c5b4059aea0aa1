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


def _median(ordered: np.ndarray) -> np.ndarray:
    """np.median of values already sorted along axis 0, the same numbers: the middle one, or the
    mean of the middle two. np.median's own partition and checks cost about a third of the UKF's
    time on a 30-minute flight (four calls per fix on windows of a dozen values)."""
    n = len(ordered)
    return ordered[n // 2] if n % 2 else (ordered[n // 2 - 1] + ordered[n // 2]) / 2


def _expected(tr: np.ndarray, rr: np.ndarray, t: float, window: float) -> np.ndarray | None:
    lo, mid_lo = np.searchsorted(tr, [t - window, t], side="left")
    mid_hi, hi = np.searchsorted(tr, [t, t + window], side="right")
    n_before, n_after = mid_lo - lo, hi - mid_hi
    if n_before >= MIN_SIDE and n_after >= MIN_SIDE:
        first, second = slice(lo, mid_lo), slice(mid_hi, hi)
    elif n_after >= 2 * MIN_SIDE:  # the start of a track: extrapolate back
        first, second = slice(mid_hi, mid_hi + n_after // 2), slice(mid_hi + n_after // 2, hi)
    elif n_before >= 2 * MIN_SIDE:  # its end: extrapolate forward
        first, second = slice(lo, lo + n_before // 2), slice(lo + n_before // 2, mid_lo)
    else:
        return None
    t0, t1 = _median(tr[first]), _median(tr[second])  # tr is sorted
    r0, r1 = _median(np.sort(rr[first], axis=0)), _median(np.sort(rr[second], axis=0))
    return r0 + (r1 - r0) * (t - t0) / (t1 - t0) if t1 > t0 else 0.5 * (r0 + r1)


def track_expectation(t: np.ndarray, marker: np.ndarray, r: np.ndarray, reference: np.ndarray, window: float) -> Track:
    """For every fix (times ``t`` (N,) s, marker ids, positions ``r`` (N, 3) m relative to the UAV),
    the position its marker's ``reference`` fixes (a boolean mask; the fix itself excluded) within
    ``window`` s imply: linear between the medians before and after, or extrapolated from one side
    at the ends; where too few are near, the window is widened (:data:`WIDENINGS`)."""
    expected = np.full((len(t), 3), np.nan)
    used = np.full(len(t), np.nan)
    for m in np.unique(marker):
        ref = np.flatnonzero((marker == m) & reference)
        ref = ref[np.argsort(t[ref], kind="stable")]
        tr, rr = t[ref], r[ref]
        for i in np.flatnonzero(marker == m):
            for widening in WIDENINGS:
                guess = _expected(tr, rr, t[i], widening * window)
                if guess is not None:
                    expected[i], used[i] = guess, widening * window
                    break
    return Track(expected, ~np.isnan(used), used)


def tolerance(sigma: np.ndarray, window: np.ndarray | float, acceleration: float, sigmas: float) -> np.ndarray:
    """How far (m) a good fix of one-sigma size ``sigma`` may lie from its track: the pendulum's
    curvature over the window (``acceleration`` m/s^2) plus ``sigmas`` of its own noise."""
    return 0.5 * acceleration * np.asarray(window) ** 2 + sigmas * np.asarray(sigma)
