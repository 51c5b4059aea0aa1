"""Validation of refined ellipses by geometric indicators, and their score.

Indicators: edge support (fraction of the normal profiles around the ellipse that hold a subpixel
edge of the right polarity, aligned with the normal, with real contrast and on the fit), angular
coverage of that support, the fit's RMS residual, and an a-contrario number of false alarms (the
binomial tail of the support under the hypothesis of random gradient directions, times the number of
ellipses a patch can hold, after ELSDc): an ellipse must be unlikely to arise by chance. The score is
the edge support.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import betainc

from fgloc.base.geometry.conics import EllipseParameters
from vision.ellipse.kernels import quick_support_counts
from vision.ellipse.refine import RefinedEllipse, perimeter, profile_points
from vision.ellipse.sampling import ImageData
from vision.ellipse.types import DetectorConfig, Polarity

_COVERAGE_BINS = 72
_QUICK_OFFSETS = np.array([-1.0, 0.0, 1.0])  # px along the normal searched by quick_support


@dataclass(frozen=True)
class Validation:
    """Indicators of one refined ellipse and whether it passes."""

    support: float
    coverage: float
    rms: float
    log10_nfa: float
    accepted: bool


def _log_binomial_tails(k: np.ndarray, n: np.ndarray, p: float) -> np.ndarray:
    """``log P(X >= k)`` for ``X ~ Binomial(n, p)`` elementwise: ``scipy.stats.binom.logsf(k - 1, n,
    p)``, whose tail is the regularized incomplete beta ``I_p(k, n - k + 1)``, without its argument
    handling (most of its cost)."""
    k, n = np.asarray(k), np.asarray(n)
    middle = (k > 0) & (k <= n)
    with np.errstate(divide="ignore"):  # a tail below the smallest double: -inf, as binom.logsf
        tail = np.log(betainc(np.where(middle, k, 1), np.where(middle, n - k + 1, 1), p))
    return np.where(k <= 0, 0.0, np.where(k > n, -np.inf, tail))


def validate(refined: RefinedEllipse, shape: tuple[int, int], config: DetectorConfig, noise: float = 0.0, log10_tests: float | None = None) -> Validation:
    """Compute the indicators of a refined ellipse and decide. ``noise`` is the image noise (gray
    levels): the residual allowed is a floor (interpolation, rendering) plus a multiple of the edge
    localization noise ``noise / peak gradient`` (a round-ended stripe fitted by an ellipse leaves
    systematic residuals far above it). ``log10_tests``: number of ellipses that could have been
    tried (default: all ellipses of the patch, ``(w h)^(5/2)``; fewer for a guided search)."""
    return validate_all([refined], shape, config, noise, None if log10_tests is None else [log10_tests])[0]


def validate_all(
    refined: list[RefinedEllipse], shape: tuple[int, int], config: DetectorConfig, noise: float = 0.0, log10_tests: list[float] | None = None,
) -> list[Validation]:
    """:func:`validate` of several refined ellipses (``log10_tests``: one per ellipse, or None for
    the default), their indicators computed as arrays (the same values as one at a time)."""
    if not refined:
        return []
    k = np.array([len(r.points) for r in refined])
    samples = np.array([r.samples for r in refined])
    profiles = np.array([r.profiles for r in refined])
    rms = np.array([r.rms for r in refined], dtype=float)
    peak = np.array([r.peak_gradient for r in refined], dtype=float)
    support = k / np.maximum(samples, 1)
    # no more bins than profiles around the ellipse, or a small ellipse could never be covered
    n_bins = np.minimum(_COVERAGE_BINS, np.maximum(profiles, 1)).astype(np.int64)
    owner = np.repeat(np.arange(len(refined)), k)
    angles = np.concatenate([r.inlier_angles for r in refined]) if len(owner) else np.zeros(0)
    bins = ((angles % (2 * np.pi)) / (2 * np.pi) * n_bins[owner]).astype(int) % n_bins[owner]
    held = np.zeros((len(refined), _COVERAGE_BINS), bool)  # (ellipse, bin) pairs held: a table, not a sort
    held[owner, bins] = True
    coverage = np.count_nonzero(held, axis=1) / n_bins
    geometric = (
        (samples >= config.min_inside_fraction * profiles)
        & (support >= config.min_support)
        & (coverage >= config.min_coverage)
        & (rms <= np.minimum(config.max_rms, config.rms_floor + config.rms_noise_factor * noise / np.maximum(peak, 1e-6)))
    )
    # Probability that a random gradient direction passes the polarity + alignment test.
    p = config.max_gradient_misalignment / np.pi
    tests = np.full(len(refined), 2.5 * np.log10(max(shape[0] * shape[1], 1))) if log10_tests is None else np.asarray(log10_tests, dtype=float)
    log10_nfa = np.where(geometric, tests + _log_binomial_tails(k, samples, p) / np.log(10.0), np.inf)
    accepted = geometric & (log10_nfa < 0.0)
    return [
        Validation(float(support[i]), float(coverage[i]), refined[i].rms, float(log10_nfa[i]), bool(accepted[i])) for i in range(len(refined))
    ]


def quick_support(data: ImageData, conic: np.ndarray, ellipse: EllipseParameters, polarity: Polarity, config: DetectorConfig, gradient_threshold: float) -> float:
    """Fast validation of a candidate before refinement: the fraction of up to 96 points around the
    ellipse where, within one pixel along the normal, the gradient is strong, has the expected
    polarity and is aligned with the normal."""
    return _quick_supports(data, [(conic, ellipse, polarity)], config, gradient_threshold)[0]


def quick_supports(data: ImageData, candidates: list, config: DetectorConfig, gradient_threshold: float) -> list[float]:
    """:func:`quick_support` of several candidates (with ``conic``, ``ellipse`` and ``polarity``),
    their points sampled together."""
    return _quick_supports(data, [(c.conic, c.ellipse, c.polarity) for c in candidates], config, gradient_threshold)


def _quick_supports(
    data: ImageData, seeds: list[tuple[np.ndarray, EllipseParameters, Polarity]], config: DetectorConfig, gradient_threshold: float,
) -> list[float]:
    if not seeds:
        return []
    counts = [min(max(int(round(perimeter(ellipse))), 16), 96) for _, ellipse, _ in seeds]
    base, normal = profile_points(seeds, counts)
    signs = np.array([1.0 if polarity is Polarity.DARK_INSIDE else -1.0 for _, _, polarity in seeds])
    # (one compiled call for all candidates: numpy over ~100 000 samples of a whole image was a
    # few ms; the same counts, tests/test_vision_ellipse_kernels.py)
    supported = quick_support_counts(
        data.gx, data.gy, base, normal, signs, np.concatenate([[0], np.cumsum(counts)]), _QUICK_OFFSETS,
        float(np.cos(config.max_gradient_misalignment)), float(gradient_threshold),
    )
    return [int(k) / n for k, n in zip(supported.tolist(), counts)]
