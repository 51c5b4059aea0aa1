"""The windowed batch (fgloc.estimation.smoothing.windows): spans, equality with the whole-flight
batch when one window covers the flight, and consistent junctions."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from evaluation.metrics import rmse
from fgloc.estimation.smoothing import SmootherOptions, run_smoother
from fgloc.estimation.smoothing.windows import window_spans
from fgloc.sim import simulate


@settings(deadline=None)
@given(
    start=st.floats(-10.0, 10.0),
    total=st.floats(1.0, 4000.0),
    length=st.floats(5.0, 400.0),
    overlap_share=st.floats(0.0, 0.9),
)
def test_spans_cover_the_flight_and_hand_over_mid_overlap(start, total, length, overlap_share):
    overlap = overlap_share * length
    end = start + total
    spans = window_spans(start, end, length, overlap)
    assert spans[0].start == start and spans[-1].end == end
    assert spans[0].keep_start == -math.inf and spans[-1].keep_end == math.inf
    for span in spans:
        assert span.end - span.start <= length * (1 + 1e-9)
    for left, right in zip(spans, spans[1:]):
        assert left.keep_end == right.keep_start  # kept parts tile the flight
        assert right.start <= right.keep_start <= left.end  # the handover is inside both windows
        assert np.isclose(left.end - right.start, overlap)
        assert np.isclose(right.keep_start, 0.5 * (right.start + left.end))


@pytest.fixture(scope="module")
def flight():
    return simulate("flight2", duration=30.0, seed=31).flight


@pytest.fixture(scope="module")
def whole(flight):
    return run_smoother(flight, "batch", replace(SmootherOptions(), batch_window=None))


def test_one_window_is_the_whole_flight_batch(flight, whole):
    whole = whole.trajectory
    default = run_smoother(flight, "batch", replace(SmootherOptions(), batch_window=60.0)).trajectory
    np.testing.assert_array_equal(default.t, whole.t)
    np.testing.assert_array_equal(default.position, whole.position)
    for name, values in whole.std.items():
        np.testing.assert_array_equal(default.std[name], values)


def test_windows_join_consistently(flight, whole):
    windowed = run_smoother(flight, "batch", replace(SmootherOptions(), batch_window=17.0, batch_window_overlap=7.0))
    estimate = windowed.trajectory
    np.testing.assert_array_equal(estimate.t, whole.trajectory.t)  # every keyframe once, in order
    junctions = windowed.diagnostics["junctions"]
    assert len(junctions) == len(windowed.diagnostics["windows"]) - 1 >= 1
    for j in junctions:
        assert j["sigma_ratio"] < 2.0, j  # neighbours agree within their own uncertainty
    # Each window is a shorter batch: its accuracy stays close to the whole flight's.
    error, reference = rmse(estimate, flight.truth), rmse(whole.trajectory, flight.truth)
    assert np.all(error < 1.5 * reference + 0.005), (error, reference)


def test_windowed_bound_is_close_to_the_whole_flight_bound(flight):
    from fgloc.estimation.smoothing import cramer_rao_bound

    whole = cramer_rao_bound(flight, replace(SmootherOptions(), batch_window=None))
    windowed = cramer_rao_bound(flight, replace(SmootherOptions(), batch_window=17.0, batch_window_overlap=7.0))
    np.testing.assert_array_equal(windowed.t, whole.t)
    for axis in ("east", "north", "up"):
        ratio = windowed.std[axis] / whole.std[axis]
        # A window sees less data than the whole flight (the rope, lever arm and markers are
        # learnt over all of it): its bound is larger, by up to 35 % (north) with windows this
        # short (17 s); it takes the flight.yaml priors once more at its start, hence the 0.95.
        assert np.all((ratio > 0.95) & (ratio < 1.5)), (axis, ratio.min(), ratio.max())


def _without_vision(flight, t0: float, t1: float):
    """The flight with no conic from ``t0`` to ``t1`` (s): a vision outage."""
    keep = (flight.conics.t < t0) | (flight.conics.t > t1)
    return replace(flight, conics=flight.conics.select(keep))


GAP = (8.0, 24.0)  # 16 s without vision: longer than two 8 s windows


@pytest.fixture(scope="module")
def outage(flight):
    return _without_vision(flight, *GAP)


def test_a_window_without_vision_bridges_on_imu_rope_and_carried_priors(outage):
    options = replace(SmootherOptions(), batch_window=8.0, batch_window_overlap=2.0)
    windowed = run_smoother(outage, "batch", options)
    d = windowed.diagnostics
    bridged = [w for w in d["windows"] if not w["vision"]]
    assert d["windows_without_vision"] == len(bridged) >= 1
    for w in bridged:
        assert w["keyframes_with_vision"] == 0 and w["converged"]
        # The rope length comes from the neighbours (flight.yaml's prior sigma is 10 cm).
        carried = w["carried_prior"]
        assert carried["rope_sigma"] < 0.5 * outage.config.priors.rope_length
        true_rope = float(np.interp(0.5 * (w["start"] + w["end"]), outage.truth.t, outage.truth.columns["rope_length"]))
        assert abs(carried["rope_length"] - true_rope) < 3.0 * carried["rope_sigma"] + 1e-3
    for w in d["windows"]:
        assert w["converged"], w
    for j in d["junctions"]:
        assert j["sigma_ratio"] < 3.0, j
    # Through the outage the bird stays within centimetres of the truth (measured with these 8 s
    # windows: 7.4 / 5.9 / 1.3 cm E/N/U; the whole-flight batch, one graph across the outage, 2.2 /
    # 2.4 / 1.2 cm; without the carried states 20 / 26 / 2.3 cm, and metres from a start that
    # stood still over the outage).
    whole = run_smoother(outage, "batch", replace(SmootherOptions(), batch_window=None)).trajectory
    inside = lambda trajectory: trajectory.select((trajectory.t >= GAP[0]) & (trajectory.t <= GAP[1]))
    error, reference = rmse(inside(windowed.trajectory), outage.truth), rmse(inside(whole), outage.truth)
    assert np.all(error < 0.10), error
    assert np.all(error < 4.0 * reference + 0.01), (error, reference)


@settings(deadline=None)
@given(a=st.floats(-10, 10), b=st.floats(-10, 10), sa=st.floats(1e-4, 1.0), sb=st.floats(1e-4, 1.0))
def test_carried_priors_fuse_by_information(a, b, sa, sb):
    from fgloc.estimation.smoothing.windows import _fuse

    mean, sigma = _fuse([(a, sa), (b, sb)], fallback_sigma=1.0)
    wa, wb = sa**-2, sb**-2
    assert np.isclose(mean, (wa * a + wb * b) / (wa + wb), rtol=1e-12, atol=1e-12)
    assert np.isclose(sigma, (wa + wb) ** -0.5, rtol=1e-12)
    assert sigma <= min(sa, sb) * (1 + 1e-12)  # two neighbours know more than either
    # A neighbour without a sigma counts with the fallback (flight.yaml's prior).
    assert np.isclose(_fuse([(a, float("nan"))], fallback_sigma=sb)[1], sb)
