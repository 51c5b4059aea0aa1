"""Both UKFs use the same unscented-transform parameters (the sigma-spread experiment of
benchmarks/manifold_vs_vector.py --alpha/--beta/--kappa depends on it)."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.estimation.ukf import FilterMethod, FilterOptions, run_filter
from fgloc.estimation.ukf import core, vector_baseline
from fgloc.estimation.ukf.core import UnscentedParameters, sigma_weights


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 25), alpha=st.floats(0.05, 1.5), beta=st.floats(0.0, 3.0), kappa=st.floats(0.0, 3.0))
def test_manifold_weights_match_filterpy_merwe(n, alpha, beta, kappa):
    # The manifold filter's weights and spread are the textbook Merwe ones, i.e. those filterpy gives the
    # vector baseline for the same (alpha, beta, kappa) and dimension.
    w = sigma_weights(n, UnscentedParameters(alpha=alpha, beta=beta, kappa=kappa))
    merwe = MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa)
    np.testing.assert_allclose(w.wm, merwe.Wm, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(w.wc, merwe.Wc, rtol=1e-10, atol=1e-12)
    points = merwe.sigma_points(np.zeros(n), np.eye(n))
    np.testing.assert_allclose(points[1, 0], w.gamma, rtol=1e-12)
    assert w.gamma == pytest.approx(alpha * np.sqrt(n + kappa))


def test_both_filters_receive_the_options_unscented_parameters(monkeypatch):
    from fgloc.sim import load_scenario, simulate

    seen: dict[str, list] = {"manifold": [], "vector": []}
    manifold_weights = core.sigma_weights

    def spy_weights(n, parameters):
        seen["manifold"].append((parameters.alpha, parameters.beta, parameters.kappa))
        return manifold_weights(n, parameters)

    def spy_points(n, **kwargs):
        seen["vector"].append((kwargs["alpha"], kwargs["beta"], kwargs["kappa"]))
        return MerweScaledSigmaPoints(n, **kwargs)

    monkeypatch.setattr(core, "sigma_weights", spy_weights)
    monkeypatch.setattr(vector_baseline, "MerweScaledSigmaPoints", spy_points)
    flight = simulate(load_scenario("flight3"), seed=5, duration=6.0).flight
    options = FilterOptions(unscented=UnscentedParameters(alpha=1.0, beta=2.5, kappa=0.5))
    for method in (FilterMethod.UKF, FilterMethod.UKF_VECTOR):
        assert np.all(np.isfinite(run_filter(flight, method, options).trajectory.position)), method
    assert seen["manifold"] and set(seen["manifold"]) == {(1.0, 2.5, 0.5)}
    assert seen["vector"] == [(1.0, 2.5, 0.5)]
