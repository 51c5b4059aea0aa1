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
