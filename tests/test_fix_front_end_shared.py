"""The fix front end's per-conic geometry computed once per run (issue 20) gives the same fixes and
the same heading alignment as computing it inside each use, and its first seconds are the
observations of the flight's first seconds, row for row."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest

from fgloc.estimation.measurements import CALIBRATED_FIXES, MeasurementOptions, conic_observations, fiducial_fixes
from fgloc.estimation.measurements.heading import align_flight_heading
from fgloc.sim import load_scenario, simulate


@pytest.fixture(scope="module")
def flight():
    return simulate(load_scenario("flight2"), seed=2020, duration=6.0).flight


def _same_fixes(a, b):
    assert len(a) == len(b) > 0
    for x, y in zip(a, b):
        for f in fields(x):
            u, v = getattr(x, f.name), getattr(y, f.name)
            if isinstance(u, dict):
                assert u.keys() == v.keys() and all(np.array_equal(u[k], v[k]) for k in u)
            elif isinstance(u, (float, np.ndarray)):
                assert np.array_equal(u, v, equal_nan=True), f.name
            else:
                assert u == v, f.name


@pytest.mark.parametrize("options", [CALIBRATED_FIXES, MeasurementOptions()])
def test_shared_observations_give_the_same_fixes(flight, options):
    observations = conic_observations(flight, options)
    _same_fixes(fiducial_fixes(flight, options, observations), fiducial_fixes(flight, options))


def test_observations_until_are_the_first_seconds_own(flight):
    observations = conic_observations(flight, CALIBRATED_FIXES)
    t_max = flight.conics.t[0] + 2.5
    early = replace(flight, conics=flight.conics.select(flight.conics.t <= t_max))
    own, cut = conic_observations(early, CALIBRATED_FIXES), observations.until(t_max)
    for f in fields(own):
        u, v = getattr(own, f.name), getattr(cut, f.name)
        assert (u == v) if isinstance(u, tuple) else np.array_equal(u, v, equal_nan=True), f.name
    _same_fixes(fiducial_fixes(early, CALIBRATED_FIXES, cut), fiducial_fixes(early, CALIBRATED_FIXES))


def test_observations_of_other_options_are_recomputed(flight):
    observations = conic_observations(flight, CALIBRATED_FIXES)
    coarse = replace(CALIBRATED_FIXES, edge_spacing_px=3.0)
    _same_fixes(fiducial_fixes(flight, coarse, observations), fiducial_fixes(flight, coarse))


def test_heading_alignment_with_shared_observations_is_unchanged(flight):
    observations = conic_observations(flight, CALIBRATED_FIXES)
    # A constant 40 deg AHRS heading error, so that the alignment is applied.
    from fgloc.estimation.measurements.heading import rotate_heading

    turned = replace(flight, ahrs=rotate_heading(flight.ahrs, np.radians(40.0)))
    for case in (flight, turned):
        shared, alignment = align_flight_heading(case, CALIBRATED_FIXES, observations)
        own, reference = align_flight_heading(case, CALIBRATED_FIXES)
        assert alignment == reference
        assert np.array_equal(shared.ahrs.quaternion, own.ahrs.quaternion)
    assert reference is not None and reference.applied
