"""fgloc.app.pipeline.compare, evaluation.comparison/report and the ``fgloc compare`` CLI on a short
simulated flight: outputs, numbers against the metrics, a self-contained HTML page, atomicity."""

from __future__ import annotations

import base64
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from evaluation import metrics
from evaluation.comparison import MethodRun, evaluate_method, load_comparison
from fgloc.app.cli import app
from fgloc.base.errors import EstimationError, FlightFormatError, OutputExistsError
from fgloc.base.flight import Trajectory, load_flight, read_trajectory
from fgloc.app.pipeline import compare
from fgloc.sim import simulate

DURATION = 15.0
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def flight_dir(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("compare") / "flight"
    simulate("flight2", seed=7, duration=DURATION).save(directory)
    return directory


@pytest.fixture(scope="module")
def result(flight_dir: Path):
    """One full comparison (all three methods and the bound, each in its own process as on a long
    flight), shared by the tests below."""
    return compare(flight_dir, flight_dir.parent / "report", use_video=False, processes=True)


def test_compare_writes_report_and_estimates(result, flight_dir: Path) -> None:
    out = result.out
    for name in ("report.md", "report.html", "summary.json", "paths.png", "errors.png", "convergence.png", "runtime.png"):
        assert (out / name).is_file(), name
    names = [run.name for run in result.comparison.runs]
    assert names == ["ukf", "fixed-lag", "batch"]
    ok = {run.name for run in result.comparison.runs if run.ok}
    assert {"ukf", "batch"} <= ok, [(r.name, r.error) for r in result.comparison.runs]
    for run in result.comparison.runs:
        if run.ok:
            estimate = read_trajectory(out / run.name / "estimate.csv")
            assert len(estimate) > 10 and estimate.t[-1] - estimate.t[0] > 0.8 * DURATION
            assert {"rope_length", "dt_x", "tf1_x"} <= set(estimate.columns)
        else:  # a failed method is reported, not silently left out
            assert "\n" not in run.error and run.error[:40] in (out / "report.md").read_text()
    markdown = (out / "report.md").read_text()
    for image in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", markdown):
        assert (out / image).is_file(), image
    assert "| ukf | ME (cm) |" in markdown


def test_table_numbers_are_the_metrics(result, flight_dir: Path) -> None:
    truth = load_flight(flight_dir).truth
    for name, evaluation in result.evaluations.items():
        estimate = read_trajectory(result.out / name / "estimate.csv")
        np.testing.assert_allclose(evaluation.me, metrics.mean_absolute_error(estimate, truth), rtol=1e-9)
        np.testing.assert_allclose(evaluation.sd, metrics.error_std(estimate, truth), rtol=1e-9)
        np.testing.assert_allclose(evaluation.rmse_3d, metrics.rmse_3d(estimate, truth), rtol=1e-9)
        # Centimetre-level filtering and smoothing, as in the paper (decimetres would mean a bug).
        assert np.all(evaluation.rmse < 0.25), (name, evaluation.rmse)
        rope = next(p for p in evaluation.parameters if p.name == "rope_length")
        assert abs(rope.error) < 0.1 and rope.truth == pytest.approx(truth.columns["rope_length"][-1], abs=0.01)
    bound = result.comparison.bound
    assert bound is not None, result.comparison.bound_error
    batch = result.evaluations["batch"]
    inside = (bound.t >= batch.span[0]) & (bound.t <= batch.span[1])
    expected = np.sqrt([np.mean(bound.std[a][inside] ** 2) for a in ("east", "north", "up")])
    np.testing.assert_allclose(batch.efficiency, batch.rmse / expected, rtol=1e-9)


def page_text(page: str) -> str:
    """The page without its inline scripts (plotly.js names URLs it never loads) and image data."""
    return re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S))


def test_html_is_self_contained(result) -> None:
    page = (result.out / "report.html").read_text()
    assert not re.search(r"<script[^>]*\ssrc=", page), "every script is inline"
    text = page_text(page)
    assert "http://" not in text and "https://" not in text
    assert "<link" not in text and "url(" not in text
    sources = re.findall(r'<img[^>]*\ssrc="([^"]+)"', page)
    assert len(sources) == len(result.report.figures) >= 4
    for source in sources:
        assert source.startswith("data:image/png;base64,")
        assert base64.b64decode(source.split(",", 1)[1]).startswith(PNG_SIGNATURE)
    assert "<style>" in page and "ME (cm)" in page


def test_load_comparison_round_trip(result) -> None:
    loaded = load_comparison(result.out)
    assert [r.name for r in loaded.runs] == [r.name for r in result.comparison.runs]
    for name, evaluation in result.evaluations.items():
        again = loaded.evaluations[name]
        np.testing.assert_allclose(again.me, evaluation.me)
        np.testing.assert_allclose(again.errors.position, evaluation.errors.position)
        assert again.nees_band == pytest.approx(evaluation.nees_band)
    np.testing.assert_allclose(np.asarray(loaded.outages).reshape(-1, 2), np.asarray(result.comparison.outages).reshape(-1, 2))


def test_failed_compare_leaves_previous_output(result, flight_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    shutil.copytree(result.out, out)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    broken = tmp_path / "flight"
    shutil.copytree(flight_dir, broken)
    (broken / "conics.csv").unlink()  # no conics and no video: every method must fail
    with pytest.raises(EstimationError, match="every method failed"):
        compare(broken, out, methods=("ukf",), use_video=False)
    with pytest.raises(FlightFormatError):
        compare(tmp_path / "missing", out, methods=("ukf",))
    with pytest.raises(FlightFormatError):  # --video on a flight without video
        compare(flight_dir, out, methods=("ukf",), use_video=True)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".report")], "temporary folders left behind"


def test_foreign_output_folder_is_refused(flight_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "precious"
    out.mkdir()
    (out / "thesis.tex").write_text("keep me")
    with pytest.raises(OutputExistsError):
        compare(flight_dir, out, methods=("ukf",), use_video=False)
    assert (out / "thesis.tex").read_text() == "keep me"


def test_cli_prints_table_and_report_path(flight_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli-report"
    run = CliRunner().invoke(app, ["compare", str(flight_dir), "--out", str(out), "--methods", "ukf", "--no-video"])
    assert run.exit_code == 0, run.output
    assert f"report: {out / 'report.html'}" in run.output.replace("\n", "")
    assert "ME (cm)" in run.output and "ukf" in run.output
    assert (out / "ukf" / "estimate.csv").is_file() and (out / "report.html").is_file()
    bad = CliRunner().invoke(app, ["compare", str(tmp_path / "nothing"), "--out", str(out), "--methods", "ukf"])
    assert bad.exit_code == 2 and "error" in bad.output


def _line(t: np.ndarray, offset: np.ndarray) -> Trajectory:
    position = np.column_stack([t, 2 * t, np.full_like(t, 20.0)]) + offset
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    return Trajectory(t, position, q, columns={"rope_length": np.full_like(t, 7.0) + offset[0]},
                      std={"east": np.full_like(t, 0.1), "north": np.full_like(t, 0.1), "up": np.full_like(t, 0.1)})


def test_evaluate_method_on_a_known_offset() -> None:
    t = np.linspace(0.0, 10.0, 101)
    truth = _line(t, np.zeros(3))
    offset = np.array([0.03, -0.04, 0.0])
    evaluation = evaluate_method(MethodRun("x", _line(t, offset), 1.0), truth)
    np.testing.assert_allclose(evaluation.me, np.abs(offset), atol=1e-12)
    np.testing.assert_allclose(evaluation.sd, 0.0, atol=1e-12)
    np.testing.assert_allclose(evaluation.rmse_3d, 0.05, atol=1e-12)
    # NEES of a constant (0.03, -0.04, 0) error with 0.1 sigmas is 0.25 at every sample.
    assert evaluation.nees_mean == pytest.approx(0.25)
    assert evaluation.parameters[0].error == pytest.approx(0.03)


def test_video_route_runs_the_vision_pipeline(tmp_path: Path) -> None:
    """A flight with rendered images/ (and no conics.csv): compare extracts the conics first."""
    import cv2
    import pandas as pd

    from fgloc.sim.render import Scene, render_frame

    simulation = simulate("flight2", seed=7, duration=3.0)
    directory = simulation.save(tmp_path / "flight")
    frames = simulation.flight.frames
    rows = list(range(30, 40))  # a third of a second; the vision pipeline is the slow part
    (directory / "images").mkdir()
    scene = Scene.from_seed(7)
    files = []
    for row in rows:
        name = f"frame_{int(frames.frame[row]):05d}.png"
        assert cv2.imwrite(str(directory / "images" / name), render_frame(simulation.world, scene, float(frames.t[row])).image)
        files.append(name)
    pd.DataFrame({"frame": frames.frame[rows], "t": frames.t[rows], "file": files}).to_csv(directory / "frames.csv", index=False)
    (directory / "conics.csv").unlink()  # its frames are no longer in frames.csv
    result = compare(directory, tmp_path / "report", methods=("ukf",), use_video="auto", bound=False)
    assert result.comparison.vision["frames"] == len(rows)
    assert result.comparison.vision["conics"] >= len(rows)  # both rings of at least one marker per frame
    assert "vision pipeline" in result.comparison.conics_source
    conics = load_flight(directory).conics
    assert set(np.unique(conics.frame)) <= set(frames.frame[rows].tolist())
    assert result.comparison.run("ukf").ok


def test_compare_without_truth_reports_estimates_only(flight_dir: Path, tmp_path: Path) -> None:
    flight = tmp_path / "flight"
    shutil.copytree(flight_dir, flight)
    (flight / "truth.csv").unlink()
    result = compare(flight, tmp_path / "report", methods=("ukf",), use_video=False)
    assert result.evaluations == {} and result.comparison.bound is None
    assert "truth" in result.comparison.bound_error
    assert (result.out / "ukf" / "estimate.csv").is_file() and not (result.out / "errors.png").exists()
    for name in ("report.md", "report.html"):
        text = page_text((result.out / name).read_text()).replace(str(flight), "")  # this test's own folder is named after truth
        assert "truth" not in text.lower(), name


def test_steps_in_their_own_processes_equal_one_process(result, flight_dir: Path, tmp_path: Path) -> None:
    """``processes`` (the default on long flights, fgloc.app.isolation) only moves where the steps run: the same
    runs, evaluations, bound and fixes' check as all of them in this process, bit for bit."""
    here = compare(flight_dir, tmp_path / "here", use_video=False, processes=False)
    isolated, local = result.comparison, here.comparison
    assert [(r.name, r.ok, r.error) for r in isolated.runs] == [(r.name, r.ok, r.error) for r in local.runs]
    for a, b in zip(isolated.runs, local.runs):
        if a.ok:
            np.testing.assert_array_equal(a.estimate.position, b.estimate.position)
            assert set(a.estimate.std) == set(b.estimate.std)
            for key in a.estimate.std:
                np.testing.assert_array_equal(a.estimate.std[key], b.estimate.std[key])
    for name, evaluation in isolated.evaluations.items():
        other = local.evaluations[name]
        for field in ("me", "sd", "rmse", "efficiency", "bound_rms"):
            np.testing.assert_array_equal(getattr(evaluation, field), getattr(other, field))
        assert evaluation.nees_mean == other.nees_mean or (np.isnan(evaluation.nees_mean) and np.isnan(other.nees_mean))
    np.testing.assert_array_equal(isolated.bound.std["east"], local.bound.std["east"])
    np.testing.assert_array_equal(isolated.fix_consistency.agreement, local.fix_consistency.agreement)
    assert isolated.notes == local.notes
