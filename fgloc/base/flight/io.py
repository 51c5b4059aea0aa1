"""Readers and writers of the flight directory, the one interface between stages::

    flight.yaml   configuration (origin, camera, extrinsics, markers, rope, noise specs, metadata)
    master.csv    UAV GNSS/INS solution (R_GB, p_B)           -> PoseSeries
    imu.csv       bird IMU                                      -> ImuSeries
    ahrs.csv      bird attitude reference (R_GL)                -> AttitudeSeries
    frames.csv    camera frames (+ video.mp4 or images/)        -> FrameIndex
    conics.csv    ring conics in undistorted pixels             -> ConicSeries
    truth.csv     simulated truth, same columns as estimate.csv -> Trajectory
    truth_conics.csv  noise-free conics (simulator), conics.csv format -> ConicSeries
    estimate.csv  output of ``fgloc filter`` / ``fgloc smooth``        -> Trajectory

docs/flight-format.md documents every field, unit, frame and check. Readers validate everything
they read (:mod:`fgloc.base.flight.validation`) and raise :class:`FlightFormatError` naming file,
row and column. Writers are atomic (:mod:`fgloc.base.atomic`): a temporary file in the same folder,
then ``os.replace``.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from fgloc.base.atomic import OutputKind, atomic_directory, atomic_write_csv, atomic_write_csv_chunks, atomic_write_text
from fgloc.base.errors import FlightFormatError
from fgloc.base.flight.types import (
    AHRS_CSV,
    CONIC_COLUMNS,
    CONIC_COVARIANCE_COLUMNS,
    CONICS_CSV,
    FLIGHT_YAML,
    FRAMES_CSV,
    IMU_CSV,
    MASTER_CSV,
    POSITION_COLUMNS,
    QUATERNION_COLUMNS,
    SCHEMA_VERSION,
    TRUTH_CSV,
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
    Priors,
    Ring,
    Rope,
    Trajectory,
)
from fgloc.base.flight.consistency import screen_conics
from fgloc.base.flight.validation import (
    check_gyro_units,
    check_imu_units,
    check_nonnegative,
    check_quaternions,
    check_range,
    check_time,
    noise_record,
    numeric_column,
    numeric_columns,
    read_table,
    require_file,
    std_columns,
    yaml_field,
    yaml_integer,
    yaml_number,
    yaml_vector,
)
from fgloc.base.geometry.camera import Camera, LensModel
from fgloc.base.geometry.frames import GeodeticOrigin


# --------------------------------------------------------------------------------------------
# CSV files


def read_master(path: Path) -> PoseSeries:
    """master.csv: the UAV's GNSS/INS solution."""
    frame = read_table(path, ["t", *POSITION_COLUMNS, *QUATERNION_COLUMNS])
    t = numeric_column(path, frame, "t")
    check_time(path, t)
    position = numeric_columns(path, frame, POSITION_COLUMNS)
    for k, name in enumerate(POSITION_COLUMNS):
        check_range(path, position[:, k], name, 1e6, "m")
    quaternion = check_quaternions(path, numeric_columns(path, frame, QUATERNION_COLUMNS))
    return PoseSeries(t, position, quaternion, std_columns(path, frame))


def read_imu(path: Path) -> ImuSeries:
    """imu.csv: bird IMU, rad/s and m/s^2."""
    gyro_names, accel_names = ["gx", "gy", "gz"], ["ax", "ay", "az"]
    frame = read_table(path, ["t", *gyro_names, *accel_names])
    t = numeric_column(path, frame, "t")
    check_time(path, t)
    gyro = numeric_columns(path, frame, gyro_names)
    accel = numeric_columns(path, frame, accel_names)
    check_imu_units(path, gyro, accel, gyro_names, accel_names)
    return ImuSeries(t, gyro, accel)


def read_ahrs(path: Path) -> AttitudeSeries:
    """ahrs.csv: bird attitude reference."""
    frame = read_table(path, ["t", *QUATERNION_COLUMNS])
    t = numeric_column(path, frame, "t")
    check_time(path, t)
    return AttitudeSeries(t, check_quaternions(path, numeric_columns(path, frame, QUATERNION_COLUMNS)))


def read_frames(path: Path) -> FrameIndex:
    """frames.csv: frame index and time, optional image file names."""
    frame = read_table(path, ["frame", "t"], ["file"], text=("file",))
    t = numeric_column(path, frame, "t")
    check_time(path, t)
    index = numeric_column(path, frame, "frame", integer=True)
    check_time(path, index.astype(float), column="frame")
    files = frame["file"].str.strip().tolist() if "file" in frame.columns else None
    return FrameIndex(index, t, files)


def read_conics(
    path: Path, marker_ids: tuple[int, ...] | None = None, frame_ids: np.ndarray | None = None
) -> ConicSeries:
    """conics.csv (or truth_conics.csv): ring conics; marker ids are checked against flight.yaml and
    frame numbers against frames.csv when given."""
    frame = read_table(path, ["t", "frame", "marker", "ring", *CONIC_COLUMNS, "score"], ["source", *CONIC_COVARIANCE_COLUMNS],
                       text=("ring", "source"))
    t = numeric_column(path, frame, "t")
    check_time(path, t, strict=False)
    frames = numeric_column(path, frame, "frame", integer=True)
    if frame_ids is not None:
        unknown = ~np.isin(frames, frame_ids)
        if unknown.any():
            row = int(np.flatnonzero(unknown)[0])
            raise FlightFormatError(f"frame {frames[row]} is not in frames.csv", str(path), row + 1, "frame")
    marker = numeric_column(path, frame, "marker", integer=True)
    if marker_ids is not None:
        unknown = ~np.isin(marker, marker_ids)
        if unknown.any():
            row = int(np.flatnonzero(unknown)[0])
            raise FlightFormatError(
                f"marker id {marker[row]} is not in flight.yaml (known: {list(marker_ids)})", str(path), row + 1, "marker"
            )
    ring = frame["ring"].str.strip().to_numpy(dtype=object)
    valid_rings = {r.value for r in Ring}
    bad = ~np.isin(ring, list(valid_rings))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FlightFormatError(f"ring {ring[row]!r} is not one of {sorted(valid_rings)}", str(path), row + 1, "ring")
    source = frame["source"].to_numpy(dtype=object) if "source" in frame.columns else None
    coefficients = numeric_columns(path, frame, CONIC_COLUMNS)
    zero = ~np.any(coefficients != 0.0, axis=1)
    if zero.any():
        row = int(np.flatnonzero(zero)[0])
        raise FlightFormatError("conic coefficients are all zero (no conic)", str(path), row + 1, "a")
    return ConicSeries(
        t,
        frames,
        marker,
        ring.astype(str),
        coefficients,
        numeric_column(path, frame, "score"),
        source,
        _conic_covariances(path, frame),
    )


def _conic_covariances(path: Path, frame: pd.DataFrame) -> np.ndarray | None:
    """The optional per-conic covariance columns as (N, 5, 5), NaN for rows left empty; None when
    the file has none (older files and other producers: the fixes use their edge model). A file
    with some of the columns, a row with some cells empty, a cell that is no number, a negative
    variance or a matrix that is not positive semi-definite is an error naming the row."""
    present = [c for c in CONIC_COVARIANCE_COLUMNS if c in frame.columns]
    if not present:
        return None
    if len(present) != len(CONIC_COVARIANCE_COLUMNS):
        missing = [c for c in CONIC_COVARIANCE_COLUMNS if c not in frame.columns]
        raise FlightFormatError(f"has some conic covariance columns but not {', '.join(missing)}", str(path), None, missing[0])
    cells = {}
    for column in CONIC_COVARIANCE_COLUMNS:
        raw = frame[column]
        if pd.api.types.is_numeric_dtype(raw.dtype) and not pd.api.types.is_bool_dtype(raw.dtype):
            values = raw.to_numpy(float)
        else:
            text = raw.astype(str).str.strip()
            values = pd.to_numeric(text, errors="coerce").to_numpy(float)
            bad = np.isnan(values) & (text != "").to_numpy()
            if bad.any():
                row = int(np.flatnonzero(bad)[0])
                raise FlightFormatError(f"{text.iloc[row]!r} is not a number", str(path), row + 1, column)
        if np.isinf(values).any():
            row = int(np.flatnonzero(np.isinf(values))[0])
            raise FlightFormatError("covariance is not finite", str(path), row + 1, column)
        cells[column] = values
    table = np.column_stack([cells[c] for c in CONIC_COVARIANCE_COLUMNS])
    empty = np.isnan(table)
    partial = empty.any(axis=1) & ~empty.all(axis=1)
    if partial.any():
        row = int(np.flatnonzero(partial)[0])
        column = CONIC_COVARIANCE_COLUMNS[int(np.flatnonzero(empty[row])[0])]
        raise FlightFormatError("conic covariance is partly empty (fill all 15 cells or none)", str(path), row + 1, column)
    covariance = np.full((len(table), 5, 5), np.nan)
    upper = np.triu_indices(5)
    covariance[:, upper[0], upper[1]] = table
    covariance[:, upper[1], upper[0]] = table
    given = ~empty.all(axis=1)
    if given.any():
        lowest = np.full(len(table), np.inf)
        # Scale-free check: the theta entries differ by orders of magnitude (px against 1/px^2).
        d = np.sqrt(np.abs(np.diagonal(covariance[given], axis1=1, axis2=2)))
        d = np.where(d > 0, d, 1.0)
        lowest[given] = np.linalg.eigvalsh(covariance[given] / d[:, :, None] / d[:, None, :])[:, 0]
        bad = given & ((np.diagonal(covariance, axis1=1, axis2=2) < 0).any(axis=1) | (lowest < -1e-6))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise FlightFormatError("conic covariance is not positive semi-definite", str(path), row + 1, CONIC_COVARIANCE_COLUMNS[0])
    return covariance


def read_trajectory(path: Path) -> Trajectory:
    """truth.csv or estimate.csv."""
    frame = read_table(path, ["t", *POSITION_COLUMNS, *QUATERNION_COLUMNS], keep_all=True)
    numeric = pd.DataFrame({c: numeric_column(path, frame, c) for c in frame.columns})
    for column in numeric.columns:
        if column.startswith("std_"):
            check_nonnegative(path, numeric[column].to_numpy(), column)
    check_time(path, numeric["t"].to_numpy())
    trajectory = Trajectory.from_frame(numeric)
    trajectory.quaternion = check_quaternions(path, trajectory.quaternion)
    return trajectory


_WRITE_ROWS = 5000  # samples per chunk of a written trajectory (as atomic_write_csv's pandas chunks)


def write_trajectory(path: Path | str, trajectory: Trajectory) -> None:
    """Write truth.csv / estimate.csv atomically, chunk by chunk (no copy of the whole trajectory)."""
    n = len(trajectory.t)
    if n == 0:
        atomic_write_csv(path, trajectory.to_frame())
        return
    atomic_write_csv_chunks(path, (trajectory.to_frame(slice(i, i + _WRITE_ROWS)) for i in range(0, n, _WRITE_ROWS)))


def _pose_frame(series: PoseSeries) -> pd.DataFrame:
    data = {"t": series.t}
    data.update(dict(zip(POSITION_COLUMNS, series.position.T)))
    data.update(dict(zip(QUATERNION_COLUMNS, series.quaternion.T)))
    data.update({f"std_{k}": v for k, v in series.std.items()})
    return pd.DataFrame(data)


def conics_frame(conics: ConicSeries) -> pd.DataFrame:
    """The conics.csv table of a ConicSeries."""
    data: dict[str, Any] = {"t": conics.t, "frame": conics.frame, "marker": conics.marker, "ring": conics.ring}
    data.update(dict(zip(CONIC_COLUMNS, conics.coefficients.T)))
    data["score"] = conics.score
    if conics.source is not None:
        data["source"] = conics.source
    if conics.covariance is not None:
        upper = np.triu_indices(5)
        data.update(dict(zip(CONIC_COVARIANCE_COLUMNS, conics.covariance[:, upper[0], upper[1]].T)))
    return pd.DataFrame(data)


# --------------------------------------------------------------------------------------------
# flight.yaml


def camera_to_dict(camera: CameraConfig) -> dict[str, Any]:
    """flight.yaml's ``camera`` section (also the whole of a ``camera.yaml`` from calibration).
    ``model`` is written only for a fisheye, so pinhole files stay as older readers expect them."""
    section: dict[str, Any] = {}
    if camera.model.lens is not LensModel.PINHOLE_RADTAN:
        section["model"] = camera.model.lens.value
    section.update({
        "K": np.asarray(camera.model.K).tolist(),
        "distortion": np.asarray(camera.model.distortion).tolist(),
        "width": int(camera.model.width),
        "height": int(camera.model.height),
        "fps": float(camera.fps),
        "readout": float(camera.readout),
        "time_offset": float(camera.time_offset),
    })
    return section


def camera_from_dict(cam: Any, file: str = FLIGHT_YAML) -> CameraConfig:
    """Validate and convert flight.yaml's ``camera`` section (or a ``camera.yaml``). ``model``
    absent means the pinhole model, so files written before it existed keep their meaning."""
    name = cam.get("model", LensModel.PINHOLE_RADTAN.value) if isinstance(cam, dict) else LensModel.PINHOLE_RADTAN.value
    try:
        lens = LensModel(name)
    except ValueError:
        raise FlightFormatError(
            f"camera model {name!r} is not one of {[m.value for m in LensModel]} "
            "(pinhole: OpenCV k1, k2, p1, p2, k3; fisheye: cv2.fisheye / Kalibr equidistant k1..k4)",
            file=file, column="camera.model",
        ) from None
    K = yaml_vector(yaml_field(cam, "K", "camera", file), 9, "camera.K", file).reshape(3, 3)
    if K[0, 0] <= 0.0 or K[1, 1] <= 0.0 or np.any(K[1:, 0] != 0.0) or K[2, 1] != 0.0 or K[2, 2] != 1.0:
        raise FlightFormatError(
            "K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 (pixels)", file=file, column="camera.K"
        )
    distortion = yaml_vector(cam.get("distortion", [0.0] * lens.coefficients), lens.coefficients, "camera.distortion", file).reshape(-1)
    width = yaml_integer(cam, "width", "camera", file, 16, 100000)
    height = yaml_integer(cam, "height", "camera", file, 16, 100000)
    return CameraConfig(
        Camera(K, distortion, width, height, lens),
        fps=yaml_number(cam, "fps", "camera", file, 0.1, 10000),
        readout=yaml_number(cam, "readout", "camera", file, 0.0, 1.0, default=0.0),
        time_offset=yaml_number(cam, "time_offset", "camera", file, -100.0, 100.0, default=0.0),
    )


def config_to_dict(config: FlightConfig) -> dict[str, Any]:
    """flight.yaml content of a configuration (plain lists and floats)."""
    return {
        "schema_version": config.schema_version,
        "metadata": dict(config.metadata),
        "origin": {"lat": config.origin.latitude, "lon": config.origin.longitude, "h": config.origin.height},
        "camera": camera_to_dict(config.camera),
        "extrinsics": {"R_BC": np.asarray(config.extrinsics.R_BC).tolist(), "p_BC": np.asarray(config.extrinsics.p_BC).tolist()},
        "markers": [
            {"id": int(m.id), "outer_d": float(m.outer_diameter), "inner_d": float(m.inner_diameter), "t_LF": np.asarray(m.t_LF).tolist()}
            for m in config.markers
        ],
        "rope": {"length": float(config.rope.length), "p_BA": np.asarray(config.rope.p_BA).tolist(),
                 **({} if config.rope.stretch_sigma is None else {"stretch_sigma": float(config.rope.stretch_sigma)})},
        "imu": {f.name: float(getattr(config.imu, f.name)) for f in fields(config.imu)},
        "ahrs": {f.name: float(getattr(config.ahrs, f.name)) for f in fields(config.ahrs)},
        "gnss": {f.name: float(getattr(config.gnss, f.name)) for f in fields(config.gnss)},
        "priors": {f.name: float(getattr(config.priors, f.name)) for f in fields(config.priors)},
    }


def config_from_dict(data: Any, file: str = FLIGHT_YAML) -> FlightConfig:
    """Validate and convert parsed flight.yaml content."""
    if not isinstance(data, dict):
        raise FlightFormatError("top level must be a mapping", file=file)
    version = yaml_field(data, "schema_version", "", file)
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise FlightFormatError(f"schema_version {version!r} is not supported (expected {SCHEMA_VERSION})", file=file, column="schema_version")
    origin_data = yaml_field(data, "origin", "", file)
    origin = GeodeticOrigin(
        yaml_number(origin_data, "lat", "origin", file, -90, 90),
        yaml_number(origin_data, "lon", "origin", file, -180, 360),
        yaml_number(origin_data, "h", "origin", file, -1e4, 1e5),
    )
    camera = camera_from_dict(yaml_field(data, "camera", "", file), file)
    ext = yaml_field(data, "extrinsics", "", file)
    R_BC = yaml_vector(yaml_field(ext, "R_BC", "extrinsics", file), 9, "extrinsics.R_BC", file).reshape(3, 3)
    if np.abs(R_BC @ R_BC.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R_BC) < 0:
        raise FlightFormatError("R_BC is not a rotation matrix", file=file, column="extrinsics.R_BC")
    extrinsics = Extrinsics(R_BC, yaml_vector(yaml_field(ext, "p_BC", "extrinsics", file), 3, "extrinsics.p_BC", file))
    marker_list = yaml_field(data, "markers", "", file)
    if not isinstance(marker_list, list) or not marker_list:
        raise FlightFormatError("markers must be a non-empty list", file=file, column="markers")
    markers = []
    for k, item in enumerate(marker_list):
        where = f"markers[{k}]"
        marker_id = yaml_field(item, "id", where, file)
        if isinstance(marker_id, bool) or not isinstance(marker_id, int):
            raise FlightFormatError(f"id must be an integer, got {marker_id!r}", file=file, column=f"{where}.id")
        outer = yaml_number(item, "outer_d", where, file, 0.005, 5.0)
        inner = yaml_number(item, "inner_d", where, file, 0.0, 5.0)
        if inner >= outer:
            raise FlightFormatError(f"inner_d {inner} must be below outer_d {outer}", file=file, column=f"{where}.inner_d")
        markers.append(Marker(marker_id, outer, inner, yaml_vector(yaml_field(item, "t_LF", where, file), 3, f"{where}.t_LF", file)))
    if len({m.id for m in markers}) != len(markers):
        raise FlightFormatError("marker ids are not unique", file=file, column="markers")
    rope_data = yaml_field(data, "rope", "", file)
    stretch = yaml_number(rope_data, "stretch_sigma", "rope", file, 0.0, 1.0) if isinstance(rope_data, dict) and "stretch_sigma" in rope_data else None
    rope = Rope(yaml_number(rope_data, "length", "rope", file, 0.1, 200.0), yaml_vector(yaml_field(rope_data, "p_BA", "rope", file), 3, "rope.p_BA", file),
                stretch)
    imu = noise_record(ImuNoise, data, "imu", file)
    ahrs = noise_record(AttitudeNoise, data, "ahrs", file, {"tilt_correlation_time": (0.0, 1e6), "heading_correlation_time": (0.0, 1e6)})
    gnss = noise_record(GnssNoise, data, "gnss", file, {"position_correlation_time": (0.01, 1e6)})
    metadata = data.get("metadata") or {}
    if not isinstance(metadata, dict):
        raise FlightFormatError(f"metadata must be a mapping, got {metadata!r}", file=file, column="metadata")
    priors = Priors()
    if data.get("priors") is not None:  # optional: older files have none
        priors = noise_record(Priors, data, "priors", file, {f.name: (1e-6, 100.0) for f in fields(Priors)})
    return FlightConfig(origin, camera, extrinsics, tuple(markers), rope, imu, ahrs, gnss, dict(metadata), version, priors)


def read_config(path: Path) -> FlightConfig:
    """flight.yaml of a flight directory."""
    require_file(path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise FlightFormatError(f"not valid YAML ({error})", file=str(path)) from error
    return config_from_dict(data, str(path))


# --------------------------------------------------------------------------------------------
# Whole directories


def load_flight(directory: Path | str, conics_file: str = CONICS_CSV, truth: bool = True) -> Flight:
    """Read and validate a flight directory. Optional files (frames, conics, truth) may be absent.
    ``truth=False`` leaves truth.csv unread: the estimators never look at it, and on a simulated
    30-minute flight it is the largest file (200 Hz, ~30 columns)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FlightFormatError("flight directory does not exist", file=str(directory))
    config = read_config(directory / FLIGHT_YAML)
    optional = lambda name: directory / name if (directory / name).exists() else None  # noqa: E731 (a folder of that name is an error below)
    frames_path, conics_path, truth_path = optional(FRAMES_CSV), optional(conics_file), optional(TRUTH_CSV) if truth else None
    master = read_master(directory / MASTER_CSV)
    imu = read_imu(directory / IMU_CSV)
    ahrs = read_ahrs(directory / AHRS_CSV)
    check_gyro_units(imu, ahrs, directory / IMU_CSV)
    frames = read_frames(frames_path) if frames_path else None
    conics, rejects = None, {}
    if conics_path:
        # Every row is tested before any geometry sees it; the rejects are counted, never fatal.
        screen = screen_conics(read_conics(conics_path, config.marker_ids, None if frames is None else frames.frame), config)
        conics, rejects = screen.conics, {reason.value: count for reason, count in screen.rejected.items()}
    return Flight(
        config=config,
        master=master,
        imu=imu,
        ahrs=ahrs,
        frames=frames,
        conics=conics,
        truth=read_trajectory(truth_path) if truth_path else None,
        directory=directory,
        conic_rejects=rejects,
    )


def write_flight_files(flight: Flight, directory: Path | str) -> None:
    """Write every part of a flight into an existing folder, each file atomically."""
    directory = Path(directory)
    atomic_write_text(directory / FLIGHT_YAML, yaml.safe_dump(config_to_dict(flight.config), sort_keys=False))
    atomic_write_csv(directory / MASTER_CSV, _pose_frame(flight.master))
    imu = flight.imu
    atomic_write_csv(
        directory / IMU_CSV,
        pd.DataFrame({"t": imu.t, **dict(zip(["gx", "gy", "gz"], imu.gyro.T)), **dict(zip(["ax", "ay", "az"], imu.accel.T))}),
    )
    atomic_write_csv(directory / AHRS_CSV, pd.DataFrame({"t": flight.ahrs.t, **dict(zip(QUATERNION_COLUMNS, flight.ahrs.quaternion.T))}))
    if flight.frames is not None:
        data: dict[str, Any] = {"frame": flight.frames.frame, "t": flight.frames.t}
        if flight.frames.file is not None:
            data["file"] = flight.frames.file
        atomic_write_csv(directory / FRAMES_CSV, pd.DataFrame(data))
    if flight.conics is not None:
        atomic_write_csv(directory / CONICS_CSV, conics_frame(flight.conics))
    if flight.truth is not None:
        write_trajectory(directory / TRUTH_CSV, flight.truth)


def save_flight(flight: Flight, directory: Path | str, force: bool = False) -> Path:
    """Write a whole flight directory atomically (see :func:`atomic_directory`)."""
    with atomic_directory(directory, OutputKind.FLIGHT, force=force) as temporary:
        write_flight_files(flight, temporary)
    return Path(directory)
