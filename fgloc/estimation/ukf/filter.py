"""Running a filter over a flight: the one entry point, :func:`run_filter`.

:func:`run_filter` turns a :class:`fgloc.base.flight.Flight` with conics into a
:class:`fgloc.base.flight.Trajectory` estimate (with ``std_<column>``). The filter propagates with the
full-rate IMU (sigma points moved through the preintegrated increments between epochs) and applies
measurements in time order at their epochs:

* one epoch per camera frame: the frame's fiducial fixes (:func:`fgloc.estimation.measurements.fiducial_fixes`)
  and the virtual rope length are one stacked update. Each fix is predicted at its own
  rolling-shutter exposure time ``t + delta`` (|delta| <= readout / 2) by carrying the state from the
  epoch with the IMU in force (exact for the zero-order-hold IMU). Stacking matters because the
  fixes and the rope share the UAV master-pose error (below); per-block chi-square gating keeps one
  bad fix from rejecting the frame. ``exact_fix_times`` instead propagates to every fix's own time
  and updates fix by fix (each stacked with a rope measurement, thinned by ``rope_interval``);
* the AHRS rotation once per ``ahrs_interval`` seconds: the AHRS errors are slow drifts,
  so neighbouring samples are not independent and feeding all of them as white noise
  would make the filter trust the AHRS far more than it deserves;
* propagation-only epochs so that no interval exceeds ``max_interval``; output samples at the first
  epoch after each tick of the ``output_rate`` clock (posterior, after that epoch's updates);
* inside vision outages, the rope alone every ``rope_outage_interval``; across IMU gaps, zero rate
  and the gap process noise (:mod:`.slung_load`).

The noise model (the UAV master-pose error shared by a frame's fixes and the rope, the camera
time-sync error, the white equivalent of the IMU biases the paper's state does not carry, the AHRS
inflation for correlated samples) is described where it lives, :mod:`.noise`.

Where each part lives: knobs and result (:mod:`.options`), schedule (:mod:`.schedule`), noise
(:mod:`.noise`), the first state (:mod:`.initialization`), the updates of the schedule's steps
(:mod:`.updates`), gating and tallies (:mod:`.gating`), the run loop shared by the filters
(:mod:`.loop`), its two drivers (:mod:`.manifold`, :mod:`.vector_baseline`), output (:mod:`.output`).
"""

from __future__ import annotations

from typing import Callable

from fgloc.base.flight import Flight
from fgloc.base.memory import release_memory
from fgloc.estimation.measurements import conic_observations
from fgloc.estimation.measurements.heading import align_flight_heading
from fgloc.estimation.ukf.manifold import run_manifold_filter
from fgloc.estimation.ukf.options import FilterMethod, FilterOptions, FilterResult
from fgloc.estimation.ukf.schedule import filter_fixes


def run_filter(flight: Flight, method: FilterMethod = FilterMethod.UKF, options: FilterOptions = FilterOptions(),
               progress: Callable[[float], None] | None = None, keep_fixes: bool = False) -> FilterResult:
    """Filter a flight's conics, IMU, AHRS and master solution into the bird's trajectory.

    ``method``: :attr:`FilterMethod.UKF` (paper's UKF on Lie groups, the paper's state),
    :attr:`FilterMethod.UKF_BIAS` (the same with IMU bias states) or :attr:`FilterMethod.UKF_VECTOR`
    (additive-quaternion baseline in filterpy). ``progress`` is called with the fraction done.
    ``keep_fixes``: the result keeps the fiducial fixes the run was fed (``FilterResult.fixes``), so
    that the estimate can be judged against them (:func:`fgloc.estimation.measurements.explained.vision_consistency`)
    without making them again.
    Raises :class:`fgloc.base.errors.EstimationError` when the flight has no usable conics."""
    method = FilterMethod(method)
    # The fix front end's per-conic geometry, once for the run: the heading alignment and the fixes
    # share it. It is dropped once the fixes are made (~170 MB at 30 minutes, held through the run).
    observations = conic_observations(flight, options.measurements) if flight.conics is not None else None
    flight, alignment = align_flight_heading(flight, options.measurements, observations)
    fixes = filter_fixes(flight, options, observations)
    del observations
    release_memory()  # the front end's freed temporaries: ~230 MB resident through the run at 30 minutes
    if method in (FilterMethod.UKF, FilterMethod.UKF_BIAS):
        result = run_manifold_filter(flight, options, progress, imu_bias=method is FilterMethod.UKF_BIAS, fixes=fixes)
    else:
        # filterpy (and the scipy.stats it imports, 0.34 s of CPU) only for the baseline.
        from fgloc.estimation.ukf.vector_baseline import run_vector_filter

        result = run_vector_filter(flight, options, progress, fixes=fixes)
    result.heading_alignment = alignment
    if not keep_fixes:
        result.fixes = None
    return result
