"""`fgloc import`: a simulated flight written into raw formats by their real writers (geodetic CSV
with degrees, Euler angles and GPS time; ROS 1 and 2 bags by rosbags; MP4 chapters by PyAV with a
non-zero start time; a PX4 ULog by a writer of the format's specification) and imported back equals the original within the formats' precision; bad
specs, missing topics and units that do not fit are typed errors naming where."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from fgloc.app.cli import app
from fgloc.base.errors import FlightFormatError, ImportSpecError, SourceDataError
from fgloc.base.flight import config_to_dict, load_flight
from fgloc.base.geometry.so3 import quaternion_to_matrix
from fgloc.importers.build import run_import
from fgloc.importers.spec import parse_spec
from raw_logs import write_bag, write_csv_logs, write_spec, write_template, write_ulog, write_video

DURATION = 8.0


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    from fgloc.sim import simulate

    folder = tmp_path_factory.mktemp("original")
    simulation = simulate("flight2", seed=3, duration=DURATION)
    simulation.save(folder / "flight", force=True)
    flight = load_flight(folder / "flight")
    write_template(flight, folder / "template.yaml")
    return flight, folder


def _angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between two quaternion series, precise for tiny angles (no arccos)."""
    return (Rotation.from_matrix(quaternion_to_matrix(qa)).inv() * Rotation.from_matrix(quaternion_to_matrix(qb))).magnitude()


def _assert_same(imported, flight, position_m: float, angle_rad: float, time_s: float, rate_rel: float) -> None:
    np.testing.assert_allclose(imported.master.t, flight.master.t, atol=time_s, rtol=0)
    np.testing.assert_allclose(imported.master.position, flight.master.position, atol=position_m, rtol=0)
    assert _angle(imported.master.quaternion, flight.master.quaternion).max() < angle_rad
    np.testing.assert_allclose(imported.imu.t, flight.imu.t, atol=time_s, rtol=0)
    np.testing.assert_allclose(imported.imu.gyro, flight.imu.gyro, rtol=rate_rel, atol=1e-12)
    np.testing.assert_allclose(imported.imu.accel, flight.imu.accel, rtol=rate_rel, atol=1e-12)
    np.testing.assert_allclose(imported.ahrs.t, flight.ahrs.t, atol=time_s, rtol=0)
    assert _angle(imported.ahrs.quaternion, flight.ahrs.quaternion).max() < angle_rad
    mine, theirs = config_to_dict(imported.config), config_to_dict(flight.config)
    assert {k: v for k, v in mine.items() if k != "metadata"} == {k: v for k, v in theirs.items() if k != "metadata"}


def test_csv_exports_and_gopro_chapters_round_trip(original, tmp_path):
    flight, folder = original
    csv = write_csv_logs(flight, tmp_path / "raw")
    video = write_video(flight.frames.t, [tmp_path / "raw" / "GH010042.MP4", tmp_path / "raw" / "GH020042.MP4"])
    spec = write_spec(tmp_path / "spec.yaml", folder / "template.yaml", csv, video)
    before = {p: p.read_bytes() for p in (tmp_path / "raw").iterdir()}
    result = CliRunner().invoke(app, ["import", str(spec), "--out", str(tmp_path / "flight")])
    assert result.exit_code == 0, result.output
    assert "(validated)" in " ".join(result.output.split())
    imported = load_flight(tmp_path / "flight")
    # CSV precision: 1e-11 deg (~1 um), 1e-5 m height, 1 us times, 1e-10 deg angles, 13 digits rates.
    _assert_same(imported, flight, position_m=2e-5, angle_rad=1e-9, time_s=1.5e-6, rate_rel=1e-11)
    np.testing.assert_allclose(imported.master.std["east"], flight.master.std["east"], rtol=1e-12)
    # Frame times from the container's PTS (1/90000 s ticks), chapters joined on the first one's clock.
    np.testing.assert_allclose(imported.frames.t, flight.frames.t, atol=1.2e-5, rtol=0)
    assert (tmp_path / "flight" / "video.mp4").is_file()
    from vision.video import take_inventory

    assert take_inventory(tmp_path / "flight", imported.frames).held == len(flight.frames)
    assert {p: p.read_bytes() for p in (tmp_path / "raw").iterdir()} == before  # inputs untouched


@pytest.mark.parametrize("ros1", [False, True], ids=["ros2", "ros1"])
def test_rosbag_round_trip(original, tmp_path, ros1):
    flight, folder = original
    bag = write_bag(flight, tmp_path / ("flight.bag" if ros1 else "bag2"), ros1=ros1, images=5)
    spec = write_spec(tmp_path / "spec.yaml", folder / "template.yaml", bag)
    report = run_import(spec, tmp_path / "flight")
    imported = load_flight(tmp_path / "flight")
    # Stamps in integer ns of Unix time: float64 seconds of 1.7e9 keep ~0.3 us.
    _assert_same(imported, flight, position_m=1e-6, angle_rad=1e-9, time_s=1e-6, rate_rel=1e-12)
    np.testing.assert_allclose(imported.frames.t, flight.frames.t[:5], atol=1e-6, rtol=0)
    import cv2

    for k, name in enumerate(imported.frames.file):  # the images themselves, decoded back
        image = cv2.imread(str(tmp_path / "flight" / name), cv2.IMREAD_GRAYSCALE)
        assert image.shape == (48, 64) and (image == 10 * k % 255).all()
    assert [f.rows for f in report.files] == [len(flight.master), len(flight.imu), len(flight.ahrs), 5]


def test_ulog_round_trip(original, tmp_path):
    """A PX4 ULog written from the format's specification (pyulog has no writer and no public
    sample ships with it), read by pyulog through the importer: GPS in 1e-7 deg and mm, float32
    quaternions and IMU, us timestamps since boot with the boot's GPS time from time_utc_usec."""
    flight, folder = original
    ulog = write_ulog(flight, tmp_path / "log_0_2026-12-18-10-00-00.ulg")
    spec = write_spec(tmp_path / "spec.yaml", folder / "template.yaml", ulog)
    report = run_import(spec, tmp_path / "flight")
    imported = load_flight(tmp_path / "flight")
    # 1e-7 deg is 1.1 cm of latitude (rounding: 5.6 mm); float32 quaternions (~6e-8) and rates.
    _assert_same(imported, flight, position_m=6e-3, angle_rad=3e-7, time_s=1.5e-6, rate_rel=1.2e-7)
    assert [f.rows for f in report.files[:3]] == [len(flight.master), len(flight.imu), len(flight.ahrs)]
    # A missing topic lists the log's topics, instances included; a corrupt log is named.
    ulog["ahrs"]["topic"] = "vehicle_attitude:2"
    spec = write_spec(tmp_path / "spec2.yaml", folder / "template.yaml", ulog)
    with pytest.raises(SourceDataError, match=r"has no topic 'vehicle_attitude:2' \(topics: \['sensor_combined', 'vehicle_attitude', 'vehicle_attitude:1'"):
        run_import(spec, tmp_path / "flight2")
    broken = tmp_path / "broken.ulg"
    broken.write_bytes(b"ULog\x01\x12\x35" + bytes(3))
    ulog["sources"]["px4"]["file"] = str(broken)
    spec = write_spec(tmp_path / "spec3.yaml", folder / "template.yaml", ulog)
    with pytest.raises(SourceDataError, match="broken.ulg.*cannot be read as a ULog"):
        run_import(spec, tmp_path / "flight3")


def test_missing_topic_is_named(original, tmp_path):
    flight, folder = original
    bag = write_bag(flight, tmp_path / "bag2")
    bag["imu"]["topic"] = "/bird/imu_raw"
    spec = write_spec(tmp_path / "spec.yaml", folder / "template.yaml", bag)
    with pytest.raises(SourceDataError, match=r"has no topic '/bird/imu_raw' \(topics: \['/bird/ahrs', '/bird/imu'"):
        run_import(spec, tmp_path / "flight")
    assert not (tmp_path / "flight").exists()


def test_units_that_do_not_fit_are_named(original, tmp_path):
    flight, folder = original
    csv = write_csv_logs(flight, tmp_path / "raw")
    csv["imu"]["accel"]["units"] = "m/s^2"  # the logger writes g
    spec = write_spec(tmp_path / "spec.yaml", folder / "template.yaml", csv)
    with pytest.raises(FlightFormatError, match="given in g") as error:
        run_import(spec, tmp_path / "flight")
    assert error.value.file.endswith("bird_imu.csv") and error.value.column in ("ax", "ay", "az")
    csv["imu"]["accel"]["units"] = "g"
    csv["master"]["attitude"]["units"] = "rad"  # the INS writes degrees
    spec = write_spec(tmp_path / "spec.yaml", folder / "template.yaml", csv)
    with pytest.raises(SourceDataError, match="not in rad") as error:
        run_import(spec, tmp_path / "flight")
    assert error.value.file.endswith("ins.csv") and error.value.row >= 1 and error.value.column in ("yaw", "pitch", "roll")
    csv["master"]["attitude"]["units"] = "deg"
    csv["imu"]["gyro"]["columns"] = ["gx", "gy", "gyro_z"]
    spec = write_spec(tmp_path / "spec.yaml", folder / "template.yaml", csv)
    with pytest.raises(SourceDataError, match="has no column 'gyro_z'"):
        run_import(spec, tmp_path / "flight")
    assert not (tmp_path / "flight").exists()


BASE = {"spec_version": 1, "template": "t.yaml", "sources": {"ins": {"format": "csv", "file": "ins.csv"}},
        "master": {"source": "ins", "time": {"column": "t", "base": "gps"},
                   "position": {"kind": "local", "columns": ["e", "n", "u"], "units": ["m", "m", "m"]},
                   "attitude": {"kind": "quaternion", "columns": ["qw", "qx", "qy", "qz"], "order": "wxyz", "world": "enu", "body": "rfu"}},
        "imu": {"source": "ins", "time": {"column": "t", "base": "gps"}, "body": "rfu",
                "gyro": {"columns": ["gx", "gy", "gz"], "units": "rad/s"}, "accel": {"columns": ["ax", "ay", "az"], "units": "m/s^2"}},
        "ahrs": {"source": "ins", "time": {"column": "t", "base": "gps"},
                 "attitude": {"kind": "quaternion", "columns": ["qw", "qx", "qy", "qz"], "order": "wxyz", "world": "enu", "body": "rfu"}}}


@pytest.mark.parametrize("path, value, field, message", [
    (("imu", "gyro", "units"), "g", "imu.gyro.units", "does not fit angular rate"),
    (("master", "time", "base"), "gps_week", "master.time.base", "is not one of"),
    (("master", "time", "base"), "gps_week_seconds", "master.time.week", "exactly one of week"),
    (("imu", "time", "base"), "boot", "imu.time.offset", "boot's GPS time"),
    (("imu", "source"), "bag", "imu.source", "is not declared"),
    (("ahrs", "attitude", "sequence"), "ZYZX", "ahrs.attitude.sequence", "no Euler sequence"),
    (("master", "position", "colums"), ["a"], "master.position", "unknown key"),
    (("spec_version",), 2, "spec_version", "not supported"),
])
def test_bad_spec_is_named(tmp_path, path, value, field, message):
    data = yaml.safe_load(yaml.safe_dump(BASE))
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    if path[-1] == "sequence":
        target.update({"kind": "euler", "columns": ["a", "b", "c"], "units": "deg"})
    with pytest.raises(ImportSpecError, match=message) as error:
        parse_spec(data, tmp_path / "spec.yaml")
    assert error.value.field == field and error.value.file.endswith("spec.yaml")


def test_cli_refuses_a_bad_spec_with_exit_code_2(tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_text("spec_version: 1\nsources: {}\n")
    result = CliRunner().invoke(app, ["import", str(spec), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and "field 'sources'" in " ".join(result.output.split()), result.output
