"""fgloc's verdict on an estimate (the share of fixes it cannot explain) made span by span on a long
flight equals the whole-flight count but for fixes at the spans' ends."""

from __future__ import annotations

import numpy as np

from fgloc.estimation.measurements import CALIBRATED_FIXES, fiducial_fixes
from fgloc.estimation.measurements.explained import flight_vision_consistency, vision_consistency
from fgloc.sim import simulate


def test_spans_count_as_the_whole_flight():
    flight = simulate("flight2", duration=24.0, seed=12).flight
    truth = flight.truth
    whole = vision_consistency(flight, truth, fiducial_fixes(flight, CALIBRATED_FIXES))
    spans = flight_vision_consistency(flight, truth, CALIBRATED_FIXES, span=8.0)
    assert whole.fixes > 500
    # The front end's track screen and sign resolution see one side of a span's end only.
    assert abs(spans.fixes - whole.fixes) <= 0.02 * whole.fixes
    assert abs(spans.share - whole.share) <= 0.01
    # A wrong estimate (shifted 0.5 m) is unexplained span by span as it is whole.
    shifted = truth.select(np.arange(len(truth)))
    shifted.position = shifted.position + np.array([0.5, 0.0, 0.0])
    assert flight_vision_consistency(flight, shifted, CALIBRATED_FIXES, span=8.0).failed
    assert vision_consistency(flight, shifted, fiducial_fixes(flight, CALIBRATED_FIXES)).failed


def test_the_filters_own_fixes_judge_as_the_front_ends():
    """``fgloc filter`` judges its estimate against the fixes the UKF was fed (``keep_fixes``) instead
    of making them again: on a flight whose heading needs no correction they are the same fixes, so
    the verdict is the same, for a good estimate and for a wrong one."""
    from fgloc.estimation.ukf import FilterMethod, run_filter

    flight = simulate("flight2", duration=12.0, seed=12).flight
    result = run_filter(flight, FilterMethod.UKF, keep_fixes=True)
    assert run_filter(flight, FilterMethod.UKF).fixes is None  # kept only when asked (107k records at 30 min)
    assert not result.heading_alignment.applied
    made = fiducial_fixes(flight, CALIBRATED_FIXES)
    assert [f.t for f in result.fixes] == [f.t for f in made]
    estimate = result.trajectory
    assert vision_consistency(flight, estimate, result.fixes) == vision_consistency(flight, estimate, made)
    shifted = estimate.select(np.arange(len(estimate)))
    shifted.position = shifted.position + np.array([0.5, 0.0, 0.0])
    assert vision_consistency(flight, shifted, result.fixes).failed


def test_the_smoothers_own_fixes_judge_as_the_front_ends():
    """``fgloc smooth`` judges its estimate against the fixes the smoother was fed, kept as arrays
    (``keep_fixes``, a FixTable: ~100 B a fix where the records with their conics are ~1 kB): the
    same fixes as the front end makes again, so the same verdict, for a good estimate and a wrong one."""
    from fgloc.estimation.measurements.explained import FixTable
    from fgloc.estimation.smoothing import SmootherMethod, SmootherOptions, run_smoother

    flight = simulate("flight2", duration=6.0, seed=12).flight
    options = SmootherOptions(lag=0.5)
    result = run_smoother(flight, SmootherMethod.FIXED_LAG, options, keep_fixes=True)
    assert run_smoother(flight, SmootherMethod.FIXED_LAG, options).fixes is None  # kept only when asked
    assert not result.diagnostics["heading_alignment"]["applied"]
    made = fiducial_fixes(flight, CALIBRATED_FIXES)
    assert isinstance(result.fixes, FixTable)
    np.testing.assert_array_equal(result.fixes.t, [f.t for f in made])
    np.testing.assert_array_equal(result.fixes.position_C, [f.position_C for f in made])
    estimate = result.trajectory
    assert vision_consistency(flight, estimate, result.fixes) == vision_consistency(flight, estimate, made)
    shifted = estimate.select(np.arange(len(estimate)))
    shifted.position = shifted.position + np.array([0.5, 0.0, 0.0])
    assert vision_consistency(flight, shifted, result.fixes).failed
    assert vision_consistency(flight, shifted, result.fixes) == vision_consistency(flight, shifted, made)
