"""The simulator's per-source error switch (``simulate(errors_off=...)``): a source switched off
leaves every other source's data exactly as it was (same draws), removes its own error, and keeps
flight.yaml's stated noise levels (the estimators' tuning) unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from fgloc.base.geometry.so3 import quaternion_to_matrix
from fgloc.sim import load_scenario, simulate
from fgloc.sim.simulator import ErrorSource, without_errors


@pytest.fixture(scope="module")
def flights():
    scenario = load_scenario("flight1")
    on = simulate(scenario, seed=7, duration=3.0)
    ahrs_off = simulate(scenario, seed=7, duration=3.0, errors_off=[ErrorSource.AHRS])
    parameters_off = simulate(scenario, seed=7, duration=3.0, errors_off=[ErrorSource.PARAMETERS])
    return on, ahrs_off, parameters_off


def test_switching_one_source_off_leaves_the_others_identical(flights):
    on, off, _ = flights
    assert np.array_equal(on.flight.imu.gyro, off.flight.imu.gyro) and np.array_equal(on.flight.imu.accel, off.flight.imu.accel)
    assert np.array_equal(on.flight.master.position, off.flight.master.position)
    assert on.hidden.time_offset == off.hidden.time_offset
    # flight.yaml states the same noise levels and priors; only the metadata says what was off.
    assert on.flight.config.ahrs == off.flight.config.ahrs and on.flight.config.priors == off.flight.config.priors
    assert off.flight.config.metadata["errors_off"] == ["ahrs"] and "errors_off" not in on.flight.config.metadata


def test_a_source_switched_off_has_no_error(flights):
    on, off, still = flights
    R_off = quaternion_to_matrix(off.flight.ahrs.quaternion)
    R_on = quaternion_to_matrix(on.flight.ahrs.quaternion)
    # The AHRS switched off reports the true attitude (to rounding), the nominal one does not.
    grid = np.searchsorted(off.world.bird.t, off.flight.ahrs.t - 1e-9)
    R_true = quaternion_to_matrix(off.world.bird.quaternion[grid])
    err = lambda R: np.max(np.abs(R - R_true))  # noqa: E731
    assert err(R_off) < 1e-9 < 1e-4 < err(R_on)
    # Parameters off: the truth is flight.yaml's nominal rope and markers.
    assert still.hidden.rope_length == 0.0 and on.hidden.rope_length != 0.0
    assert still.world.rope_length == still.flight.config.rope.length
    assert np.array_equal(still.hidden.lever_arm, np.zeros(3)) and not np.array_equal(on.hidden.lever_arm, np.zeros(3))
    for m in still.flight.config.markers:
        assert np.array_equal(m.t_LF, still.world.t_LF[m.id])
    assert still.hidden.time_offset == on.hidden.time_offset  # not a parameter: still on


def test_without_errors_zeroes_exactly_the_named_levels():
    scenario = load_scenario("flight3")
    quiet = without_errors(scenario, [ErrorSource.CONIC_NOISE, ErrorSource.IMU_BIAS])
    assert quiet.conics.pixel_sigma == quiet.conics.blur_factor == 0.0
    assert quiet.conics.edge_bias_sigma == scenario.conics.edge_bias_sigma
    assert quiet.imu.gyro_bias_random_walk == quiet.imu.accel_bias_random_walk == 0.0
    assert quiet.imu.gyro_noise_density == scenario.imu.gyro_noise_density
    assert (quiet.ahrs, quiet.gnss) == (scenario.ahrs, scenario.gnss)
    assert without_errors(scenario, []) == scenario
