"""The rig's rope length, camera offset and marker centres are constant within a flight by default
(no random walk), a drifting rig is an option (``FilterOptions`` densities, ``fgloc filter --rig-drift``)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from fgloc.base.flight import read_trajectory, save_flight
from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter
from fgloc.estimation.ukf.noise import process_noise
from fgloc.estimation.ukf.options import DRIFTING_RIG_DENSITY
from fgloc.estimation.ukf.slung_load import StateLayout

PARAMETERS = ("rope_length", "dt_x", "dt_y", "dt_z", "tf1_x", "tf1_y", "tf2_z")


@pytest.fixture(scope="module")
def short():
    from fgloc.sim import load_scenario, simulate

    return simulate(load_scenario("flight3"), seed=9, duration=8.0).flight


def drifting() -> FilterOptions:
    return replace(FilterOptions(), rope_density=DRIFTING_RIG_DENSITY, dt_density=DRIFTING_RIG_DENSITY,
                   tf_density=DRIFTING_RIG_DENSITY)


def test_default_process_noise_leaves_the_parameters_alone(short):
    layout = StateLayout(short.config.marker_ids)
    rigid = process_noise(short, FilterOptions()).variances(layout, 0.5)
    walking = process_noise(short, drifting()).variances(layout, 0.5)
    parameters = slice(9, 13 + 3 * len(layout.marker_ids))  # noise layout: theta, v, p, then l, dt, tf
    assert np.all(rigid[parameters] <= 1e-29)
    np.testing.assert_allclose(walking[parameters], DRIFTING_RIG_DENSITY**2 * 0.5)
    np.testing.assert_array_equal(rigid[:9], walking[:9])  # the IMU's noise is not the rig's


@pytest.fixture(scope="module")
def runs(short):
    return run_filter(short, FilterMethod.UKF).trajectory, run_filter(short, FilterMethod.UKF, drifting()).trajectory


def test_a_constant_rig_never_forgets(runs):
    # Updates only shrink a marginal variance and propagation does not touch a constant parameter,
    # so each reported sigma is non-increasing; a walk keeps it larger.
    rigid, walking = runs
    for name in PARAMETERS:
        steps = np.diff(rigid.std[name])
        assert np.max(steps) <= 1e-9 * rigid.std[name][0], name
        assert rigid.std[name][-1] <= walking.std[name][-1], name
    assert rigid.std["dt_x"][-1] < walking.std["dt_x"][-1] and rigid.std["tf1_x"][-1] < walking.std["tf1_x"][-1]


def test_cli_rig_drift(short, tmp_path):
    from fgloc.app.cli import app

    save_flight(short, tmp_path / "flight")
    runner = CliRunner()
    done = runner.invoke(app, ["filter", str(tmp_path / "flight"), "--out", str(tmp_path / "walk"), "--rig-drift", str(DRIFTING_RIG_DENSITY)])
    assert done.exit_code == 0, done.output
    assert json.loads((tmp_path / "walk" / "filter.json").read_text())["rig_drift"] == DRIFTING_RIG_DENSITY
    rigid = runner.invoke(app, ["filter", str(tmp_path / "flight"), "--out", str(tmp_path / "rigid")])
    assert rigid.exit_code == 0, rigid.output
    walk, still = (read_trajectory(tmp_path / name / "estimate.csv") for name in ("walk", "rigid"))
    assert walk.std["dt_x"][-1] > still.std["dt_x"][-1]
    refused = runner.invoke(app, ["filter", str(tmp_path / "flight"), "--out", str(tmp_path / "bad"), "--rig-drift", "-1e-4"])
    assert refused.exit_code == 2 and "--rig-drift" in refused.output
