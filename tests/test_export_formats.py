"""``fgloc export`` on a simulated flight: evo reads the TUM and KITTI exports and finds the RMSE that
``fgloc evaluate`` prints; the geodetic exports round-trip through pymap3d; ``fgloc evaluate
--reference`` gives evo's numbers for every alignment; bad input gives typed errors and changes
nothing."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from evaluation import metrics
from evaluation.faults import checksums
from fgloc.app.cli import app
from fgloc.base.atomic import atomic_write_text
from fgloc.base.flight import load_flight, read_trajectory
from fgloc.base.flight.exchange import read_tum, tum_text

runner = CliRunner()
EVO_APE = shutil.which("evo_ape") or str(Path(__file__).resolve().parents[1] / ".venv" / "bin" / "evo_ape")


def fgloc(*args) -> str:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def ukf(clean: Path, tmp_path_factory) -> Path:
    """The UKF's estimate of the shared clean flight (flight2, seed 5, 20 s)."""
    out = tmp_path_factory.mktemp("export") / "ukf"
    fgloc("filter", clean, "--out", out)
    return out


def evo_stat(output: str, name: str) -> float:
    match = re.search(rf"^\s*{name}\s+([-+0-9.e]+)\s*$", output, re.MULTILINE)
    assert match, output
    return float(match.group(1))


def run_evo(*args) -> str:
    if not Path(EVO_APE).exists():
        pytest.fail("evo_ape is missing: install the test extra (pip install -e '.[test]')")
    result = subprocess.run([EVO_APE, *map(str, args)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def test_evo_ape_on_the_tum_export_equals_fgloc_evaluate(ukf: Path, clean: Path, tmp_path: Path) -> None:
    fgloc("export", ukf, "--format", "tum", "--out", tmp_path / "ukf.tum")
    estimate = read_trajectory(ukf / "estimate.csv")
    # The truth where fgloc evaluate compares with it (interpolated to the estimate's times).
    truth = load_flight(clean).truth
    atomic_write_text(tmp_path / "truth.tum", tum_text(truth.at(estimate.t)))
    fgloc("evaluate", ukf, "--truth", clean, "--json", tmp_path / "evaluate.json")
    evaluated = json.loads((tmp_path / "evaluate.json").read_text())
    output = run_evo("tum", tmp_path / "truth.tum", tmp_path / "ukf.tum")
    assert abs(evo_stat(output, "rmse") - evaluated["rmse_3d"]) < 1e-6
    assert abs(evo_stat(output, "max") - evaluated["max_3d"]) < 1e-6
    assert abs(evaluated["rmse_3d"] - metrics.rmse_3d(estimate, truth)) < 1e-12


def test_tum_and_kitti_exports_hold_the_estimate(ukf: Path, tmp_path: Path) -> None:
    from evo.tools import file_interface

    estimate = read_trajectory(ukf / "estimate.csv")
    fgloc("export", ukf, "--format", "tum", "--out", tmp_path / "e.tum")
    fgloc("export", ukf, "--format", "kitti", "--out", tmp_path / "e.kitti")
    back = read_tum(tmp_path / "e.tum")
    np.testing.assert_array_equal(back.t, estimate.t)
    np.testing.assert_allclose(back.position, estimate.position, atol=1e-12)
    np.testing.assert_allclose(back.quaternion, estimate.quaternion, atol=1e-12)
    tum = file_interface.read_tum_trajectory_file(str(tmp_path / "e.tum"))
    np.testing.assert_allclose(tum.positions_xyz, estimate.position, atol=1e-12)
    np.testing.assert_allclose(tum.orientations_quat_wxyz, estimate.quaternion, atol=1e-12)
    kitti = file_interface.read_kitti_poses_file(str(tmp_path / "e.kitti"))
    np.testing.assert_allclose(kitti.positions_xyz, estimate.position, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(kitti.orientations_quat_wxyz * estimate.quaternion, axis=1)), 1.0, atol=1e-9)


@pytest.mark.parametrize("align, flags", [("none", []), ("se3", ["-a"]), ("sim3", ["-as"])])
def test_evaluate_reference_gives_evo_numbers(ukf: Path, clean: Path, tmp_path: Path, align: str, flags: list[str]) -> None:
    """Against the truth at its own 200 Hz as an outside reference (nearest pairs within 10 ms)."""
    fgloc("export", clean / "truth.csv", "--format", "tum", "--out", tmp_path / "truth.tum")
    fgloc("export", ukf, "--format", "tum", "--out", tmp_path / "ukf.tum")
    fgloc("evaluate", ukf, "--reference", tmp_path / "truth.tum", "--align", align, "--json", tmp_path / "ref.json")
    ours = json.loads((tmp_path / "ref.json").read_text())
    output = run_evo("tum", tmp_path / "truth.tum", tmp_path / "ukf.tum", *flags)
    for name in ("rmse", "mean", "median", "std", "min", "max"):
        assert abs(ours["ape_translation_m"][name] - evo_stat(output, name)) < 1e-6, name
    assert ours["association"]["pairs"] == len(read_trajectory(ukf / "estimate.csv"))


def test_evaluate_reference_csv_with_offset_and_interpolation(ukf: Path, clean: Path, tmp_path: Path) -> None:
    """A CSV reference at the estimate's times on a clock 0.25 s ahead pairs nothing within 10 ms
    unless the offset is given; interpolated pairs against the 200 Hz truth are fgloc evaluate's
    own comparison."""
    truth = read_trajectory(clean / "truth.csv")
    estimate = read_trajectory(ukf / "estimate.csv")
    shifted = truth.at(estimate.t)
    shifted.t = shifted.t + 0.25
    shifted.to_frame().to_csv(tmp_path / "shifted.csv", index=False, float_format="%.17g")
    result = runner.invoke(app, ["evaluate", str(ukf), "--reference", str(tmp_path / "shifted.csv")])
    assert result.exit_code == 2 and "no poses within" in result.output, result.output
    fgloc("evaluate", ukf, "--reference", tmp_path / "shifted.csv", "--t-offset", "0.25", "--json", tmp_path / "offset.json")
    offset = json.loads((tmp_path / "offset.json").read_text())
    assert offset["association"]["pairs"] == len(estimate)
    assert abs(offset["ape_translation_m"]["rmse"] - metrics.rmse_3d(estimate, truth)) < 1e-9
    fgloc("evaluate", ukf, "--reference", clean / "truth.csv", "--association", "interpolate", "--json", tmp_path / "interpolated.json")
    interpolated = json.loads((tmp_path / "interpolated.json").read_text())
    assert abs(interpolated["ape_translation_m"]["rmse"] - metrics.rmse_3d(estimate, truth)) < 1e-9


def test_geodetic_exports_round_trip_through_pymap3d(ukf: Path, clean: Path, tmp_path: Path) -> None:
    import pymap3d

    origin = load_flight(clean).config.origin
    estimate = read_trajectory(ukf / "estimate.csv")
    fgloc("export", ukf, "--format", "geodetic", "--flight", clean, "--out", tmp_path / "e.csv")
    table = pd.read_csv(tmp_path / "e.csv")
    east, north, up = pymap3d.geodetic2enu(table["latitude"], table["longitude"], table["height"], origin.latitude, origin.longitude, origin.height)
    error = np.column_stack([east, north, up]) - estimate.position
    assert np.max(np.abs(error)) < 1e-3
    np.testing.assert_allclose(table[["std_east", "std_north", "std_up"]], np.column_stack([estimate.std[a] for a in ("east", "north", "up")]), rtol=1e-10)
    fgloc("export", ukf, "--format", "geojson", "--flight", clean, "--out", tmp_path / "e.geojson", "--point-interval", "2")
    features = json.loads((tmp_path / "e.geojson").read_text())["features"]
    line = np.asarray(features[0]["geometry"]["coordinates"])
    np.testing.assert_allclose(line[:, 1], table["latitude"], atol=1e-9)
    np.testing.assert_allclose(line[:, 0], table["longitude"], atol=1e-9)
    points = features[1:]
    assert len(points) == pytest.approx((estimate.t[-1] - estimate.t[0]) / 2, abs=2)
    assert all(p["properties"]["std_horizontal"] > 0 for p in points)
    fgloc("export", ukf, "--format", "kml", "--flight", clean, "--out", tmp_path / "e.kml")
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ElementTree.parse(tmp_path / "e.kml").getroot()
    coordinates = root.find(".//k:LineString/k:coordinates", ns).text.split()
    lon, lat, h = np.array([c.split(",") for c in coordinates], float).T
    east, north, up = pymap3d.geodetic2enu(lat, lon, h, origin.latitude, origin.longitude, origin.height)
    assert np.max(np.abs(np.column_stack([east, north, up]) - estimate.position)) < 1e-3
    assert len(root.findall(".//k:Point", ns)) >= 15


def test_bad_requests_are_typed_errors_and_change_nothing(ukf: Path, clean: Path, tmp_path: Path) -> None:
    before = checksums(ukf) | checksums(clean)
    cases = [
        (["export", ukf, "--format", "shapefile", "--out", tmp_path / "x"], "--format 'shapefile'"),
        (["export", ukf, "--format", "geodetic", "--out", tmp_path / "x"], "needs the flight's origin"),
        (["export", ukf, "--format", "csv", "--out", ukf / "estimate.csv", "--force"], "is the input"),
        (["export", ukf, "--format", "csv", "--out", ukf], "holds the input"),
        (["export", ukf, "--format", "csv", "--out", tmp_path], "is a folder"),
        (["export", tmp_path / "nothing", "--format", "csv", "--out", tmp_path / "x"], "no such file"),
        (["export", ukf, "--format", "csv", "--out", tmp_path / "x", "--lever-arm", "0,1"], "three numbers"),
        (["evaluate", ukf], "--reference FILE"),
        (["evaluate", ukf, "--reference", tmp_path / "bad.tum"], "row 3, column 'qy'"),
        (["evaluate", ukf, "--reference", tmp_path / "t.tum", "--align", "sim4"], "--align one of"),
    ]
    (tmp_path / "bad.tum").write_text("# comment\n0 1 2 3 0 0 0 1\n1 1 2 3 0 zero 0 1\n")
    (tmp_path / "t.tum").write_text("0 1 2 3 0 0 0 1\n")
    for args, message in cases:
        result = runner.invoke(app, [str(a) for a in args])
        assert result.exit_code == 2, (args, result.output)
        assert message in " ".join(result.output.split()), (args, result.output)
    (tmp_path / "exists.csv").write_text("keep me\n")
    result = runner.invoke(app, ["export", str(ukf), "--format", "csv", "--out", str(tmp_path / "exists.csv")])
    assert result.exit_code == 2 and "exists" in result.output
    assert (tmp_path / "exists.csv").read_text() == "keep me\n"
    assert checksums(ukf) | checksums(clean) == before


def test_export_from_a_comparison_folder_picks_the_method_and_its_flight(ukf: Path, clean: Path, tmp_path: Path) -> None:
    comparison = tmp_path / "report"
    (comparison / "ukf").mkdir(parents=True)
    shutil.copy(ukf / "estimate.csv", comparison / "ukf" / "estimate.csv")
    (comparison / "summary.json").write_text(json.dumps({"flight": str(clean), "runs": [{"name": "ukf"}, {"name": "batch"}]}))
    result = runner.invoke(app, ["export", str(comparison), "--format", "geodetic", "--out", str(tmp_path / "x.csv")])
    assert result.exit_code == 2 and "--method" in result.output and "ukf" in result.output
    fgloc("export", comparison, "--method", "ukf", "--format", "geodetic", "--out", tmp_path / "g.csv")  # the flight from summary.json
    assert len(pd.read_csv(tmp_path / "g.csv")) == len(read_trajectory(ukf / "estimate.csv"))
