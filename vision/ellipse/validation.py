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
from scipy.stats import binom

from vision.ellipse.refine import RefinedEllipse
from vision.ellipse.types import DetectorConfig

_COVERAGE_BINS = 72


@dataclass(frozen=True)
class Validation:
    """Indicators of one refined ellipse and whether it passes."""

    support: float
    coverage: float
    rms: float
    log10_nfa: float
    accepted: bool


def validate(refined: RefinedEllipse, shape: tuple[int, int], config: DetectorConfig) -> Validation:
    """Compute the indicators of a refined ellipse and decide."""
    k = len(refined.points)
    support = k / max(refined.samples, 1)
    bins = ((refined.inlier_angles % (2 * np.pi)) / (2 * np.pi) * _COVERAGE_BINS).astype(int) % _COVERAGE_BINS
    coverage = len(np.unique(bins)) / _COVERAGE_BINS
    # Probability that a random gradient direction passes the polarity + alignment test.
    p = config.max_gradient_misalignment / np.pi
    log10_tests = 2.5 * np.log10(max(shape[0] * shape[1], 1))
    log10_nfa = log10_tests + float(binom.logsf(k - 1, refined.samples, p)) / np.log(10.0)
    accepted = (
        support >= config.min_support
        and coverage >= config.min_coverage
        and refined.rms <= config.max_rms
        and log10_nfa < 0.0
    )
    return Validation(float(support), float(coverage), refined.rms, float(log10_nfa), bool(accepted))
