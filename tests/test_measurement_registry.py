"""Every registered measurement kind is in both smoother graphs: the CustomFactor graph (fixed lag,
ISAM2, the Python/gtsam LM batch) and the default sparse batch (its vectorized form, or gtsam's
linearization of the built-in factors), with the same factors and the same error."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fgloc.estimation.measurements import MeasurementKind
from fgloc.estimation.measurements.registry import REGISTRY, smoother_measurements, ukf_kinds
from fgloc.estimation.smoothing import SmootherOptions, VisionFactor, build_graph, initial_values
from fgloc.estimation.smoothing.vectorized import VectorizedFactors, gather
from fgloc.sim import load_scenario, simulate
from fgloc.estimation.ukf.schedule import Step
from fgloc.estimation.ukf.updates import STEP_KINDS, UKF_KINDS, UPDATES


@pytest.fixture(scope="module")
def flight():
    return simulate(load_scenario("flight2"), seed=101, duration=2.0).flight


def _vision(entry) -> VisionFactor:
    return VisionFactor.CONIC if entry.kind is MeasurementKind.CONIC else VisionFactor.POSITION


def _perturbed(graph) -> gtsam.Values:
    """Initial values moved off the measurements (non-zero errors, time offset carried)."""
    values = initial_values(graph)
    for key in {graph.keys.time_offset(k) for k in range(len(graph))}:
        values.update(key, 0.004)
    for key in {graph.keys.rope(k) for k in range(len(graph))}:
        values.update(key, values.atDouble(key) + 0.02)
    return values


def test_every_kind_is_registered_once() -> None:
    assert sorted(m.kind.value for m in REGISTRY) == sorted(k.value for k in MeasurementKind)
    assert list(UKF_KINDS) == ukf_kinds() == [MeasurementKind.FIDUCIAL, MeasurementKind.ROPE, MeasurementKind.AHRS]
    # The UKF has an update for every kind the registry says it applies, and for no other.
    assert set(UPDATES) == set(STEP_KINDS) == set(Step) - {Step.OUTPUT}
    # (the rope with every frame, and alone inside vision outages)
    assert sorted({k.value for kinds in STEP_KINDS.values() for k in kinds}) == sorted(k.value for k in ukf_kinds())
    for vision in (MeasurementKind.FIDUCIAL, MeasurementKind.CONIC):
        chosen = {m.kind for m in smoother_measurements(vision) if m.vision}
        assert chosen == {vision}


@pytest.mark.parametrize("entry", REGISTRY, ids=lambda m: m.kind.value)
def test_batch_graph_and_custom_factor_graph_hold_the_same_factors(flight, entry) -> None:
    graph = build_graph(flight, SmootherOptions(measurement=_vision(entry)))
    assert entry in smoother_measurements(graph.options.measurement.kind)
    values = _perturbed(graph)
    factors = [factor for k in range(len(graph)) for factor in entry.graph_factors(graph, k)]
    assert factors, f"no {entry.kind.value} factor on the test flight"
    custom = np.array([factor.error(values) for factor in factors])
    assert np.all(custom > 0.0)
    # The CustomFactor graph (measurement_factors) holds exactly these factors among its own.
    measured = gtsam.NonlinearFactorGraph()
    for k in range(len(graph)):
        measured.push_back(graph.measurement_factors(k))
    others = [m for m in smoother_measurements(graph.options.measurement.kind) if m is not entry]
    other_error = sum(f.error(values) for k in range(len(graph)) for m in others for f in m.graph_factors(graph, k))
    assert np.isclose(measured.error(values), custom.sum() + other_error, rtol=1e-12)
    if entry.vectorized is not None:
        # The default batch evaluates the kind in its vectorized form: one row per factor, same errors.
        blocks = entry.vectorized(graph).blocks(gather(graph, values), with_jacobians=False)
        vectorized = np.concatenate([block.loss for block in blocks])
        assert len(vectorized) == len(custom)
        np.testing.assert_allclose(np.sort(vectorized), np.sort(custom), rtol=1e-9)
        assert any(isinstance(m, entry.vectorized) for m in VectorizedFactors(graph).measurements)
    else:
        # The default batch leaves the kind to gtsam: it is in the built-in graph.
        builtin = graph.builtin_graph(values)
        without = gtsam.NonlinearFactorGraph()
        without.push_back(graph.prior_factors(values))
        for k in range(len(graph)):
            without.push_back(graph.motion_factors(k, gauss_markov=False))
        assert builtin.size() - without.size() == len(custom)
        assert np.isclose(builtin.error(values) - without.error(values), custom.sum(), rtol=1e-9)
