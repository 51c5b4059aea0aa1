"""fgloc.estimation.ukf: the paper's UKF on Lie groups for the slung-load bird, and a vector-space baseline.

* :mod:`fgloc.estimation.ukf.core` — generic UKF on ``SO(3)^a x R^b`` (paper Algorithm 1).
* :mod:`fgloc.estimation.ukf.slung_load` — state layout, IMU process model, measurement models.
* :mod:`fgloc.estimation.ukf.filter` — :func:`run_filter` over a :class:`fgloc.base.flight.Flight`.
* :mod:`fgloc.estimation.ukf.vector_baseline` — the same filter with an additive quaternion in filterpy.
"""

from fgloc.estimation.ukf.filter import FilterMethod, FilterOptions, FilterResult, run_filter

__all__ = ["FilterMethod", "FilterOptions", "FilterResult", "run_filter"]
