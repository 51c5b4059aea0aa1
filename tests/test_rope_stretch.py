"""flight.yaml's ``rope.stretch_sigma``: read and written (absent in older files), written by the
simulator for its inextensible rope, and taken by the UKF, the smoothers and the bound as the rope
constraint's sigma (:func:`fgloc.estimation.measurements.rope.rope_constraint_sigma`)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from fgloc.base.errors import FlightFormatError
from fgloc.base.flight.io import config_from_dict, config_to_dict
from fgloc.estimation.measurements import PRIORS
from fgloc.estimation.measurements.rope import ROPE_SIGMA_FLOOR, rope_constraint_sigma
from fgloc.estimation.smoothing import SmootherOptions, build_graph
from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter
from fgloc.estimation.ukf.options import UKF_ROPE_SIGMA
from fgloc.estimation.ukf.schedule import prepare
from fgloc.sim import load_scenario, simulate
from tests.synthetic_flight import make_config


@pytest.fixture(scope="module")
def flight():
    return simulate(load_scenario("flight3"), seed=5, duration=14.0).flight


def _with_stretch(config, stretch):
    return replace(config, rope=replace(config.rope, stretch_sigma=stretch))


def test_stretch_round_trips_and_older_files_have_none():
    config = _with_stretch(make_config(), 0.002)
    data = config_to_dict(config)
    assert data["rope"]["stretch_sigma"] == 0.002
    assert config_from_dict(data).rope.stretch_sigma == 0.002
    del data["rope"]["stretch_sigma"]
    assert config_from_dict(data).rope.stretch_sigma is None
    assert "stretch_sigma" not in config_to_dict(_with_stretch(make_config(), None))["rope"]


@pytest.mark.parametrize("value", [-0.001, 2.0, "2 mm", True])
def test_a_bad_stretch_names_its_field(value):
    data = config_to_dict(make_config())
    data["rope"]["stretch_sigma"] = value
    with pytest.raises(FlightFormatError, match="rope.stretch_sigma"):
        config_from_dict(data)


def test_the_constraint_sigma_is_the_flights_rope_unless_the_options_say():
    config = make_config()
    assert rope_constraint_sigma(_with_stretch(config, None)) == PRIORS.rope_sigma
    assert rope_constraint_sigma(_with_stretch(config, 0.0)) == ROPE_SIGMA_FLOOR
    assert rope_constraint_sigma(_with_stretch(config, 0.003)) == 0.003
    assert rope_constraint_sigma(_with_stretch(config, 0.0), 0.004) == 0.004


def test_simulator_states_its_inextensible_rope_and_the_estimators_take_it_when_told(flight):
    """Both estimators keep 5 mm by default and take the flight's rope with ``rope_sigma=None``
    (UKF_ROPE_SIGMA: the UKF's white model of the UAV's position error cannot carry the true rope
    yet; the batch's Levenberg-Marquardt struggles with it in windows without vision)."""
    assert flight.config.rope.stretch_sigma == 0.0
    assert build_graph(flight, SmootherOptions()).rope_sigma == PRIORS.rope_sigma
    assert build_graph(flight, SmootherOptions(rope_sigma=None)).rope_sigma == ROPE_SIGMA_FLOOR
    assert prepare(flight, FilterOptions())[1].rope_sigma == UKF_ROPE_SIGMA == PRIORS.rope_sigma
    assert prepare(flight, FilterOptions(rope_sigma=None))[1].rope_sigma == ROPE_SIGMA_FLOOR
    unknown = replace(flight, config=_with_stretch(flight.config, None))
    assert prepare(unknown, FilterOptions(rope_sigma=None))[1].rope_sigma == PRIORS.rope_sigma
    assert build_graph(unknown, SmootherOptions(rope_sigma=None)).rope_sigma == PRIORS.rope_sigma
    assert build_graph(unknown, SmootherOptions(rope_sigma=0.002)).rope_sigma == 0.002


def test_the_rope_is_what_separates_the_camera_offset_across_the_image(flight):
    """The camera offset dt_x / dt_y and the bird's position differ only in the bird's distance
    from the attach point: the tighter (and true) rope shrinks their sigmas; the rope length's
    own sigma, set by the fixes' range, does not move by as much."""
    tight = run_filter(flight, FilterMethod.UKF, FilterOptions(rope_sigma=None)).trajectory
    loose = run_filter(flight, FilterMethod.UKF, FilterOptions(rope_sigma=PRIORS.rope_sigma)).trajectory
    for name in ("dt_x", "dt_y"):
        assert tight.std[name][-1] < 0.8 * loose.std[name][-1]
    assert tight.std["rope_length"][-1] > 0.6 * loose.std["rope_length"][-1]
