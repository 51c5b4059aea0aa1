"""The UKF's vision floor: measured from the flight exactly as the smoothers measure it (one
function, fgloc.estimation.measurements.floor), off by default, and added to each fix's block of
the frame noise when asked for."""

from __future__ import annotations

import numpy as np
import pytest

from fgloc.estimation.smoothing import SmootherOptions
from fgloc.estimation.smoothing.keyframes import build_keyframes
from fgloc.estimation.ukf import FilterOptions
from fgloc.estimation.ukf.noise import group_noise
from fgloc.estimation.ukf.schedule import prepare
from fgloc.sim import simulate


@pytest.fixture(scope="module")
def flight():
    return simulate("flight2", seed=3, duration=8.0).flight


def test_the_measured_floor_is_the_smoothers(flight):
    _, schedule = prepare(flight, FilterOptions(vision_floor=None))
    smoothers = build_keyframes(flight, SmootherOptions()).vision_floor
    assert np.any(smoothers > 0.0)  # the flight's UAV jitter shows: the comparison is not 0 == 0
    # The two build their camera centres differently (UKF: p_B - R_GC t_CB; smoothers: the exposure).
    np.testing.assert_allclose(schedule.vision_floor, smoothers, rtol=1e-6, atol=1e-9)


def test_the_floor_is_off_by_default_and_enters_each_fix_block(flight):
    _, plain = prepare(flight, FilterOptions())
    np.testing.assert_array_equal(plain.vision_floor, np.zeros(3))
    floor = (0.001, 0.002, 0.003)
    _, floored = prepare(flight, FilterOptions(vision_floor=floor))
    group = next(g for g in range(len(floored.frames)) if len(floored.frames.fixes(g)) == 2)
    velocity, position = np.zeros(3), np.zeros(3)
    difference = group_noise(floored, group, velocity, position, FilterOptions()) - group_noise(
        plain, group, velocity, position, FilterOptions())
    expected = np.zeros_like(difference)
    for a in range(2):
        expected[3 * a : 3 * a + 3, 3 * a : 3 * a + 3] = np.diag(np.square(floor))
    np.testing.assert_allclose(difference, expected, atol=1e-15)
