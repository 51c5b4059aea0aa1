"""The blocked Takahashi recursion (sparse_lm.selected_inverse) against a dense inverse, on random
banded SPD matrices of every shape the blocks meet (bandwidth 0, n below, at and above u, n not a
multiple of u)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st
from scipy.linalg import cholesky_banded

from fgloc.estimation.smoothing.sparse_lm import selected_inverse


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 90), u=st.integers(0, 40), seed=st.integers(0, 2**31 - 1))
def test_band_of_the_inverse(n, u, seed):
    u = min(u, n - 1)
    rng = np.random.default_rng(seed)
    offsets = np.subtract.outer(np.arange(n), np.arange(n))
    H = np.where(np.abs(offsets) <= u, rng.standard_normal((n, n)), 0.0)
    H = H + H.T
    H += np.eye(n) * (np.abs(H).sum(axis=1).max() + 1.0)  # diagonally dominant: SPD
    ab = np.zeros((u + 1, n))
    for d in range(u + 1):
        ab[u - d, d:] = np.diagonal(H, d)
    band = selected_inverse(cholesky_banded(ab, lower=False))
    S = np.linalg.inv(H)
    for d in range(u + 1):
        np.testing.assert_allclose(band[d, : n - d], np.diagonal(S, -d), rtol=1e-10, atol=1e-13)
        assert np.all(band[d, n - d :] == 0.0)
