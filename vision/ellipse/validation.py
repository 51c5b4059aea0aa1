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
from vision.ellipse.refine import RefinedEllipse, perimeter, profile_points
from vision.ellipse.sampling import ImageData, bilinear_many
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


def _log_binomial_tail(k: int, n: int, p: float) -> float:
    """``log P(X >= k)`` for ``X ~ Binomial(n, p)``: ``scipy.stats.binom.logsf(k - 1, n, p)``, whose
    tail is the regularized incomplete beta ``I_p(k, n - k + 1)``, without its argument handling
    (most of its cost: the detector validates a dozen ellipses per patch)."""
    if k <= 0:
        return 0.0
    if k > n:
        return -np.inf
    with np.errstate(divide="ignore"):  # a tail below the smallest double: -inf, as binom.logsf
        return float(np.log(betainc(k, n - k + 1, p)))


def validate(refined: RefinedEllipse, shape: tuple[int, int], config: DetectorConfig, noise: float = 0.0, log10_tests: float | None = None) -> Validation:
    """Compute the indicators of a refined ellipse and decide. ``noise`` is the image noise (gray
    levels): the residual allowed is a floor (interpolation, rendering) plus a multiple of the edge
    localization noise ``noise / peak gradient`` (a round-ended stripe fitted by an ellipse leaves
    systematic residuals far above it). ``log10_tests``: number of ellipses that could have been
    tried (default: all ellipses of the patch, ``(w h)^(5/2)``; fewer for a guided search)."""
    k = len(refined.points)
    support = k / max(refined.samples, 1)
    # no more bins than profiles around the ellipse, or a small ellipse could never be covered
    n_bins = int(min(_COVERAGE_BINS, max(refined.profiles, 1)))
    bins = ((refined.inlier_angles % (2 * np.pi)) / (2 * np.pi) * n_bins).astype(int) % n_bins
    coverage = np.count_nonzero(np.bincount(bins, minlength=n_bins)) / n_bins  # distinct bins, without a sort
    geometric = (
        refined.samples >= config.min_inside_fraction * refined.profiles
        and support >= config.min_support
        and coverage >= config.min_coverage
        and refined.rms <= min(config.max_rms, config.rms_floor + config.rms_noise_factor * noise / max(refined.peak_gradient, 1e-6))
    )
    # Probability that a random gradient direction passes the polarity + alignment test.
    p = config.max_gradient_misalignment / np.pi
    if log10_tests is None:
        log10_tests = 2.5 * np.log10(max(shape[0] * shape[1], 1))
    log10_nfa = log10_tests + _log_binomial_tail(k, refined.samples, p) / np.log(10.0) if geometric else np.inf
    accepted = geometric and log10_nfa < 0.0
    return Validation(float(support), float(coverage), refined.rms, float(log10_nfa), bool(accepted))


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
    sign = np.repeat(np.array([1.0 if polarity is Polarity.DARK_INSIDE else -1.0 for _, _, polarity in seeds]), counts)[:, None]
    offsets = _QUICK_OFFSETS
    px = base[:, None, 0] + offsets[None, :] * normal[:, None, 0]
    py = base[:, None, 1] + offsets[None, :] * normal[:, None, 1]
    gx, gy = bilinear_many((data.gx, data.gy), px, py)
    along = sign * (gx * normal[:, None, 0] + gy * normal[:, None, 1])
    good = np.any((along >= np.cos(config.max_gradient_misalignment) * np.hypot(gx, gy)) & (along >= gradient_threshold), axis=1)
    supported = np.add.reduceat(good.astype(np.int64), np.concatenate([[0], np.cumsum(counts)[:-1]]))
    return [int(k) / n for k, n in zip(supported, counts)]
