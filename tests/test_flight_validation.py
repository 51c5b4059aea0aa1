"""Flight directory: round trip, atomic output, and every kind of bad input a user can hand us.

A small valid flight is built by hand (no simulator), written with ``save_flight`` and then
corrupted one way at a time; each corruption must raise :class:`FlightFormatError` whose
``file``/``row``/``column`` and message point at the culprit.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from fgloc.base.atomic import OUTPUT_MARKER, OutputKind, atomic_directory, atomic_write_text, clean_stale_temporaries, read_output_marker
from fgloc.base.errors import FlightFormatError, OutputExistsError
from fgloc.base.flight import (
    AttitudeNoise,
    AttitudeSeries,
    CameraConfig,
    ConicSeries,
    Extrinsics,
    Flight,
    FlightConfig,
    FrameIndex,
    GnssNoise,
    ImuNoise,
    ImuSeries,
    Marker,
    PoseSeries,
    Rope,
    Trajectory,
    load_flight,
    read_trajectory,
    save_flight,
    write_trajectory,
)
from fgloc.base.flight.validation import check_gyro_units
from fgloc.base.geometry import so3
from fgloc.base.geometry.camera import Camera, intrinsics_from_fov
from fgloc.base.geometry.conics import circle_to_pixel_conic, matrix_to_coefficients
from fgloc.base.geometry.frames import GeodeticOrigin

GRAVITY = np.array([0.0, 0.0, -9.80665])
DURATION = 6.0


def _body_rate(t: np.ndarray) -> np.ndarray:
    """A swinging, slowly turning bird: up to ~0.35 rad/s, i.e. ~20 deg/s, well under the 40 rad/s
    per-sample limit even when (wrongly) written in deg/s."""
    return np.column_stack([0.3 * np.sin(2 * np.pi * t / 5.0), 0.2 * np.cos(2 * np.pi * t / 4.0), 0.1 + 0 * t])


def _integrate(t: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """R_GL(t) from the body rate, R_GL(0) = I (midpoint rule; exact consistency is not needed)."""
    rotations = [np.eye(3)]
    for k in range(1, len(t)):
        omega = 0.5 * (rate[k] + rate[k - 1])
        rotations.append(rotations[-1] @ so3.exp(omega * (t[k] - t[k - 1])))
    return np.array(rotations)


def make_config() -> FlightConfig:
    K = intrinsics_from_fov(2704, 1520, np.radians(90.0))
    camera = CameraConfig(Camera(K, np.array([-0.05, 0.01, 0.0, 0.0, 0.0]), 2704, 1520), 30.0, 0.02, 0.001)
    return FlightConfig(
        origin=GeodeticOrigin(46.5, 7.25, 612.0),
        camera=camera,
        extrinsics=Extrinsics(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.1, -0.05])),
        markers=(
            Marker(1, 0.2684, 0.11, np.array([0.3, 0.0, 0.05])),
            Marker(2, 0.2684, 0.11, np.array([-0.3, 0.0, 0.05])),
        ),
        rope=Rope(7.0, np.array([0.0, 0.0, -0.1])),
        imu=ImuNoise(8.7e-5, 1.0e-6, 1.4e-4, 1.0e-5, 200.0),
        ahrs=AttitudeNoise(np.radians(0.2), np.radians(1.0), 50.0),
        gnss=GnssNoise(0.015, np.radians(0.015), np.radians(0.05), 100.0),
        metadata={"scenario": "hand-made", "seed": 7},
    )


def make_flight() -> Flight:
    """A valid 6-s flight: every file present, values physically sensible."""
    config = make_config()
    t_imu = np.arange(0.0, DURATION, 1.0 / 200.0)
    gyro = _body_rate(t_imu)
    R_GL = _integrate(t_imu, gyro)
    accel = np.einsum("nji,j->ni", R_GL, -GRAVITY)  # hanging still: a = R_LG (0 - g)
    q_GL = so3.matrix_to_quaternion(R_GL)

    t_master = np.arange(0.0, DURATION, 1.0 / 100.0)
    master_position = np.column_stack([2.0 * t_master, 0.5 * t_master, 30.0 + 0 * t_master])
    yaw = 0.05 * t_master
    q_master = np.column_stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)])
    master = PoseSeries(t_master, master_position, q_master, {"east": np.full(len(t_master), 0.015)})

    ahrs_index = np.arange(0, len(t_imu), 4)  # 50 Hz
    ahrs = AttitudeSeries(t_imu[ahrs_index], q_GL[ahrs_index])

    t_frames = np.arange(0.0, DURATION, 1.0 / 30.0)
    # Image names are relative to images/ (vision.pipeline reads directory / "images" / file).
    frames = FrameIndex(np.arange(len(t_frames)), t_frames, [f"{k:06d}.png" for k in range(len(t_frames))])

    K = config.camera.model.K
    rows = []
    for frame_number in range(0, len(t_frames), 10):
        for marker in config.markers:
            for ring, diameter in (("outer", marker.outer_diameter), ("inner", marker.inner_diameter)):
                center = np.array([marker.t_LF[0] + 0.01 * frame_number, 0.1, 7.0])
                conic = circle_to_pixel_conic(center, np.array([0.05, 0.0, -1.0]), 0.5 * diameter, K)
                rows.append((t_frames[frame_number], frame_number, marker.id, ring, matrix_to_coefficients(conic)))
    conics = ConicSeries(
        t=np.array([r[0] for r in rows]),
        frame=np.array([r[1] for r in rows]),
        marker=np.array([r[2] for r in rows]),
        ring=np.array([r[3] for r in rows]),
        coefficients=np.array([r[4] for r in rows]),
        score=np.linspace(0.5, 1.0, len(rows)),
        source=np.array(["sim"] * len(rows), dtype=object),
    )

    t_truth = t_imu[::4]
    truth = Trajectory(
        t=t_truth,
        position=np.column_stack([2.0 * t_truth, 0.5 * t_truth, 23.0 + 0 * t_truth]),
        quaternion=q_GL[::4],
        velocity=np.tile([2.0, 0.5, 0.0], (len(t_truth), 1)),
        columns={"rope_length": np.full(len(t_truth), 7.0), "dt_x": np.full(len(t_truth), 0.01)},
        std={"east": np.full(len(t_truth), 0.02), "rope_length": np.full(len(t_truth), 0.05)},
    )
    return Flight(config, master, ImuSeries(t_imu, gyro, accel), ahrs, frames, conics, truth)


@pytest.fixture(scope="module")
def pristine_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One valid flight written once; tests corrupt copies of it."""
    return save_flight(make_flight(), tmp_path_factory.mktemp("pristine") / "flight")


@pytest.fixture()
def flight_dir(pristine_dir: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(pristine_dir, tmp_path / "flight"))


# --------------------------------------------------------------------------------------------
# helpers


def _edit_csv(path: Path, edit) -> None:
    """Load a CSV as strings, let ``edit`` change the DataFrame, write it back as text."""
    frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    frame = edit(frame)
    path.write_text(frame.to_csv(index=False))


def _set_cell(path: Path, row: int, column: str, value: str) -> None:
    """Set data row ``row`` (1-based, as in the error messages) of ``column``."""

    def edit(frame: pd.DataFrame) -> pd.DataFrame:
        frame.loc[row - 1, column] = value
        return frame

    _edit_csv(path, edit)


def _edit_yaml(path: Path, edit) -> None:
    data = yaml.safe_load(path.read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def _expect(directory: Path, file: str, row: int | None, column: str | None, words: str = "") -> FlightFormatError:
    """load_flight must fail with FlightFormatError naming exactly this file, row and column."""
    with pytest.raises(FlightFormatError) as caught:
        load_flight(directory)
    error = caught.value
    message = str(error)
    assert error.file == str(directory / file), message
    assert f"file {directory / file}" in message
    assert error.row == row, message
    if row is not None:
        assert f"row {row}" in message
    assert error.column == column, message
    if column is not None:
        assert f"column {column!r}" in message
    assert words.lower() in message.lower(), message
    return error


# --------------------------------------------------------------------------------------------
# round trip


def _assert_same(a, b) -> None:
    if a is None or b is None:
        assert a is None and b is None
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype.kind in "fc" or b.dtype.kind in "fc":
            np.testing.assert_allclose(a.astype(float), b.astype(float), rtol=1e-14, atol=1e-15)
        else:
            assert a.astype(str).tolist() == b.astype(str).tolist()
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _assert_same(a[key], b[key])
    else:
        assert a == b


def _assert_records_equal(a, b, names: list[str]) -> None:
    for name in names:
        _assert_same(getattr(a, name), getattr(b, name))


def test_round_trip_equals(tmp_path: Path) -> None:
    flight = make_flight()
    loaded = load_flight(save_flight(flight, tmp_path / "flight"))
    config, other = flight.config, loaded.config
    assert other.origin == config.origin and other.metadata == config.metadata
    assert other.schema_version == config.schema_version
    _assert_records_equal(config.camera.model, other.camera.model, ["K", "distortion", "width", "height"])
    assert (other.camera.fps, other.camera.readout, other.camera.time_offset) == (
        config.camera.fps,
        config.camera.readout,
        config.camera.time_offset,
    )
    _assert_records_equal(config.extrinsics, other.extrinsics, ["R_BC", "p_BC"])
    _assert_records_equal(config.rope, other.rope, ["length", "p_BA"])
    assert other.imu == config.imu and other.ahrs == config.ahrs and other.gnss == config.gnss
    for m, n in zip(config.markers, other.markers, strict=True):
        _assert_records_equal(m, n, ["id", "outer_diameter", "inner_diameter", "t_LF"])
    _assert_records_equal(flight.master, loaded.master, ["t", "position", "quaternion", "std"])
    _assert_records_equal(flight.imu, loaded.imu, ["t", "gyro", "accel"])
    _assert_records_equal(flight.ahrs, loaded.ahrs, ["t", "quaternion"])
    _assert_records_equal(flight.frames, loaded.frames, ["frame", "t"])
    assert loaded.frames.file == flight.frames.file
    _assert_records_equal(flight.conics, loaded.conics, ["t", "frame", "marker", "ring", "coefficients", "score", "source"])
    _assert_records_equal(flight.truth, loaded.truth, ["t", "position", "quaternion", "velocity", "columns", "std"])
    # Times and raw sensor values survive bit for bit (%.17g).
    assert np.array_equal(flight.imu.t, loaded.imu.t) and np.array_equal(flight.imu.gyro, loaded.imu.gyro)
    assert loaded.directory == tmp_path / "flight"


def test_round_trip_optional_files_absent(tmp_path: Path) -> None:
    flight = make_flight()
    flight.frames = flight.conics = flight.truth = None
    loaded = load_flight(save_flight(flight, tmp_path / "flight"))
    assert loaded.frames is None and loaded.conics is None and loaded.truth is None
    assert sorted(p.name for p in (tmp_path / "flight").iterdir()) == [OUTPUT_MARKER, "ahrs.csv", "flight.yaml", "imu.csv", "master.csv"]


def test_trajectory_round_trip_without_velocity(tmp_path: Path) -> None:
    truth = make_flight().truth
    estimate = Trajectory(truth.t, truth.position, truth.quaternion, None, {"tf1_x": truth.t * 0.0 + 0.3}, {"tf1_x": truth.t * 0 + 1e-3})
    write_trajectory(tmp_path / "estimate.csv", estimate)
    loaded = read_trajectory(tmp_path / "estimate.csv")
    assert loaded.velocity is None
    _assert_records_equal(estimate, loaded, ["t", "position", "quaternion", "columns", "std"])


def test_written_files_are_readable_by_others(tmp_path: Path) -> None:
    """mkstemp/mkdtemp make private files; the published outputs get ordinary permissions."""
    directory = save_flight(make_flight(), tmp_path / "flight")
    mask = os.umask(0o022)
    os.umask(mask)
    assert (directory.stat().st_mode & 0o777) == 0o777 & ~mask
    assert ((directory / "imu.csv").stat().st_mode & 0o777) == 0o666 & ~mask


# --------------------------------------------------------------------------------------------
# atomic output


def test_atomic_directory_keeps_previous_output_when_body_raises(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("previous result")
    with pytest.raises(RuntimeError, match="crash"):
        with atomic_directory(out, OutputKind.ESTIMATE, force=True) as temporary:
            (temporary / "new.txt").write_text("half written")
            raise RuntimeError("crash")
    assert [p.name for p in out.iterdir()] == ["old.txt"]
    assert (out / "old.txt").read_text() == "previous result"
    assert [p.name for p in tmp_path.iterdir()] == ["out"], "temporary folder left behind"


def test_atomic_directory_replaces_whole_folder_on_success(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("previous result")
    with atomic_directory(out, OutputKind.ESTIMATE, force=True) as temporary:
        (temporary / "new.txt").write_text("new result")
        assert not (out / "new.txt").exists(), "output visible before the body finished"
    assert sorted(p.name for p in out.iterdir()) == [OUTPUT_MARKER, "new.txt"]
    assert read_output_marker(out) is OutputKind.ESTIMATE
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def _dead_pid() -> int:
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_stale_temporaries_of_a_killed_run_are_cleaned_and_the_previous_output_restored(tmp_path: Path) -> None:
    import json
    import socket

    out = tmp_path / "out"
    owner = json.dumps({"kind": "estimate", "pid": _dead_pid(), "host": socket.gethostname()})
    # Killed while filling its temporary folder:
    (tmp_path / ".out.abc123").mkdir()
    (tmp_path / ".out.abc123" / OUTPUT_MARKER).write_text(owner)
    (tmp_path / ".out.abc123" / "estimate.csv").write_text("half")
    # Killed between moving the previous output aside and moving the new one in:
    (tmp_path / ".out.old.def456" / "old").mkdir(parents=True)
    (tmp_path / ".out.old.def456" / OUTPUT_MARKER).write_text(owner)
    (tmp_path / ".out.old.def456" / "old" / "estimate.csv").write_text("previous result")
    # A live run's temporary folder (this process) is not touched:
    live = tmp_path / ".out.live99"
    live.mkdir()
    (live / OUTPUT_MARKER).write_text(json.dumps({"kind": "estimate", "pid": os.getpid(), "host": socket.gethostname()}))
    removed = clean_stale_temporaries(out)
    assert sorted(p.name for p in removed) == [".out.abc123", ".out.old.def456"]
    assert (out / "estimate.csv").read_text() == "previous result"
    assert live.is_dir()


def test_atomic_directory_refuses_non_empty_folder_without_force(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("keep me")
    with pytest.raises(OutputExistsError, match="not empty"):
        with atomic_directory(out, OutputKind.ESTIMATE):
            pytest.fail("body must not run")
    with pytest.raises(OutputExistsError):
        save_flight(make_flight(), out)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    # An empty folder is fine without force; a plain file is never replaced by a folder.
    (tmp_path / "empty").mkdir()
    save_flight(make_flight(), tmp_path / "empty")
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputExistsError, match="not a folder"):
        save_flight(make_flight(), tmp_path / "file", force=True)


def test_save_flight_failure_leaves_previous_flight(tmp_path: Path) -> None:
    directory = save_flight(make_flight(), tmp_path / "flight")
    before = {p.name: p.read_bytes() for p in directory.iterdir()}
    broken = make_flight()
    broken.conics.coefficients = None  # the writer fails half way through the directory
    with pytest.raises(Exception):
        save_flight(broken, directory, force=True)
    assert {p.name: p.read_bytes() for p in directory.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["flight"]


def test_atomic_write_text_failure_keeps_old_file(tmp_path: Path) -> None:
    path = tmp_path / "a.txt"
    atomic_write_text(path, "old")

    with pytest.raises(TypeError):
        atomic_write_text(path, 12345)  # type: ignore[arg-type]
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


# --------------------------------------------------------------------------------------------
# bad CSV input


@pytest.mark.parametrize("name", ["master.csv", "imu.csv", "ahrs.csv", "flight.yaml"])
def test_missing_file(flight_dir: Path, name: str) -> None:
    (flight_dir / name).unlink()
    _expect(flight_dir, name, None, None, "file is missing")


@pytest.mark.parametrize(
    "name, column",
    [("master.csv", "qz"), ("imu.csv", "gy"), ("ahrs.csv", "qw"), ("frames.csv", "frame"), ("conics.csv", "ring"), ("truth.csv", "up")],
)
def test_missing_column(flight_dir: Path, name: str, column: str) -> None:
    _edit_csv(flight_dir / name, lambda frame: frame.drop(columns=[column]))
    _expect(flight_dir, name, 0, column, "required column is missing")


@pytest.mark.parametrize(
    "name, row, column, value",
    [
        ("imu.csv", 17, "ax", "nan"),
        ("imu.csv", 3, "gz", ""),
        ("master.csv", 40, "north", "inf"),
        ("ahrs.csv", 5, "qy", "NaN"),
        ("conics.csv", 2, "d", "-inf"),
        ("truth.csv", 9, "rope_length", "nan"),
        ("master.csv", 11, "std_east", "nan"),
    ],
)
def test_non_finite_value(flight_dir: Path, name: str, row: int, column: str, value: str) -> None:
    _set_cell(flight_dir / name, row, column, value)
    _expect(flight_dir, name, row, column, "not a finite number")


@pytest.mark.parametrize(
    "name, row, column, value",
    [
        ("imu.csv", 8, "t", "0.035s"),
        ("master.csv", 2, "east", "abc"),
        ("conics.csv", 4, "score", "high"),
        ("truth.csv", 3, "qx", "0,1"),  # decimal comma
        ("frames.csv", 6, "t", "2026-12-12T10:00:00"),
    ],
)
def test_non_numeric_value(flight_dir: Path, name: str, row: int, column: str, value: str) -> None:
    _set_cell(flight_dir / name, row, column, value)
    _expect(flight_dir, name, row, column, "not a finite number")


@pytest.mark.parametrize("name, row, column", [("frames.csv", 5, "frame"), ("conics.csv", 3, "marker")])
def test_non_integer_index(flight_dir: Path, name: str, row: int, column: str) -> None:
    _set_cell(flight_dir / name, row, column, "1.5")
    _expect(flight_dir, name, row, column, "not an integer")


def test_ragged_row_names_its_row(flight_dir: Path) -> None:
    lines = (flight_dir / "ahrs.csv").read_text().splitlines()
    lines[6] += ",0.5"  # line 7 of the file = data row 6
    (flight_dir / "ahrs.csv").write_text("\n".join(lines) + "\n")
    _expect(flight_dir, "ahrs.csv", 6, None, "not a readable CSV")


def test_short_row_names_its_first_missing_cell(flight_dir: Path) -> None:
    lines = (flight_dir / "ahrs.csv").read_text().splitlines()
    lines[6] = ",".join(lines[6].split(",")[:3])  # row 6 lost qy and qz
    (flight_dir / "ahrs.csv").write_text("\n".join(lines) + "\n")
    _expect(flight_dir, "ahrs.csv", 6, "qy", "not a finite number")


def test_empty_file(flight_dir: Path) -> None:
    (flight_dir / "master.csv").write_text("")
    _expect(flight_dir, "master.csv", None, None, "not a readable CSV")
    (flight_dir / "master.csv").write_text("t,east,north,up,qw,qx,qy,qz\n")
    _expect(flight_dir, "master.csv", None, None, "no data rows")


@pytest.mark.parametrize("name, row", [("imu.csv", 100), ("master.csv", 2), ("ahrs.csv", 30), ("truth.csv", 12), ("frames.csv", 50)])
def test_time_not_increasing(flight_dir: Path, name: str, row: int) -> None:
    def edit(frame: pd.DataFrame) -> pd.DataFrame:
        frame.loc[row - 1, "t"] = frame.loc[row - 2, "t"]  # a repeated stamp
        return frame

    _edit_csv(flight_dir / name, edit)
    _expect(flight_dir, name, row, "t", "time is not increasing")


def test_time_going_backwards_in_conics(flight_dir: Path) -> None:
    """conics.csv has several rows per frame, so equal times are fine but going back is not."""
    t = pd.read_csv(flight_dir / "conics.csv")["t"].to_numpy()
    assert np.any(np.diff(t) == 0.0)  # rows of one frame share its time
    load_flight(flight_dir)
    _set_cell(flight_dir / "conics.csv", 9, "t", "-1.0")
    _expect(flight_dir, "conics.csv", 9, "t", "non-decreasing")


def test_frame_numbers_not_increasing(flight_dir: Path) -> None:
    _set_cell(flight_dir / "frames.csv", 20, "frame", "3")
    _expect(flight_dir, "frames.csv", 20, "frame", "'frame' is not increasing (18.0 in row 19, then 3.0)")


def test_unknown_marker_id(flight_dir: Path) -> None:
    _set_cell(flight_dir / "conics.csv", 6, "marker", "7")
    error = _expect(flight_dir, "conics.csv", 6, "marker", "marker id 7 is not in flight.yaml")
    assert "[1, 2]" in str(error)


def test_unknown_frame_in_conics(flight_dir: Path) -> None:
    _set_cell(flight_dir / "conics.csv", 5, "frame", "100000")
    _expect(flight_dir, "conics.csv", 5, "frame", "not in frames.csv")


def test_all_zero_conic(flight_dir: Path) -> None:
    for column in "abcdef":
        _set_cell(flight_dir / "conics.csv", 7, column, "0")
    _expect(flight_dir, "conics.csv", 7, "a", "all zero")


def test_unknown_ring(flight_dir: Path) -> None:
    _set_cell(flight_dir / "conics.csv", 3, "ring", "middle")
    _expect(flight_dir, "conics.csv", 3, "ring", "'middle' is not one of")


@pytest.mark.parametrize("name, row", [("master.csv", 7), ("ahrs.csv", 21), ("truth.csv", 4)])
def test_quaternion_far_from_unit(flight_dir: Path, name: str, row: int) -> None:
    _set_cell(flight_dir / name, row, "qx", "0.5")
    _expect(flight_dir, name, row, "qw", "far from 1")


def test_quaternion_rounding_is_accepted_and_renormalized(flight_dir: Path) -> None:
    """Quaternions rounded to 6 digits by another tool are fine (norm within 1e-3)."""
    _edit_csv(flight_dir / "ahrs.csv", lambda f: f.assign(**{c: f[c].astype(float).round(6).astype(str) for c in ["qw", "qx", "qy", "qz"]}))
    loaded = load_flight(flight_dir)
    np.testing.assert_allclose(np.linalg.norm(loaded.ahrs.quaternion, axis=1), 1.0, atol=1e-15)


def test_negative_standard_deviation(flight_dir: Path) -> None:
    _set_cell(flight_dir / "truth.csv", 5, "std_east", "-0.1")
    _expect(flight_dir, "truth.csv", 5, "std_east", "cannot be negative")
    _set_cell(flight_dir / "truth.csv", 5, "std_east", "0.1")
    _set_cell(flight_dir / "master.csv", 8, "std_east", "-0.1")
    _expect(flight_dir, "master.csv", 8, "std_east", "cannot be negative")


# --------------------------------------------------------------------------------------------
# unit sanity


def test_gyro_in_degrees_per_second(flight_dir: Path) -> None:
    """A realistic swing written in deg/s stays below the 40 rad/s per-sample limit (max ~20 deg/s)
    and is caught by comparing the integrated gyro with the AHRS."""
    path = flight_dir / "imu.csv"
    frame = pd.read_csv(path)
    for column in ["gx", "gy", "gz"]:
        frame[column] = np.degrees(frame[column])
    assert frame[["gx", "gy", "gz"]].abs().to_numpy().max() < 40.0
    path.write_text(frame.to_csv(index=False, float_format="%.17g"))
    with pytest.raises(FlightFormatError) as caught:
        load_flight(flight_dir)
    error = caught.value
    message = str(error)
    assert error.file == str(path) and "given in deg/s" in message and "57" in message
    assert error.column in ("gx", "gy", "gz") and 1 <= error.row <= len(frame)
    assert f"row {error.row}" in message and f"column {error.column!r}" in message
    # The named sample is the largest of the one-second window (whole seconds from the start) it is in.
    t, named = frame["t"].to_numpy(), abs(frame[error.column].iloc[error.row - 1])
    gyro = np.abs(frame[["gx", "gy", "gz"]].to_numpy())
    t_row = t[error.row - 1]
    windows = [(np.floor(t_row), np.floor(t_row) + 1.0), (np.ceil(t_row) - 1.0, np.ceil(t_row))]
    assert any(named == gyro[(t >= lo) & (t <= hi)].max() for lo, hi in windows)


def test_gyro_check_passes_on_valid_and_still_birds() -> None:
    flight = make_flight()
    check_gyro_units(flight.imu, flight.ahrs)
    # A still bird (gyro only noise) and a constant AHRS give no evidence either way: no error.
    still = ImuSeries(flight.imu.t, np.degrees(np.full_like(flight.imu.gyro, 1e-4)), flight.imu.accel)
    constant = AttitudeSeries(flight.ahrs.t, np.tile([1.0, 0.0, 0.0, 0.0], (len(flight.ahrs), 1)))
    check_gyro_units(still, flight.ahrs)
    check_gyro_units(ImuSeries(flight.imu.t, np.degrees(flight.imu.gyro), flight.imu.accel), constant)


def test_gyro_beyond_sensor_range(flight_dir: Path) -> None:
    _set_cell(flight_dir / "imu.csv", 250, "gx", "57.3")
    _expect(flight_dir, "imu.csv", 250, "gx", "exceeds the plausible 40 rad/s")


def test_accelerometer_in_g(flight_dir: Path) -> None:
    path = flight_dir / "imu.csv"
    frame = pd.read_csv(path)
    for column in ["ax", "ay", "az"]:
        frame[column] = frame[column] / 9.80665
    path.write_text(frame.to_csv(index=False, float_format="%.17g"))
    with pytest.raises(FlightFormatError) as caught:
        load_flight(flight_dir)
    error = caught.value
    assert error.file == str(path) and "given in g" in str(error)
    assert error.column in ("ax", "ay", "az") and 1 <= error.row <= len(frame)
    assert f"row {error.row}" in str(error) and f"column {error.column!r}" in str(error)


def test_position_in_wrong_units(flight_dir: Path) -> None:
    _set_cell(flight_dir / "master.csv", 12, "up", "3.0e7")  # e.g. millimetres, or ECEF
    _expect(flight_dir, "master.csv", 12, "up", "wrong units")


# --------------------------------------------------------------------------------------------
# bad flight.yaml


def _expect_yaml(directory: Path, column: str, words: str) -> None:
    _expect(directory, "flight.yaml", None, column, words)


@pytest.mark.parametrize(
    "path, column",
    [
        (("schema_version",), "schema_version"),
        (("origin", "lat"), "origin.lat"),
        (("camera", "K"), "camera.K"),
        (("camera", "fps"), "camera.fps"),
        (("extrinsics", "R_BC"), "extrinsics.R_BC"),
        (("rope", "length"), "rope.length"),
        (("imu", "gyro_noise_density"), "imu.gyro_noise_density"),
        (("gnss",), "gnss"),
    ],
)
def test_yaml_missing_field(flight_dir: Path, path: tuple[str, ...], column: str) -> None:
    def edit(data: dict) -> None:
        node = data
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]

    _edit_yaml(flight_dir / "flight.yaml", edit)
    _expect_yaml(flight_dir, column, "required field is missing")


def test_yaml_missing_marker_field(flight_dir: Path) -> None:
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["markers"][1].pop("t_LF"))
    _expect_yaml(flight_dir, "markers[1].t_LF", "required field is missing")


@pytest.mark.parametrize(
    "path, value, column, words",
    [
        (("origin", "lat"), "46.5N", "origin.lat", "expected a number"),
        (("camera", "fps"), True, "camera.fps", "expected a number"),
        (("camera", "width"), 2704.5, "camera.width", "expected an integer"),
        (("camera", "K"), "identity", "camera.K", "expected 9 finite numbers"),
        (("camera", "K"), [[1, 0, 0], [0, 1]], "camera.K", "expected 9 finite numbers"),
        (("camera", "distortion"), ["a", 0, 0, 0, 0], "camera.distortion", "expected 5 finite numbers"),
        (("extrinsics", "p_BC"), [0.0, 0.1], "extrinsics.p_BC", "expected 3 finite numbers"),
        (("rope", "length"), "7 m", "rope.length", "expected a number"),
        (("origin",), [46.5, 7.25, 612.0], "origin", "expected a mapping"),
        (("schema_version",), "1", "schema_version", "not supported"),
        (("schema_version",), 2, "schema_version", "not supported"),
        (("metadata",), ["a", "b"], "metadata", "must be a mapping"),
        (("camera", "readout"), -0.01, "camera.readout", "outside"),
        (("imu", "rate"), -200.0, "imu.rate", "outside"),
    ],
)
def test_yaml_wrong_type_or_value(flight_dir: Path, path: tuple[str, ...], value, column: str, words: str) -> None:
    def edit(data: dict) -> None:
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    _edit_yaml(flight_dir / "flight.yaml", edit)
    _expect_yaml(flight_dir, column, words)


def test_yaml_marker_id_not_integer(flight_dir: Path) -> None:
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["markers"][0].update(id="one"))
    _expect_yaml(flight_dir, "markers[0].id", "id must be an integer")


@pytest.mark.parametrize("inner", [0.2684, 0.3])
def test_yaml_inner_not_below_outer(flight_dir: Path, inner: float) -> None:
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["markers"][1].update(inner_d=inner))
    _expect_yaml(flight_dir, "markers[1].inner_d", "must be below outer_d")


def test_yaml_duplicate_marker_ids(flight_dir: Path) -> None:
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["markers"][1].update(id=1))
    _expect_yaml(flight_dir, "markers", "not unique")


@pytest.mark.parametrize(
    "R_BC",
    [
        [[1, 0, 0], [0, 1, 0], [0, 0, -1]],  # a reflection: orthogonal, det -1
        [[1, 0, 0], [0, 1, 0], [0, 0, 2]],  # not orthogonal
        [[0.9, 0, 0], [0, 1, 0], [0, 0, 1]],
    ],
)
def test_yaml_non_rotation_R_BC(flight_dir: Path, R_BC) -> None:
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["extrinsics"].update(R_BC=R_BC))
    _expect_yaml(flight_dir, "extrinsics.R_BC", "not a rotation matrix")


@pytest.mark.parametrize("K", [[[-1000, 0, 1351.5], [0, 1000, 759.5], [0, 0, 1]], [[1000, 0, 1351.5], [0, 1000, 759.5], [0, 0, 0]]])
def test_yaml_bad_intrinsics(flight_dir: Path, K) -> None:
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["camera"].update(K=K))
    _expect_yaml(flight_dir, "camera.K", "fx, fy > 0")


def test_yaml_not_yaml(flight_dir: Path) -> None:
    (flight_dir / "flight.yaml").write_text("camera: [unclosed\n  K: 1")
    _expect(flight_dir, "flight.yaml", None, None, "not valid YAML")
    (flight_dir / "flight.yaml").write_text("- just\n- a list\n")
    _expect(flight_dir, "flight.yaml", None, None, "top level must be a mapping")


def test_unknown_marker_after_removing_it_from_yaml(flight_dir: Path) -> None:
    """Known marker ids come from flight.yaml: dropping marker 2 there makes its conics unknown."""
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["markers"].pop(1))
    frame = pd.read_csv(flight_dir / "conics.csv")
    first = int(np.flatnonzero(frame["marker"].to_numpy() == 2)[0]) + 1
    _expect(flight_dir, "conics.csv", first, "marker", "marker id 2 is not in flight.yaml")


def test_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(FlightFormatError, match="does not exist") as caught:
        load_flight(tmp_path / "nowhere")
    assert caught.value.file == str(tmp_path / "nowhere")


def test_gnss_correlation_time_is_optional_and_checked(flight_dir: Path) -> None:
    # Flights written before the field existed still load, with the documented default.
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["gnss"].pop("position_correlation_time", None))
    assert load_flight(flight_dir).config.gnss.position_correlation_time == GnssNoise.position_correlation_time
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["gnss"].update(position_correlation_time=45.0))
    assert load_flight(flight_dir).config.gnss.position_correlation_time == 45.0
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["gnss"].update(position_correlation_time=0.0))
    _expect_yaml(flight_dir, "gnss.position_correlation_time", "outside")


def test_ahrs_correlation_times_are_optional_and_checked(flight_dir: Path) -> None:
    def drop(d: dict) -> None:
        d["ahrs"].pop("tilt_correlation_time", None)
        d["ahrs"].pop("heading_correlation_time", None)

    _edit_yaml(flight_dir / "flight.yaml", drop)
    ahrs = load_flight(flight_dir).config.ahrs
    assert (ahrs.tilt_correlation_time, ahrs.heading_correlation_time) == (
        AttitudeNoise.tilt_correlation_time,
        AttitudeNoise.heading_correlation_time,
    )
    _edit_yaml(flight_dir / "flight.yaml", lambda d: d["ahrs"].update(heading_correlation_time=-1.0))
    _expect_yaml(flight_dir, "ahrs.heading_correlation_time", "outside")
