"""The correlation ratio of benchmarks/fix_error_correlation.py: 1 for independent fix errors, r
when the errors come in blocks of about r^2 fixes that share one error."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from fix_error_correlation import correlation  # noqa: E402


def test_white_errors_give_a_ratio_of_one():
    rng = np.random.default_rng(3)
    t = np.arange(6000) / 30.0
    sigma = np.full((len(t), 3), [0.5e-3, 0.7e-3, 6e-3])
    c = correlation(t, rng.standard_normal((len(t), 3)) * sigma, sigma, 1.0)
    assert c["correlation_ratio"] == pytest.approx([1.0, 1.0, 1.0], abs=0.15)
    assert c["mean_z"] == pytest.approx([0.0, 0.0, 0.0], abs=0.05)


def test_errors_shared_by_blocks_of_nine_fixes_give_three():
    rng = np.random.default_rng(4)
    t = np.arange(9 * 3000) / 30.0
    sigma = np.full((len(t), 3), 1e-3)
    blocks = np.repeat(rng.standard_normal((3000, 3)), 9, axis=0) * sigma  # each error held over 9 frames
    c = correlation(t, blocks, sigma, 1.0)
    assert c["correlation_ratio"] == pytest.approx([3.0, 3.0, 3.0], rel=0.15)
