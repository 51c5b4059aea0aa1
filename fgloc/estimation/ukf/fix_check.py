"""The truth-free check of the fixes' stated covariance: the two markers' innovations differenced.

A fix's own normalized innovation cannot show its covariance: the innovation covariance of a fix
is ``H P H' + R`` with ``R`` the fix's covariance plus the UAV master-pose term (~1.5 cm, the same
for every fix of a frame) and the time-sync term, and on the simulated flights the master term
is about 30x the fix's own variance, while the master error in the data is slow and
partly followed by the state. The fix NIS then reads ~0.1-0.2 of its chi-square median whatever
the fix covariance is (scaling it by 0.25 or 4 moves it 0.17 -> 0.29 / 0.09: CHANGELOG, ninth
session). The difference of two markers' innovations in one frame cancels the master position
term exactly (both fixes are in the same camera frame) and most of the attitude term; its
covariance ``D S D'`` is what the fixes (and the bird's attitude, which the state knows well)
contribute, so its NIS moves with the stated fix covariance.
"""

from __future__ import annotations

import numpy as np

# The record kind of the check in a filter's update records (beside the measurement kinds).
FIX_DIFFERENCE = "fix_difference"


def fix_difference_nis(innovation: np.ndarray, covariance: np.ndarray, first: np.ndarray, second: np.ndarray) -> float:
    """NIS of ``innovation[first] - innovation[second]`` under the innovation ``covariance``: the
    chi-square(len(first)) statistic of two fix blocks' difference (inf when its covariance is
    singular)."""
    d = innovation[first] - innovation[second]
    S = (covariance[np.ix_(first, first)] + covariance[np.ix_(second, second)]
         - covariance[np.ix_(first, second)] - covariance[np.ix_(second, first)])
    try:
        L = np.linalg.cholesky(0.5 * (S + S.T))
    except np.linalg.LinAlgError:
        return float("inf")
    w = np.linalg.solve(L, d)
    return float(w @ w)
