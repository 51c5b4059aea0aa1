"""``fgloc export --at``: the estimate at a magnetometer's 1 kHz sample times. At the estimator's own
times the values are its rows; between them the interpolation follows the motion; the sigmas are
as consistent with the errors as the estimator's own (z-scores at the truth's times, which the
estimator never saw); in a vision outage they are flagged and never below the smaller neighbour's;
outside the estimate there is no value; the lever arm moves the point and widens its sigma."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from evaluation.faults import copy_flight, vision_outage
from fgloc.app.cli import app
from fgloc.app.pipeline import vision_outages
from fgloc.base.flight import Interpolation, load_flight, read_trajectory
from fgloc.base.flight.survey import SampleStatus, samples_at
from fgloc.base.geometry import so3

runner = CliRunner()
AXES = ("east", "north", "up")
OUTAGE = 3.0  # s of vision removed mid-flight


def fgloc(*args) -> str:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def outage_run(clean: Path, tmp_path_factory) -> tuple[Path, Path]:
    """The shared clean flight with a 3 s vision outage, and the UKF's estimate of it."""
    base = tmp_path_factory.mktemp("at")
    flight = base / "flight"
    copy_flight(clean, flight)
    vision_outage(OUTAGE)(flight, np.random.default_rng(0))
    fgloc("filter", flight, "--out", base / "ukf")
    return flight, base / "ukf"


def magnetometer_times(path: Path, start: float, end: float, rate: float = 1000.0) -> np.ndarray:
    t = np.arange(start, end, 1.0 / rate)
    pd.DataFrame({"t": t, "bx": np.zeros_like(t)}).to_csv(path, index=False, float_format="%.6f")
    return np.round(t, 6)


def test_values_at_own_times_are_the_rows(outage_run, tmp_path: Path) -> None:
    flight, ukf = outage_run
    estimate = read_trajectory(ukf / "estimate.csv")
    pd.DataFrame({"t": estimate.t}).to_csv(tmp_path / "own.csv", index=False, float_format="%.17g")
    fgloc("export", ukf, "--format", "csv", "--at", tmp_path / "own.csv", "--flight", flight, "--out", tmp_path / "own_out.csv")
    table = pd.read_csv(tmp_path / "own_out.csv")
    assert list(table.columns[:8]) == ["t", "east", "north", "up", "qw", "qx", "qy", "qz"]
    np.testing.assert_allclose(table[list(AXES)], estimate.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(table[["qw", "qx", "qy", "qz"]], estimate.quaternion, rtol=0, atol=1e-9)
    for axis in AXES:
        np.testing.assert_allclose(table[f"std_{axis}"], estimate.std[axis], rtol=1e-9, atol=0)
    samples = samples_at(estimate, estimate.t)  # in memory: bit for bit
    np.testing.assert_array_equal(samples.trajectory.position, estimate.position)
    np.testing.assert_array_equal(samples.trajectory.quaternion, estimate.quaternion)


def test_one_khz_flags_outages_and_outside_and_keeps_sigmas_up(outage_run, tmp_path: Path) -> None:
    flight, ukf = outage_run
    estimate = read_trajectory(ukf / "estimate.csv")
    t = magnetometer_times(tmp_path / "mag.csv", estimate.t[0] - 0.5, estimate.t[-1] + 0.5)
    output = fgloc("export", ukf, "--format", "csv", "--at", tmp_path / "mag.csv", "--flight", flight, "--out", tmp_path / "mag_out.csv")
    assert "vision_outage" in output
    table = pd.read_csv(tmp_path / "mag_out.csv")
    np.testing.assert_allclose(table["t"], t, atol=1e-9)
    outside = (t < estimate.t[0]) | (t > estimate.t[-1])
    assert np.all(table["status"][outside] == SampleStatus.OUTSIDE.value)
    assert table.loc[outside, list(AXES)].isna().all().all()
    [gap] = [g for g in vision_outages(load_flight(flight)) if g[1] - g[0] > 2.0]
    in_gap = (t > gap[0]) & (t < gap[1])
    assert np.all(table["status"][in_gap] == SampleStatus.VISION_OUTAGE.value)
    assert np.all(table["status"][~in_gap & ~outside] == SampleStatus.OK.value)
    # In the outage, no interpolated sigma falls below the smaller of its two neighbouring rows'.
    k = np.searchsorted(estimate.t, t[in_gap], side="right") - 1
    for axis in AXES:
        floor = np.minimum(estimate.std[axis][k], estimate.std[axis][k + 1])
        assert np.all(table[f"std_{axis}"].to_numpy()[in_gap] >= floor * (1 - 1e-12))
    middle = np.argmin(np.abs(t - 0.5 * sum(gap)))
    before = np.argmin(np.abs(t - gap[0] + 1.0))  # a second before the outage
    assert all(table[f"std_{a}"][middle] > table[f"std_{a}"][before] for a in ("east", "north"))


def test_sigmas_are_as_consistent_between_rows_as_at_them(outage_run) -> None:
    """z-scores of the resampled estimate against the truth at the truth's own 200 Hz times: the
    same spread as at the estimator's rows (the interpolation neither invents nor hides error)."""
    flight, ukf = outage_run
    estimate = read_trajectory(ukf / "estimate.csv")
    truth = load_flight(flight).truth
    inside = (truth.t >= estimate.t[0] + 3.0) & (truth.t <= estimate.t[-1])
    resampled = samples_at(estimate, truth.t[inside]).trajectory
    between = (resampled.position - truth.position[inside]) / np.column_stack([resampled.std[a] for a in AXES])
    rows = estimate.t >= estimate.t[0] + 3.0
    reference = truth.at(estimate.t[rows])
    own = (estimate.position[rows] - reference.position) / np.column_stack([estimate.std[a][rows] for a in AXES])
    spread_between, spread_own = np.sqrt(np.mean(between**2, axis=0)), np.sqrt(np.mean(own**2, axis=0))
    # (Whether the estimator's own sigmas are honest is its own tests' business: here the UKF's
    # North spread through the outage is about 1.5, at its rows and between them alike.)
    np.testing.assert_allclose(spread_between, spread_own, rtol=0.1)


def test_motion_interpolation_follows_the_swing() -> None:
    """The truth thinned to 10 Hz and resampled at 200 Hz: the cubic follows the pendulum to well
    under a millimetre, where chords cut it by millimetres."""
    from fgloc.sim import simulate

    truth = simulate("flight2", seed=1, duration=12.0).flight.truth
    thinned = truth.at(truth.t[::20])
    inside = truth.t <= thinned.t[-1]
    motion = thinned.at(truth.t[inside], Interpolation.MOTION)
    linear = thinned.at(truth.t[inside])
    error_motion = np.abs(motion.position - truth.position[inside]).max()
    error_linear = np.abs(linear.position - truth.position[inside]).max()
    assert error_motion < 1e-4 and error_linear > 10 * error_motion
    angle = lambda a, b: np.linalg.norm(so3.log(np.swapaxes(so3.quaternion_to_matrix(a), -1, -2) @ so3.quaternion_to_matrix(b)), axis=1)  # noqa: E731
    assert angle(motion.quaternion, truth.quaternion[inside]).max() < 0.2 * angle(linear.quaternion, truth.quaternion[inside]).max()


def test_lever_arm_moves_the_point_and_widens_its_sigma(tmp_path: Path) -> None:
    """On a batch-like estimate with rotation sigmas: p + R t at the rows, and the attitude's share
    in the variance."""
    from fgloc.base.flight import Trajectory

    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 2.0, 21)
    rotations = so3.exp(0.3 * np.column_stack([np.sin(t), np.cos(t), t]))
    quaternion = so3.matrix_to_quaternion(rotations)
    position = rng.normal(size=(21, 3))
    std = {a: np.full(21, 0.01) for a in AXES} | {a: np.full(21, 0.01) for a in ("roll", "pitch", "yaw")}
    estimate = Trajectory(t, position, quaternion, velocity=None, std=std)
    arm = np.array([0.0, 0.0, 1.0])
    samples = samples_at(estimate, t, lever_arm=arm)
    np.testing.assert_allclose(samples.trajectory.position, position + rotations @ arm, atol=1e-12)
    assert samples.lever_arm_attitude_sigma
    # A 1 m arm and 0.01 rad about the two axes across it: sqrt(0.01^2 + 0.01^2 (up to 2 axes)).
    widened = np.column_stack([samples.trajectory.std[a] for a in AXES])
    assert np.all(widened >= 0.01) and np.all(widened <= 0.01 * np.sqrt(3) + 1e-12)
    total = np.sum(widened**2, axis=1)
    np.testing.assert_allclose(total, 3 * 0.01**2 + 2 * 0.01**2, rtol=1e-9)  # |arm|^2 sigma^2 for 2 of 3 axes
    without = samples_at(Trajectory(t, position, quaternion, std={a: std[a] for a in AXES}), t, lever_arm=arm)
    assert not without.lever_arm_attitude_sigma


def test_times_file_errors_name_row_and_column(outage_run, tmp_path: Path) -> None:
    flight, ukf = outage_run
    (tmp_path / "times.csv").write_text("t\n0.5\n0.6\nsoon\n")
    result = runner.invoke(app, ["export", str(ukf), "--format", "csv", "--at", str(tmp_path / "times.csv"), "--out", str(tmp_path / "o.csv")])
    assert result.exit_code == 2 and "row 3" in result.output and "'t'" in result.output, result.output
    (tmp_path / "times2.csv").write_text("time\n0.5\n")
    result = runner.invoke(app, ["export", str(ukf), "--format", "csv", "--at", str(tmp_path / "times2.csv"), "--out", str(tmp_path / "o.csv")])
    assert result.exit_code == 2 and "required column is missing" in result.output
    assert not (tmp_path / "o.csv").exists()
