"""The track screen's median of sorted windows gives np.median's numbers exactly (it replaced
np.median in the fixes' hot loop)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from fgloc.estimation.measurements.temporal import _median

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=False)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 40), st.just(3)), elements=finite))
def test_median_of_sorted_windows_is_numpys(values):
    assert np.array_equal(_median(np.sort(values, axis=0)), np.median(values, axis=0))
    column = np.sort(values[:, 0])
    assert _median(column) == np.median(column)
