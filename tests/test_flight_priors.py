"""flight.yaml's ``priors:``: read and written (defaults for older files), drawn from by the
simulator, taken by the UKF and the smoothers as their priors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from fgloc.base.errors import FlightFormatError
from fgloc.base.flight import Priors
from fgloc.base.flight.io import config_from_dict, config_to_dict
from fgloc.estimation.smoothing import SmootherOptions, build_graph, initial_values
from fgloc.estimation.ukf import FilterOptions
from fgloc.estimation.ukf.initialization import initial_state
from fgloc.estimation.ukf.schedule import prepare
from fgloc.estimation.ukf.slung_load import StateLayout
from fgloc.sim import load_scenario, simulate
from fgloc.sim.simulator import draw_hidden_errors
from tests.synthetic_flight import make_config


@pytest.fixture(scope="module")
def flight():
    scenario = replace(load_scenario("flight1"), priors=Priors(rope_length=0.013, lever_arm=0.021, marker_position=0.007))
    return simulate(scenario, seed=4, duration=6.0).flight


def test_priors_round_trip_and_older_files_get_the_defaults():
    config = replace(make_config(), priors=Priors(0.015, 0.02, 0.005))
    data = config_to_dict(config)
    assert config_from_dict(data).priors == Priors(0.015, 0.02, 0.005)
    del data["priors"]
    assert config_from_dict(data).priors == Priors() == Priors(0.1, 0.05, 0.03)
    data["priors"] = {"rope_length": 0.02}  # a partial section: the rest default
    assert config_from_dict(data).priors == Priors(0.02, 0.05, 0.03)


@pytest.mark.parametrize("value", [0.0, -0.01, "two cm"])
def test_a_bad_prior_names_its_field(value):
    data = config_to_dict(make_config())
    data["priors"] = {"rope_length": 0.02, "lever_arm": value}
    with pytest.raises(FlightFormatError, match="lever_arm"):
        config_from_dict(data)


def test_simulator_draws_the_truth_from_the_priors_it_writes(flight):
    scenario = load_scenario("flight2")
    assert simulate(scenario, seed=1, duration=2.0).flight.config.priors == scenario.priors
    assert flight.config.priors == Priors(0.013, 0.021, 0.007)
    rng = np.random.default_rng(0)
    draws = [draw_hidden_errors(scenario, rng, perfect=False) for _ in range(400)]
    p = scenario.priors
    # Sum of squares / sigma^2 is chi-square with (draws x axes) degrees of freedom under the prior.
    for values, sigma in ((np.array([d.rope_length for d in draws]), p.rope_length),
                          (np.array([d.lever_arm for d in draws]), p.lever_arm),
                          (np.array([v for d in draws for v in d.marker_offsets.values()]), p.marker_position)):
        dof = values.size
        assert chi2.ppf(0.001, dof) < np.sum(values**2) / sigma**2 < chi2.ppf(0.999, dof)
        assert abs(values.mean()) < 4 * sigma / np.sqrt(dof)


def test_ukf_and_smoothers_take_the_flight_priors(flight):
    priors = flight.config.priors
    options = FilterOptions()
    _, schedule = prepare(flight, options)
    layout = StateLayout(flight.config.marker_ids, False)
    _, P = initial_state(flight, schedule, layout, options)
    assert P[9, 9] == pytest.approx(priors.rope_length**2)
    np.testing.assert_allclose(np.diag(P)[10:13], priors.lever_arm**2)
    np.testing.assert_allclose(np.diag(P)[-3:], priors.marker_position**2)
    _, P_override = initial_state(flight, schedule, layout, replace(options, initial_rope_sigma=0.2))
    assert P_override[9, 9] == pytest.approx(0.04)
    graph = build_graph(flight, SmootherOptions())
    priors_graph = graph.prior_factors(initial_values(graph))
    sigma_of = {}
    for i in range(priors_graph.size()):
        factor = priors_graph.at(i)
        sigma_of[factor.keys()[0]] = np.asarray(factor.noiseModel().sigmas())
    keys = graph.keys
    np.testing.assert_allclose(sigma_of[keys.rope(0)], [priors.rope_length])
    np.testing.assert_allclose(sigma_of[keys.offset(0)], [priors.lever_arm] * 3)
    for marker_id in flight.config.marker_ids:
        np.testing.assert_allclose(sigma_of[keys.marker(0, marker_id)], [priors.marker_position] * 3)
