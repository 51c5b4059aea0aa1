"""The simulator works in blocks (pendulum steps, dense truth, conic frames) to bound its memory on
survey-length flights; the blocks must not change a single byte of what it writes."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

import fgloc.sim.conic_sim as conic_sim
import fgloc.sim.dynamics as dynamics
import fgloc.sim.simulator as simulator
from fgloc.sim import simulate, write_simulation_files

# SHA-256 of the CSV files of ``simulate("flight1", duration=15.0)`` (seed 1 of the scenario), written
# by the whole-flight simulator of b584320, before any block existed; ahrs.csv and master.csv as
# re-recorded with the compiled so3 kernels, which move their attitude noise by at most 2.2e-16.
WHOLE_FLIGHT_SHA256 = {
    "ahrs.csv": "aa0af46dcf37f287adb92f1aa68f16fcd23e9e0bf38cd9558a87a6218264d775",
    "conics.csv": "e5f45eff4f69bba00dae71b00d84226bee160b2fa9a0d04ae240ba3f4b4b64dd",
    "frames.csv": "65650616d7b417ae10ac9bf52947ae85e421ffb5bd28e52ffa4f1e18c1883af7",
    "imu.csv": "94e4e9caa0a10482ad0df9dfe998a593a305e62f02ab2ac734ceb9d2afe97830",
    "master.csv": "b5b4ae2cae92a3838d4b300bace9bb455e5d9ae455561a8ef8f18f57b4557c4a",
    "truth.csv": "37d528f1d13d10262d6980c00818e82400656aded187a3ae2b79be5eeeeaeb17",
    "truth_conics.csv": "0e5d62c8307757cb9e9aed13b966f0466d3aaadcff32ca0450651f89e8323321",
}


def _digests(directory) -> dict[str, str]:
    return {name: hashlib.sha256((directory / name).read_bytes()).hexdigest() for name in WHOLE_FLIGHT_SHA256}


@pytest.fixture(scope="module")
def default_blocks(tmp_path_factory):
    simulation = simulate("flight1", duration=15.0)
    directory = tmp_path_factory.mktemp("default_blocks")
    write_simulation_files(simulation, directory)
    return simulation, directory


def test_files_equal_the_whole_flight_simulator(default_blocks):
    _, directory = default_blocks
    assert _digests(directory) == WHOLE_FLIGHT_SHA256


def test_block_sizes_do_not_change_the_flight(default_blocks, tmp_path, monkeypatch):
    """Odd, small blocks put many boundaries inside the flight (15 s: 21,000 steps, 450 frames)."""
    monkeypatch.setattr(dynamics, "STEPS_PER_BLOCK", 1013)
    monkeypatch.setattr(simulator, "DENSE_BLOCK", 777)
    monkeypatch.setattr(conic_sim, "FRAMES_PER_BLOCK", 37)
    small = simulate("flight1", duration=15.0)
    write_simulation_files(small, tmp_path)
    reference, directory = default_blocks
    assert _digests(tmp_path) == _digests(directory)
    for name in ("uav", "bird"):
        for field in ("t", "position", "quaternion"):
            np.testing.assert_array_equal(getattr(getattr(small.world, name), field), getattr(getattr(reference.world, name), field))
    for field in ("u", "u_dot", "theta", "theta_dot"):
        np.testing.assert_array_equal(getattr(small.pendulum, field), getattr(reference.pendulum, field))
    for marker, visible in reference.visible.items():
        np.testing.assert_array_equal(small.visible[marker], visible)


def test_deferred_draws_equal_one_draw():
    """The property the conic blocks rely on: a reserved draw, served in blocks, equals the single
    draw, and the generator continues as if the draw had been made whole."""
    whole = np.random.default_rng(11)
    expected_normal = whole.standard_normal((50, 7, 2))
    expected_uniform = whole.uniform(1.0, 3.0, (50, 1))
    after = whole.random(5)
    rng = np.random.default_rng(11)
    draws = conic_sim._DeferredDraws(rng)
    normal = draws.reserve("standard_normal", 50, (7, 2))
    uniform = draws.reserve("uniform", 50, (1,), low=1.0, high=3.0)
    np.testing.assert_array_equal(rng.random(5), after)
    np.testing.assert_array_equal(np.concatenate([normal.next(n) for n in (3, 20, 27)]), expected_normal)
    np.testing.assert_array_equal(np.concatenate([uniform.next(n) for n in (49, 1)]), expected_uniform)
