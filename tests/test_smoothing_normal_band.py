"""The banded normal equations of the batch solver, accumulated over row chunks of the Jacobian,
against ``A^T A`` formed whole (what the solver did before it had to fit a 30-minute flight)."""

import numpy as np
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.estimation.smoothing import sparse_lm


def _banded_jacobian(rng: np.random.Generator, rows: int, cols: int, width: int) -> sp.csr_matrix:
    """Rows that each touch a random run of at most ``width`` neighbouring columns, as factors do."""
    I, J, V = [], [], []
    for r in range(rows):
        start = int(rng.integers(0, cols))
        span = np.arange(start, min(start + int(rng.integers(1, width + 1)), cols))
        I += [r] * len(span); J += span.tolist(); V += rng.standard_normal(len(span)).tolist()
    return sp.csr_matrix((V, (I, J)), shape=(rows, cols))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 400), st.integers(1, 60), st.integers(1, 12), st.integers(1, 50))
def test_normal_band_equals_the_band_of_the_whole_product(seed, rows, cols, width, chunk):
    rng = np.random.default_rng(seed)
    A = _banded_jacobian(rng, rows, cols, width)
    old = sparse_lm._NORMAL_CHUNK_ROWS
    sparse_lm._NORMAL_CHUNK_ROWS = chunk  # several chunks, and rows of one variable split across them
    try:
        ab, u = sparse_lm._normal_band(A)
    finally:
        sparse_lm._NORMAL_CHUNK_ROWS = old
    H = (A.T @ A).toarray()
    upper = np.triu(H)
    i, j = np.nonzero(upper)
    assert u >= (int((j - i).max()) if len(i) else 0)  # the band holds every coupling
    assert u < width  # and no more than a row's span
    expected = np.zeros_like(ab)
    expected[u + i - j, j] = upper[i, j]
    np.testing.assert_allclose(ab, expected, rtol=1e-12, atol=1e-12)
