"""Flight planning (issue 19): the calibration manoeuvre, the information of a planned flight (the
forward parameter covariances, weakest directions, sliding windows, excitation) and ``fgloc plan``."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fgloc.app.cli import EXIT_ERROR, app
from fgloc.app.plan import PlanOptions, plan_scenario, tuned_manoeuvre, with_manoeuvre
from fgloc.base.errors import SimulationError
from fgloc.estimation.smoothing import SmootherOptions
from fgloc.estimation.smoothing.api import cramer_rao_bound, cramer_rao_information
from fgloc.estimation.smoothing.observability import (
    direction_label,
    forward_parameter_covariances,
    rope_direction_spread,
    window_information,
)
from fgloc.sim import simulate
from fgloc.sim.paths import Manoeuvre, ManoeuvreKind, build_path
from fgloc.sim.scenarios import BUILTIN, scenario_from_dict


@given(st.integers(1, 4), st.floats(20.0, 80.0), st.floats(3.0, 12.0))
def test_manoeuvre_legs_end_on_the_initial_heading(repeats, angle, radius):
    for kind in (ManoeuvreKind.ZIGZAG, ManoeuvreKind.FIGURE_EIGHT):
        m = Manoeuvre(kind=kind, radius=radius, angle_deg=angle, repeats=repeats)
        legs = m.legs(30.0)
        assert abs(sum(leg.angle for leg in legs)) < 1e-9  # the survey starts where it would have
        assert m.arc_length() == pytest.approx(sum(abs(leg.angle) * leg.radius for leg in legs))
    assert Manoeuvre().legs(30.0) == [] and Manoeuvre().nominal_duration() == 0.0


def test_tuned_manoeuvre_reverses_once_per_pendulum_period():
    period = 2 * math.pi * math.sqrt(7.0 / 9.80665)
    zig = tuned_manoeuvre(ManoeuvreKind.ZIGZAG, 4.0, 1, 7.0)
    assert 4 * math.radians(zig.angle_deg) * zig.radius / zig.speed == pytest.approx(period)
    eight = tuned_manoeuvre(ManoeuvreKind.FIGURE_EIGHT, 4.0, 1, 7.0)
    assert 2 * math.pi * eight.radius / eight.speed == pytest.approx(period)


def test_manoeuvre_is_flown_before_the_path():
    scenario, end = with_manoeuvre(BUILTIN["flight2"], tuned_manoeuvre(ManoeuvreKind.ZIGZAG, 4.0, 1, 7.0), 10.0)
    assert scenario.duration == pytest.approx(10.0 + end) and end > scenario.path.hover
    rng = np.random.default_rng(0)
    plain = build_path(BUILTIN["flight2"].path, 40.0, np.random.default_rng(0), np.zeros(3))
    flown = build_path(scenario.path, 40.0, rng, np.zeros(3))
    t = np.linspace(scenario.path.hover + 1.0, end - 1.0, 50)
    heading = np.unwrap(flown.heading(t))
    assert np.ptp(heading) > math.radians(30.0)  # it turns both ways (the corner smoothing rounds the +-60 deg)
    assert np.ptp(np.unwrap(plain.heading(t))) < np.ptp(heading)


def test_manoeuvre_from_yaml_and_bad_keys():
    scenario = scenario_from_dict({"base": "flight2", "path": {"manoeuvre": {"kind": "figure-eight", "radius": 5.0, "repeats": 2}}})
    assert scenario.path.manoeuvre.kind is ManoeuvreKind.FIGURE_EIGHT and scenario.path.manoeuvre.repeats == 2
    with pytest.raises(SimulationError, match="path.manoeuvre.kind"):
        scenario_from_dict({"path": {"manoeuvre": {"kind": "loop"}}})


def test_direction_label_names_the_dominant_components():
    names = ("l", "dt_x", "dt_y", "dt_z")
    assert direction_label(np.array([0.7, 0.01, 0.0, -0.71]), names) == "l - dt_z"
    assert direction_label(np.array([-0.7, 0.0, 0.0, 0.71]), names) == "l - dt_z"  # sign of the whole vector is free
    assert direction_label(np.array([0.0, 0.0, 1.0, 0.1]), names) == "dt_y"


@pytest.fixture(scope="module")
def short_flight():
    return simulate("flight2", seed=4, duration=6.0).flight


@pytest.fixture(scope="module")
def information(short_flight):
    return cramer_rao_information(short_flight, SmootherOptions())


def test_information_is_the_bound(short_flight, information):
    info, graph, values = information
    bound = cramer_rao_bound(short_flight)
    for name in ("east", "up", "rope_length", "dt_z"):
        np.testing.assert_allclose(info.bound.std[name], bound.std[name], rtol=1e-6)
    sigma = np.sqrt(np.diag(info.covariance))
    assert sigma[info.names.index("l")] == pytest.approx(bound.std["rope_length"][-1], rel=1e-6)
    assert sigma[info.names.index("dt_z")] == pytest.approx(bound.std["dt_z"][-1], rel=1e-6)


def test_forward_covariances_end_at_the_bound_and_shrink(information):
    info, graph, values = information
    times = np.array([kf.t for kf in graph.keyframes])
    forward = forward_parameter_covariances(graph, values, np.array([times[0], times[len(times) // 2], times[-1]]))
    np.testing.assert_allclose(forward[-1], info.covariance, rtol=1e-5, atol=1e-12)
    sigma = np.sqrt(np.diagonal(forward, axis1=1, axis2=2))
    assert np.all(sigma[0] <= info.prior * (1 + 1e-6))  # never worse than the prior
    assert np.all(np.diff(sigma, axis=0) <= 1e-9)  # more flight, no less knowledge


def test_forward_covariance_matches_the_bound_of_the_cut_flight(short_flight, information):
    """The forward covariance at t is the bound of the flight flown up to t (cut there)."""
    from fgloc.base.flight import ImuSeries

    info, graph, values = information
    t_cut = 3.0
    forward = forward_parameter_covariances(graph, values, np.array([t_cut]))[0]
    f = short_flight
    keep = f.imu.t <= t_cut + 1e-9
    imu = ImuSeries(f.imu.t[keep], f.imu.gyro[keep], f.imu.accel[keep])
    cut = replace(f, imu=imu)
    cut_info, _, _ = cramer_rao_information(cut, SmootherOptions())
    i = info.names.index("dt_z")
    # The cut flight also loses the frames after its last keyframe and the IMU link past it: the same graph.
    assert math.sqrt(forward[i, i]) == pytest.approx(math.sqrt(cut_info.covariance[i, i]), rel=0.02)


def test_weakest_direction_of_a_gentle_flight_is_dt_z(information):
    """Vision and the rope pin l + dt_z; on 6 s of gentle flight2 dt_z itself stays near its prior.
    The markers' common z (seen only as l - tf_z) is as weak: the two weakest directions, a near tie
    whose order and labels the walks' floor may swap, lie in the z parameters."""
    info, _, _ = information
    metre = [info.names[i] for i in info.metre_index]
    z = [metre.index(name) for name in metre if name in ("l", "dt_z") or (name.startswith("tf") and name.endswith("_z"))]
    for direction in info.weakest_directions(2):
        v = direction.vector / np.linalg.norm(direction.vector)
        assert np.sum(v[z] ** 2) > 0.8, direction.label
        assert direction.ratio > 0.5
    i = info.names.index("dt_z")
    assert math.sqrt(info.covariance[i, i]) / info.prior[i] > 0.5
    names = info.names
    l, z = names.index("l"), names.index("dt_z")
    correlation = info.covariance[l, z] / np.sqrt(info.covariance[l, l] * info.covariance[z, z])
    assert correlation < -0.5  # what vision knows is their sum


def test_windows_rank_and_condition(information):
    info, graph, values = information
    windows = window_information(graph, values, 2.0)
    assert len(windows) == 2
    for w in windows:
        assert w.rank <= len(w.eigenvalues) and w.condition >= 1.0
        assert np.all(np.diff(w.eigenvalues) <= 0)
        assert w.determined < len(w.eigenvalues)  # 2 s alone cannot beat the priors on every direction


def test_rope_direction_spread(short_flight):
    truth = short_flight.truth
    spread = rope_direction_spread(short_flight, truth)
    assert 0.0 < spread < 30.0
    assert rope_direction_spread(short_flight, truth, t_start=1.0, t_end=1.05) == pytest.approx(0.0, abs=0.5)


def test_plan_cli_writes_the_plan(tmp_path):
    out = tmp_path / "plan"
    result = CliRunner().invoke(app, ["plan", "flight2", "--duration", "4", "--window", "2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out / "plan.csv")
    assert list(table.columns) == ["t", "sigma_east", "sigma_north", "sigma_up", "sigma_rope_length", "sigma_dt_x", "sigma_dt_y",
                                   "sigma_dt_z", "sigma_time_offset"]
    assert np.all(np.isfinite(table.to_numpy())) and len(table) == 4
    summary = json.loads((out / "plan.json").read_text())
    assert summary["weakest_directions"][0]["label"] and len(summary["windows"]) == 1
    assert (out / "plan.png").stat().st_size > 0 and "Weakest directions" in (out / "plan.md").read_text()
    again = CliRunner().invoke(app, ["plan", "flight2", "--duration", "4", "--out", str(out)])
    assert again.exit_code == EXIT_ERROR and "not empty" in again.output


def test_plan_cli_refuses_bad_input(tmp_path):
    bad = CliRunner().invoke(app, ["plan", "flight2", "--manoeuvre", "loop", "--out", str(tmp_path / "x")])
    assert bad.exit_code == EXIT_ERROR and "--manoeuvre" in bad.output
    missing = CliRunner().invoke(app, ["plan", "no-such-scenario.yaml", "--out", str(tmp_path / "y")])
    assert missing.exit_code == EXIT_ERROR and "unknown scenario" in missing.output
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_manoeuvre_excites_the_rope_and_separates_l_from_dt_z():
    gentle = plan_scenario("flight2", PlanOptions(duration=8.0, seed=3, window=4.0))
    manoeuvre = tuned_manoeuvre(ManoeuvreKind.ZIGZAG, 4.0, 1, 7.0)
    excited = plan_scenario("flight2", PlanOptions(duration=2.0, seed=3, window=4.0, manoeuvre=manoeuvre))
    assert excited.spread_deg > gentle.spread_deg
    assert excited.final()["sigma_dt_z"] < gentle.final()["sigma_dt_z"]


def test_plan_of_a_flight_directory_already_flown(short_flight, tmp_path):
    """A flown flight with a truth is planned at its truth: the same information as the bound."""
    from fgloc.app.plan import plan_directory
    from fgloc.base.flight import save_flight

    save_flight(short_flight, tmp_path / "flown")
    plan = plan_directory(tmp_path / "flown", PlanOptions(window=2.0))
    bound = cramer_rao_bound(short_flight)
    assert plan.final()["sigma_dt_z"] == pytest.approx(bound.std["dt_z"][-1], rel=1e-3)
    assert plan.manoeuvre_end == 0.0 and plan.spread_survey_deg is None


# --- the wobble manoeuvre and the rope-length floor (seventh session) ---------------------------


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 12), st.floats(0.05, 0.6), st.floats(1.0, 3.0))
def test_wobble_offset_circles_under_its_envelope(repeats, radius, period):
    m = Manoeuvre(kind=ManoeuvreKind.WOBBLE, radius=radius, period=period, repeats=repeats)
    total = m.nominal_duration()
    assert total == pytest.approx(repeats * period) and m.legs(30.0) == []  # flown in the hover, no legs
    tau = np.linspace(-1.0, total + 1.0, 4001)
    offset = m.wobble_offset(tau)
    assert np.all(offset[(tau <= 0) | (tau >= total)] == 0.0) and np.all(offset[:, 2] == 0.0)
    assert np.max(np.linalg.norm(offset, axis=1)) == pytest.approx(radius, rel=1e-3)  # the envelope peaks at 1
    # Smooth at its ends: the sin^4 envelope makes the offset vanish with its first derivatives.
    h = tau[1] - tau[0]
    velocity = np.gradient(offset, h, axis=0)
    start = np.abs(tau - 0.02 * total).argmin()
    assert np.linalg.norm(velocity[start]) < 1e-3 * radius * 2 * math.pi / period * 100
    assert np.all(Manoeuvre(kind=ManoeuvreKind.ZIGZAG).wobble_offset(tau) == 0.0)


def test_wobble_tilts_the_uav_by_its_bank_and_holds_the_heading():
    from fgloc.app.plan import wobble_manoeuvre

    m = wobble_manoeuvre(15.0, 2.0, 6)
    assert m.bank_deg() == pytest.approx(15.0)
    spec = replace(BUILTIN["flight2"].path, manoeuvre=m)
    path = build_path(spec, 30.0, np.random.default_rng(0), np.zeros(3))
    plain = build_path(BUILTIN["flight2"].path, 30.0, np.random.default_rng(0), np.zeros(3))
    hover, end = spec.hover, spec.hover + m.nominal_duration()
    t = np.linspace(hover + 0.4 * m.nominal_duration(), hover + 0.6 * m.nominal_duration(), 200)
    # Near full amplitude the tilt is the circle's acceleration (the small drag of its speed aside).
    assert np.max(np.degrees(path.bank_angles(t))) == pytest.approx(15.0, abs=1.5)
    assert np.ptp(path.heading(t)) < 1e-3
    # The wobble is added to the hover and the survey starts after it: the plain path delayed by the
    # wobble's length, plus the circles (to the quintic spline's interpolation of the 10 Hz samples).
    later = np.linspace(hover, end + 10.0, 400)
    expected = plain.position(later - m.nominal_duration()) + m.wobble_offset(later - hover)
    np.testing.assert_allclose(path.position(later), expected, atol=2e-3 * m.radius)


def test_bird_hangs_along_its_rope(short_flight):
    """The premise of the rope-length floor: the bird's z axis is the rope's direction, so l and the
    markers' z move the markers alike."""
    from fgloc.base.geometry.so3 import quaternion_to_matrix
    from fgloc.estimation.measurements import attach_point

    f = short_flight
    truth = f.truth
    t = truth.t[(truth.t > f.master.t[0]) & (truth.t < f.master.t[-1])][::50]
    state = truth.at(t)
    R_GB, p_B = f.master.interpolate(t)  # the measured UAV: its GNSS/INS error shifts the attach point by ~1.5 cm
    rope = state.position - attach_point(f.config, R_GB, p_B)
    rope /= np.linalg.norm(rope, axis=1, keepdims=True)
    z_L = quaternion_to_matrix(state.quaternion)[:, :, 2]
    angle = np.degrees(np.arccos(np.clip(np.sum(-rope * z_L, axis=1), -1, 1)))
    assert np.max(angle) < 0.5


def test_rope_length_floor_and_the_search_stops_there():
    from fgloc.app.plan import size_manoeuvre
    from fgloc.estimation.smoothing.observability import Information

    names = ("l", "dt_x", "dt_y", "dt_z", "t_F", "tf1_x", "tf1_y", "tf1_z", "tf2_x", "tf2_y", "tf2_z")
    prior = np.array([0.03, 0.02, 0.02, 0.02, 0.02, 0.01, 0.01, 0.01, 0.01, 0.01, 0.004])
    info = Information(bound=None, names=names, covariance=np.diag(prior**2), prior=prior)
    assert info.rope_length_floor() == pytest.approx(1.0 / math.sqrt(1 / 0.03**2 + 1 / 0.01**2 + 1 / 0.004**2))
    chosen, trials = size_manoeuvre("flight2", ManoeuvreKind.WOBBLE, target_sigma=0.005, tail=1.0, seed=3, banks=(10.0,),
                                    wobble_step=2, options=PlanOptions(window=2.0))
    floor = 1.0 / math.sqrt(1 / 0.03**2 + 2 / 0.01**2)  # flight2's priors: rope 3 cm, markers 1 cm
    assert chosen is None and len(trials) == 1 and trials[0].rope_floor == pytest.approx(floor, rel=1e-6)
    assert trials[0].sigma_rope_length > 0.9 * floor


def test_gnss_position_errors_are_the_simulators_draw():
    """What a seed drew for the UAV's GNSS/INS position, without simulating (bench_planning compares
    it with the plan's assumption): the same as the simulated flight's measured minus true UAV."""
    from fgloc.sim import gnss_position_errors

    sim = simulate("flight2", seed=7, duration=2.0)
    master = sim.flight.master
    _, p_true = sim.world.uav.interpolate(master.t)
    t, error = gnss_position_errors("flight2", seed=7, duration=2.0)
    np.testing.assert_array_equal(t, master.t)
    np.testing.assert_allclose(error, master.position - p_true, atol=1e-9)
    assert not np.allclose(gnss_position_errors("flight2", seed=8, duration=2.0)[1], error)
