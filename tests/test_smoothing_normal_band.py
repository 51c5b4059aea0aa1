"""The banded normal equations of the batch solver, summed row by row of the Jacobian into the band
(compiled), against ``A^T A`` formed whole (what the solver did before it had to fit a 30-minute
flight)."""

import numpy as np
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.estimation.smoothing import sparse_lm


def _banded_jacobian(rng: np.random.Generator, rows: int, cols: int, width: int) -> sp.csr_matrix:
    """Rows that each touch a random run of at most ``width`` neighbouring columns, as factors do,
    in a shuffled order within the row (the solver's CSR rows are not sorted)."""
    I, J, V = [], [], []
    for r in range(rows):
        start = int(rng.integers(0, cols))
        span = rng.permutation(np.arange(start, min(start + int(rng.integers(1, width + 1)), cols)))
        I += [r] * len(span); J += span.tolist(); V += rng.standard_normal(len(span)).tolist()
    return sp.csr_matrix((V, (I, J)), shape=(rows, cols))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 400), st.integers(1, 60), st.integers(1, 12))
def test_normal_band_equals_the_band_of_the_whole_product(seed, rows, cols, width):
    rng = np.random.default_rng(seed)
    A = _banded_jacobian(rng, rows, cols, width)
    ab, u = sparse_lm._normal_band(A)
    H = (A.T @ A).toarray()
    upper = np.triu(H)
    i, j = np.nonzero(upper)
    assert u >= (int((j - i).max()) if len(i) else 0)  # the band holds every coupling
    assert u < width  # and no more than a row's span
    expected = np.zeros_like(ab)
    expected[u + i - j, j] = upper[i, j]
    np.testing.assert_allclose(ab, expected, rtol=1e-12, atol=1e-12)


def test_normal_band_counts_a_column_repeated_in_a_row_as_its_sum():
    # Two entries of one column in a row (duplicate triplets a CSR matrix can keep unsummed):
    # H_jj = (x + y)^2, and the coupling to another column (x + y) z.
    A = sp.csr_matrix((np.array([2.0, 3.0, 5.0]), np.array([1, 1, 0]), np.array([0, 3])), shape=(1, 2))
    ab, u = sparse_lm._normal_band(A)
    assert u == 1
    np.testing.assert_allclose(ab, [[0.0, 25.0], [25.0, 25.0]])
