"""Scenarios: the paper's built-in flights and YAML scenario files."""

from __future__ import annotations

import numpy as np
import pytest

from fgloc.base.errors import SimulationError
from fgloc.sim.paths import PathKind
from fgloc.sim.scenarios import load_scenario, scenario_to_dict


@pytest.mark.parametrize(
    "name, duration, outer, inner, kind",
    [
        ("flight1", 112.0, 0.2196, 0.09, PathKind.SURVEY),
        ("flight2", 180.0, 0.2684, 0.11, PathKind.COMPLEX),
        ("flight3", 103.0, 0.2684, 0.11, PathKind.AGILE),
    ],
)
def test_builtin_scenarios_follow_the_paper(name, duration, outer, inner, kind):
    scenario = load_scenario(name)
    assert scenario.duration == duration
    assert scenario.path.kind is kind
    assert {m.id for m in scenario.markers} == {1, 2}
    for marker in scenario.markers:
        assert (marker.outer_d, marker.inner_d) == (outer, inner)
    separation = float(np.linalg.norm(np.subtract(scenario.markers[0].t_LF, scenario.markers[1].t_LF)))
    assert 0.5 <= separation <= 0.6
    assert scenario.rope_length == 7.0
    assert scenario.camera.width == 2704 and scenario.camera.height == 1520


def test_yaml_scenario_overrides_a_base(tmp_path):
    path = tmp_path / "windy.yaml"
    path.write_text(
        "base: flight1\n"
        "duration: 30\n"
        "seed: 9\n"
        "wind: {speed: 6.0, gust_sigma: 2.0}\n"
        "path: {kind: agile, speed: 5, max_speed: 8, heading: fixed}\n"
        "markers:\n"
        "  - {id: 3, outer_d: 0.3, inner_d: 0.1, t_LF: [-0.3, 0, 0.07]}\n"
        "  - {id: 4, outer_d: 0.3, inner_d: 0.1, t_LF: [0.3, 0, 0.07]}\n"
    )
    scenario = load_scenario(path)
    assert scenario.name == "windy"
    assert scenario.duration == 30.0 and scenario.seed == 9
    assert scenario.wind.speed == 6.0 and scenario.wind.gust_sigma == 2.0
    assert scenario.wind.gust_tau == load_scenario("flight1").wind.gust_tau
    assert scenario.path.kind is PathKind.AGILE and scenario.path.heading.value == "fixed"
    assert [m.id for m in scenario.markers] == [3, 4]
    assert scenario_to_dict(scenario)["path"]["kind"] == "agile"


@pytest.mark.parametrize(
    "text, message",
    [
        ("duraton: 3\n", "unknown scenario key 'duraton'"),
        ("wind: {speeed: 3}\n", "unknown scenario key 'wind.speeed'"),
        ("duration: fast\n", "'duration'"),
        ("base: flight9\n", "unknown base scenario"),
        ("duration: -1\n", "duration must exceed"),
        ("path: {kind: loop}\n", "'path.kind'"),
        ("- 1\n- 2\n", "mapping"),
        ("ahrs: {rate: 30}\n", "multiple of ahrs.rate"),
    ],
)
def test_bad_yaml_scenarios_are_clear_errors(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(SimulationError, match=message.replace("(", r"\(")):
        load_scenario(path)


def test_unknown_name_is_a_clear_error():
    with pytest.raises(SimulationError, match="unknown scenario 'flight7'"):
        load_scenario("flight7")


def test_survey30_is_flight2_flown_for_thirty_minutes():
    from dataclasses import replace

    from fgloc.sim.scenarios import BUILTIN, load_scenario

    survey = load_scenario("survey30")
    assert survey.duration == 1800.0 and survey.name == "survey30"
    # Everything else is flight2's (path pattern, markers, wind, sensors), so its accuracy and cost
    # compare with flight2's; only the seed differs.
    assert replace(survey, name="flight2", duration=180.0, seed=BUILTIN["flight2"].seed) == BUILTIN["flight2"]
