"""fgloc.estimation.ukf: the paper's UKF on Lie groups for the slung-load bird, and a vector-space baseline.

* :mod:`fgloc.estimation.ukf.core` — generic UKF on ``SO(3)^a x R^b`` (paper Algorithm 1, unscented covariance).
* :mod:`fgloc.estimation.ukf.slung_load` — state layout, IMU process model, measurement models.
* :mod:`fgloc.estimation.ukf.filter` — :func:`run_filter` over a :class:`fgloc.base.flight.Flight`.
* :mod:`fgloc.estimation.ukf.options` — :class:`FilterMethod`, :class:`FilterOptions`, :class:`FilterResult`.
* :mod:`fgloc.estimation.ukf.schedule` — epochs and their steps (:class:`~fgloc.estimation.ukf.schedule.Step`).
* :mod:`fgloc.estimation.ukf.noise`, :mod:`fgloc.estimation.ukf.initialization` — noise models, first state.
* :mod:`fgloc.estimation.ukf.updates` — the measurement update of each step (from the measurement kinds).
* :mod:`fgloc.estimation.ukf.gating` — chi-square gates and tallies.
* :mod:`fgloc.estimation.ukf.loop` — the one run loop and the driver interface of a filter.
* :mod:`fgloc.estimation.ukf.manifold` — the paper's filter as a driver.
* :mod:`fgloc.estimation.ukf.vector_baseline` — the same filter with an additive quaternion in filterpy.
* :mod:`fgloc.estimation.ukf.output` — output samples to a trajectory.
* :mod:`fgloc.estimation.ukf.inertial_navigation` — UKF-M's inertial-navigation example as a model of the
  generic filter (the check against the peer, ``benchmarks/peer_ukfm.py``).
"""

from fgloc.estimation.ukf.filter import run_filter
from fgloc.estimation.ukf.options import FilterMethod, FilterOptions, FilterResult

__all__ = ["FilterMethod", "FilterOptions", "FilterResult", "run_filter"]
