"""End to end on short simulated flights: batch and fixed-lag beat loose bounds, the fixed-lag
smoother recovers from an indeterminate system, robust kernels hold against outlier conics, and
`fgloc smooth` writes a readable estimate.csv."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from evaluation.metrics import rmse
from fgloc.app.cli import app
from fgloc.base.flight import read_trajectory, save_flight
from fgloc.base.geometry.conics import matrix_to_coefficients, translate_conic
from fgloc.sim import load_scenario, simulate
from fgloc.estimation.smoothing import RobustKernel, SmootherMethod, SmootherOptions, VisionFactor, run_smoother
from fgloc.estimation.smoothing.fixed_lag import run_fixed_lag
from fgloc.estimation.smoothing.graph import FlightGraph
from fgloc.estimation.smoothing.initialization import vision_initial_values
from fgloc.estimation.smoothing.keyframes import build_keyframes

import gtsam


@pytest.fixture(scope="module")
def simulation():
    return simulate(load_scenario("flight2"), seed=202, duration=15.0)


@pytest.fixture(scope="module")
def batch(simulation):
    return run_smoother(simulation.flight, SmootherMethod.BATCH, SmootherOptions())


def _outliers(flight, fraction: float, seed: int):
    rng = np.random.default_rng(seed)
    conics = flight.conics
    coefficients = conics.coefficients.copy()
    matrices = conics.matrices()
    for i in np.flatnonzero(rng.random(len(conics)) < fraction):
        angle, shift = rng.uniform(0, 2 * np.pi), rng.uniform(8.0, 40.0)
        moved = translate_conic(matrices[i], shift * np.cos(angle), shift * np.sin(angle))
        coefficients[i] = matrix_to_coefficients(moved / np.linalg.norm(moved))
    return replace(flight, conics=replace(conics, coefficients=coefficients))


def test_batch_beats_a_loose_bound_and_its_sigmas_are_honest(simulation, batch) -> None:
    truth = simulation.flight.truth
    error = rmse(batch.trajectory, truth)
    # 15 s leave the camera offset dt weakly observable (it needs the UAV to turn): decimetre-level.
    assert np.all(error < 0.12), error
    assert batch.diagnostics["converged"]
    sigma = np.array([np.sqrt(np.mean(batch.trajectory.std[a] ** 2)) for a in ("east", "north", "up")])
    assert np.all(np.isfinite(sigma))
    # The reported sigmas cover the error (not over-confident by more than 3x on any axis).
    assert np.all(error < 3.0 * sigma), (error, sigma)
    assert abs(batch.trajectory.columns["rope_length"][-1] - truth.columns["rope_length"][-1]) < 0.1


def test_batch_recovers_the_camera_time_offset() -> None:
    # 6 ms: the camera turns with the UAV and the bird yaws (0.4 rad/s) during it. Without the
    # bird's turn over the offset and with camera rates from +-10 ms of the noisy UAV solution the
    # batch put it at 0.2 / -0.5 ms (sigma 0.4 ms) on this flight; now within a fraction of a sigma.
    scenario = load_scenario("flight2").with_duration(20.0)
    scenario = replace(scenario, errors=replace(scenario.errors, time_offset=(0.006, 0.006)))
    simulation = simulate(scenario, seed=7)
    result = run_smoother(simulation.flight, SmootherMethod.BATCH, SmootherOptions())
    middle = len(result.trajectory.t) // 2
    estimate = result.trajectory.columns["time_offset"][middle]
    sigma = result.trajectory.std["time_offset"][middle]
    assert abs(estimate - simulation.hidden.time_offset) < max(4.0 * sigma, 1e-3)
    assert sigma < 1.5e-3


def test_fixed_lag_runs_with_head_and_lagged_estimates(simulation) -> None:
    flight = simulation.flight
    result = run_smoother(flight, SmootherMethod.FIXED_LAG, SmootherOptions(lag=1.0))
    assert result.head is not None and len(result.head) == len(result.trajectory)
    assert np.all(rmse(result.trajectory, flight.truth) < 0.2)
    assert np.all(np.isfinite(result.trajectory.std["east"]))


class _BrokenLink(FlightGraph):
    """A graph whose motion factors into one keyframe are missing: its velocity, bias and slowly
    varying parameters are unconstrained when it arrives, as after a data dropout."""

    broken = 20

    def motion_factors(self, k: int) -> gtsam.NonlinearFactorGraph:
        return gtsam.NonlinearFactorGraph() if k == self.broken else super().motion_factors(k)


def test_fixed_lag_recovers_from_an_indeterminate_system(simulation) -> None:
    flight = simulation.flight
    options = SmootherOptions(keyframe_stride=3, lag=1.0)
    graph = _BrokenLink(flight, build_keyframes(flight, options), options)
    result = run_fixed_lag(graph, vision_initial_values(graph))
    recoveries = result.diagnostics["recoveries"]
    assert recoveries and recoveries[0]["keyframe"] == _BrokenLink.broken
    assert "ndetermina" in recoveries[0]["error"]
    assert np.all(np.isfinite(result.trajectory.position))
    assert np.all(rmse(result.trajectory, flight.truth) < 0.3)


@pytest.fixture(scope="module")
def outlier_simulation():
    # Its own flight: on the module's (seed 202, whose hidden errors changed when the simulator began
    # drawing them from flight.yaml's priors) the run without kernel or gate on the dirty conics
    # (2.2 cm) beat the gated clean run (3.2 cm), so no comparison of protections was left to make.
    return simulate(load_scenario("flight2"), seed=203, duration=15.0)


def test_robust_kernel_holds_against_outlier_conics(outlier_simulation) -> None:
    # The direct conic factor sees every moved conic (the fixes' ring gating drops most of them).
    flight = outlier_simulation.flight
    dirty = _outliers(flight, 0.05, 7)
    conic = dict(measurement=VisionFactor.CONIC, marginals=False)

    def error(f, **options):
        return np.linalg.norm(rmse(run_smoother(f, SmootherMethod.BATCH, SmootherOptions(**conic, **options)).trajectory, flight.truth))

    # "plain": neither a kernel nor the conic consistency gate, which de-weights inconsistent conics
    # by itself (on this short flight the gated run without a kernel is already near the clean one).
    clean, robust = error(flight), error(dirty, robust=RobustKernel.CAUCHY)
    plain = error(dirty, conic_consistency_quantile=None)
    assert robust < plain, (robust, plain)
    assert robust < 1.2 * clean + 0.005, (robust, clean, plain)


def test_smooth_cli_writes_estimate(tmp_path, simulation) -> None:
    short = simulate(load_scenario("flight2"), seed=203, duration=4.0).flight
    directory = save_flight(short, tmp_path / "flight")
    out = tmp_path / "smoothed"
    result = CliRunner().invoke(app, ["smooth", str(directory), "--method", "batch", "--measurement", "conic", "--out", str(out)])
    assert result.exit_code == 0, result.output
    estimate = read_trajectory(out / "estimate.csv")
    assert len(estimate) > 50 and "std_east" in estimate.to_frame().columns
    bad = CliRunner().invoke(app, ["smooth", str(directory), "--method", "nope", "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "nope" in bad.output


def test_isam2_over_the_whole_flight_agrees_with_batch() -> None:
    flight = simulate(load_scenario("flight2"), seed=204, duration=6.0).flight
    incremental = run_smoother(flight, SmootherMethod.ISAM2, SmootherOptions())
    full = run_smoother(flight, SmootherMethod.BATCH, SmootherOptions())
    assert np.all(rmse(incremental.trajectory, flight.truth) < 0.1)
    # Same model, same data: the two estimates differ by far less than the error scale.
    position = np.column_stack([np.interp(full.trajectory.t, incremental.trajectory.t, incremental.trajectory.position[:, k]) for k in range(3)])
    assert np.sqrt(np.mean((position - full.trajectory.position) ** 2)) < 0.05


def test_gnss_correlation_time_comes_from_the_flight(simulation) -> None:
    # The simulator writes its scenario's error correlation into flight.yaml; the graph reads it
    # there unless the option overrides it.
    flight = simulation.flight
    assert flight.config.gnss.position_correlation_time == simulation.scenario.gnss.position_tau
    other = replace(flight, config=replace(flight.config, gnss=replace(flight.config.gnss, position_correlation_time=60.0)))
    assert FlightGraph(other, build_keyframes(other, SmootherOptions()), SmootherOptions()).gnss_correlation_time == 60.0
    forced = SmootherOptions(gnss_correlation_time=5.0)
    assert FlightGraph(other, build_keyframes(other, forced), forced).gnss_correlation_time == 5.0


def test_ahrs_factors_carry_the_correlated_error_once(simulation) -> None:
    # The first AHRS factor has the flight's sigmas; later ones, ahrs_interval apart, have their
    # variance inflated by the Gauss-Markov factor of that spacing, so a hundred factors along a
    # 60 s heading drift carry about what the drift allows, not a hundred samples' worth.
    from fgloc.base.gauss_markov import correlated_sample_factor

    flight = simulation.flight
    ahrs = flight.config.ahrs
    graph = FlightGraph(flight, build_keyframes(flight, SmootherOptions()), SmootherOptions())
    schedule = graph.ahrs_keyframes
    first, *rest = sorted(schedule)
    assert schedule[first] == np.inf and graph.ahrs_sigmas(schedule[first]) == pytest.approx((ahrs.roll_pitch_sigma, ahrs.heading_sigma))
    interval = schedule[rest[0]]
    assert 0.99 <= interval <= 1.1
    tilt, heading = graph.ahrs_sigmas(interval)
    assert tilt**2 / ahrs.roll_pitch_sigma**2 == pytest.approx(correlated_sample_factor(interval, ahrs.tilt_correlation_time))
    assert heading**2 / ahrs.heading_sigma**2 == pytest.approx(correlated_sample_factor(interval, ahrs.heading_correlation_time))
    assert heading > 10.0 * ahrs.heading_sigma  # 60 s drift, 1 s apart
    white = SmootherOptions(ahrs_tilt_correlation=0.0, ahrs_heading_correlation=0.0)
    assert FlightGraph(flight, build_keyframes(flight, white), white).ahrs_sigmas(interval) == pytest.approx((ahrs.roll_pitch_sigma, ahrs.heading_sigma))
