"""The truth-free check of the fixes' stated covariance: the two markers' innovations differenced.

A fix's own normalized innovation cannot show its covariance: the innovation covariance of a fix
is ``H P H' + R`` with ``R`` the fix's covariance plus the UAV master-pose term (~1.5 cm, the same
for every fix of a frame) and the time-sync term; the master term dominates the lateral axes,
while the master error in the data is slow and partly followed by the state. The fix NIS then
reads far below its chi-square median whatever the fix covariance is (measured: CHANGELOG, ninth
session, issue 13 second round). The difference of two markers' innovations in one frame cancels
the master position term exactly (both fixes are in the same camera frame) and most of the
attitude term; its covariance ``D S D'`` is what the fixes (and the bird's attitude, which the
state knows well) contribute, so its NIS moves with the stated fix covariance. It does not see
an error both markers' fixes share.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# The record kind of the check in a filter's update records (beside the measurement kinds).
FIX_DIFFERENCE = "fix_difference"


def fix_difference_nis(innovation: np.ndarray, covariance: np.ndarray, first: np.ndarray, second: np.ndarray) -> float:
    """NIS of ``innovation[first] - innovation[second]`` under the innovation ``covariance``: the
    chi-square(len(first)) statistic of two fix blocks' difference (inf when its covariance is
    singular). The blocks are contiguous index ranges (a frame's fix blocks)."""
    return float(_difference_nis_kernel(np.ascontiguousarray(innovation, dtype=float), np.ascontiguousarray(covariance, dtype=float),
                                        int(first[0]), int(second[0]), len(first)))


@njit(cache=True)
def _difference_nis_kernel(innovation, covariance, a, b, m):
    """Compiled: once per frame, the numpy version (fancy indexing, Cholesky, solve) cost ~15 % of
    a UKF run."""
    S = np.empty((m, m))
    d = np.empty(m)
    for r in range(m):
        d[r] = innovation[a + r] - innovation[b + r]
        for c in range(m):
            S[r, c] = 0.5 * (covariance[a + r, a + c] + covariance[a + c, a + r] + covariance[b + r, b + c] + covariance[b + c, b + r]
                             - covariance[a + r, b + c] - covariance[b + c, a + r] - covariance[b + r, a + c] - covariance[a + c, b + r])
    # Cholesky with forward substitution: nis = |L^-1 d|^2.
    L = np.zeros((m, m))
    w = np.empty(m)
    for j in range(m):
        v = S[j, j]
        for k in range(j):
            v -= L[j, k] * L[j, k]
        if not v > 0.0:
            return np.inf
        L[j, j] = np.sqrt(v)
        for i in range(j + 1, m):
            u = S[i, j]
            for k in range(j):
                u -= L[i, k] * L[j, k]
            L[i, j] = u / L[j, j]
    nis = 0.0
    for i in range(m):
        u = d[i]
        for k in range(i):
            u -= L[i, k] * w[k]
        w[i] = u / L[i, i]
        nis += w[i] * w[i]
    return nis
