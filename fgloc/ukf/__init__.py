"""fgloc.ukf: the paper's UKF on Lie groups for the slung-load bird, and a vector-space baseline.

* :mod:`fgloc.ukf.core` — generic UKF on ``SO(3)^a x R^b`` (paper Algorithm 1).
* :mod:`fgloc.ukf.slung_load` — state layout, IMU process model, measurement models.
* :mod:`fgloc.ukf.filter` — :func:`run_filter` over a :class:`fgloc.flight.Flight`.
* :mod:`fgloc.ukf.vector_baseline` — the same filter with an additive quaternion in filterpy.
"""

from fgloc.ukf.filter import FilterMethod, FilterOptions, FilterResult, run_filter

__all__ = ["FilterMethod", "FilterOptions", "FilterResult", "run_filter"]
