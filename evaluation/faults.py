"""Fault injection for robustness evaluation: hostile transformations of a flight directory.

Each :class:`Fault` turns a copy of a (simulated) flight directory into what a user might feed
fgloc by mistake or what a real flight delivers: an IMU gap, outlier conics, a camera K in the
wrong units, ... It only edits files of the copy it is given. The tests (``tests/test_faults_*``)
and ``benchmarks/faults.py`` use the same faults, so the table in docs/results.md and the tests
speak about the same inputs.

Every fault declares what a careful surveyor expects of fgloc (:class:`Expectation`): to survive
(exit 0 and a 3D RMSE within :data:`SURVIVABLE_RATIO` of the clean run), or to refuse with a typed
error naming the cause (exit code 2, never a traceback).
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import yaml

from fgloc.base.geometry.conics import EllipseParameters, ellipse_to_conic, matrix_to_coefficients

SURVIVABLE_RATIO = 2.0  # 3D RMSE of a survivable fault over the clean run's, at most
CONIC_COLUMNS = ["a", "b", "c", "d", "e", "f"]


class FaultClass(str, Enum):
    """The classes of the robustness issue: what goes wrong for a user when fgloc mishandles it."""

    CRASH = "crash"
    DIVERGENCE = "divergence"
    OUTLIERS = "outliers"
    GARBAGE = "garbage"
    FORMAT = "format"


class Expectation(str, Enum):
    SURVIVE = "survive"  # exit 0, RMSE within SURVIVABLE_RATIO of the clean run
    REFUSE = "refuse"  # typed error (exit 2) naming the cause
    SUSPECT = "suspect"  # an estimate written but marked failed by its own diagnostics (exit 3)


@dataclass(frozen=True)
class Fault:
    """One hostile input: ``apply(directory, rng)`` edits the copy in ``directory``; ``cause`` is a
    word the refusal's message must contain (case-insensitive) for the message to count as a diagnosis."""

    name: str
    fault_class: FaultClass
    expectation: Expectation
    description: str
    apply: Callable[[Path, np.random.Generator], None]
    cause: str | None = None


# --------------------------------------------------------------------------------------------
# File helpers (full float precision, as the flight writers)


def _read(directory: Path, name: str) -> pd.DataFrame:
    return pd.read_csv(directory / name)


def _write(directory: Path, name: str, frame: pd.DataFrame) -> None:
    (directory / name).write_text(frame.to_csv(index=False, float_format="%.17g"))


def _edit_yaml(directory: Path, edit: Callable[[dict], None]) -> None:
    path = directory / "flight.yaml"
    data = yaml.safe_load(path.read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def _camera_k(data: dict) -> list[list[float]]:
    K = data["camera"]["K"]
    return [list(map(float, K[3 * i : 3 * i + 3])) for i in range(3)] if len(K) == 9 else K


def checksums(directory: Path) -> dict[str, str]:
    """SHA-256 of every file under ``directory`` (relative path -> hex digest): inputs intact or not."""
    return {
        str(path.relative_to(directory)): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(Path(directory).rglob("*"))
        if path.is_file()
    }


def copy_flight(source: Path, destination: Path) -> Path:
    """A fresh copy of a flight directory to transform."""
    if destination.exists():
        shutil.rmtree(destination)
    shutil.copytree(source, destination)
    return destination


# --------------------------------------------------------------------------------------------
# The faults


def imu_gap(start_fraction: float = 0.4, length: float = 2.0) -> Callable[[Path, np.random.Generator], None]:
    def apply(directory: Path, rng: np.random.Generator) -> None:
        imu = _read(directory, "imu.csv")
        t0 = imu.t.iloc[0] + start_fraction * (imu.t.iloc[-1] - imu.t.iloc[0])
        _write(directory, "imu.csv", imu[(imu.t < t0) | (imu.t >= t0 + length)])

    return apply


def vision_outage(length: float = 10.0) -> Callable[[Path, np.random.Generator], None]:
    def apply(directory: Path, rng: np.random.Generator) -> None:
        conics = _read(directory, "conics.csv")
        middle = 0.5 * (conics.t.iloc[0] + conics.t.iloc[-1])
        _write(directory, "conics.csv", conics[np.abs(conics.t - middle) >= length / 2])

    return apply


def delete_conic_rows(fraction: float = 0.3) -> Callable[[Path, np.random.Generator], None]:
    def apply(directory: Path, rng: np.random.Generator) -> None:
        conics = _read(directory, "conics.csv")
        _write(directory, "conics.csv", conics[rng.random(len(conics)) >= fraction])

    return apply


def outlier_conics(fraction: float = 0.05) -> Callable[[Path, np.random.Generator], None]:
    """Replace a fraction of conic rows by random ellipses elsewhere in the image (a detector that
    locked onto something else): centre uniform over the image, semi-axes 5-80 px."""

    def apply(directory: Path, rng: np.random.Generator) -> None:
        conics = _read(directory, "conics.csv")
        camera = yaml.safe_load((directory / "flight.yaml").read_text())["camera"]
        rows = np.flatnonzero(rng.random(len(conics)) < fraction)
        for row in rows:
            major = rng.uniform(5.0, 80.0)
            ellipse = EllipseParameters(
                (rng.uniform(0, camera["width"]), rng.uniform(0, camera["height"])),
                major, major * rng.uniform(0.3, 1.0), rng.uniform(0, np.pi),
            )
            conics.loc[conics.index[row], CONIC_COLUMNS] = matrix_to_coefficients(ellipse_to_conic(ellipse))
        _write(directory, "conics.csv", conics)

    return apply


def identity_swaps(fraction: float = 0.1) -> Callable[[Path, np.random.Generator], None]:
    """Swap the marker ids of every conic of a fraction of the frames (the tracker confused them)."""

    def apply(directory: Path, rng: np.random.Generator) -> None:
        conics = _read(directory, "conics.csv")
        ids = sorted(conics.marker.unique())
        if len(ids) < 2:
            return
        frames = conics.frame.unique()
        swapped = set(frames[rng.random(len(frames)) < fraction].tolist())
        mask = conics.frame.isin(swapped)
        a, b = ids[0], ids[1]
        conics.loc[mask, "marker"] = conics.loc[mask, "marker"].map({a: b, b: a}).fillna(conics.loc[mask, "marker"])
        _write(directory, "conics.csv", conics)

    return apply


def camera_time_shift(shift: float = 0.04) -> Callable[[Path, np.random.Generator], None]:
    def apply(directory: Path, rng: np.random.Generator) -> None:
        for name in ("frames.csv", "conics.csv"):
            if (directory / name).exists():
                frame = _read(directory, name)
                frame["t"] = frame.t + shift
                _write(directory, name, frame)

    return apply


def ahrs_heading_offset(degrees: float = 20.0) -> Callable[[Path, np.random.Generator], None]:
    """R_GL' = Rz(offset) R_GL: a bird AHRS without magnetometer aiding, or disturbed by the payload."""

    def apply(directory: Path, rng: np.random.Generator) -> None:
        ahrs = _read(directory, "ahrs.csv")
        half = np.radians(degrees) / 2
        w, z = np.cos(half), np.sin(half)
        qw, qx, qy, qz = (ahrs[c].to_numpy() for c in ("qw", "qx", "qy", "qz"))
        # (w, 0, 0, z) * q, Hamilton product
        ahrs["qw"], ahrs["qx"], ahrs["qy"], ahrs["qz"] = w * qw - z * qz, w * qx - z * qy, w * qy + z * qx, w * qz + z * qw
        _write(directory, "ahrs.csv", ahrs)

    return apply


def master_rate(rate: float = 1.0) -> Callable[[Path, np.random.Generator], None]:
    def apply(directory: Path, rng: np.random.Generator) -> None:
        master = _read(directory, "master.csv")
        ticks = np.floor((master.t - master.t.iloc[0]) * rate + 1e-9)
        _write(directory, "master.csv", master[~ticks.duplicated()])

    return apply


def bad_conic(kind: str) -> Callable[[Path, np.random.Generator], None]:
    """One conic row that is not a real ellipse (the reader accepts it)."""
    coefficients = {
        "line": [0.0, 0.0, 0.0, 0.5, 0.5, -700.0],
        "imaginary": [1.0, 0.0, 1.0, -1000.0, -700.0, 2e6],
        "hyperbola": [1.0, 0.0, -1.0, -1000.0, 700.0, 1.0],
    }

    def apply(directory: Path, rng: np.random.Generator) -> None:
        conics = _read(directory, "conics.csv")
        row = conics.index[len(conics) // 2]
        if kind == "huge":
            conics.loc[row, "d"] = 1e300
        else:
            conics.loc[row, CONIC_COLUMNS] = coefficients[kind]
        _write(directory, "conics.csv", conics)

    return apply


def focal_length(value: float = 1e9) -> Callable[[Path, np.random.Generator], None]:
    def apply(directory: Path, rng: np.random.Generator) -> None:
        def edit(data: dict) -> None:
            K = _camera_k(data)
            K[0][0] = K[1][1] = value
            data["camera"]["K"] = K

        _edit_yaml(directory, edit)

    return apply


def principal_point(value: float = 1e7) -> Callable[[Path, np.random.Generator], None]:
    def apply(directory: Path, rng: np.random.Generator) -> None:
        def edit(data: dict) -> None:
            K = _camera_k(data)
            K[0][2] = K[1][2] = value
            data["camera"]["K"] = K

        _edit_yaml(directory, edit)

    return apply


def camera_mount_yaw(degrees: float = 45.0) -> Callable[[Path, np.random.Generator], None]:
    """flight.yaml's R_BC turned about the UAV's z: a camera mounted (or calibrated) the other way."""

    def apply(directory: Path, rng: np.random.Generator) -> None:
        def edit(data: dict) -> None:
            R_BC = np.asarray(data["extrinsics"]["R_BC"], float).reshape(3, 3)
            c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
            data["extrinsics"]["R_BC"] = (np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_BC).tolist()

        _edit_yaml(directory, edit)

    return apply


def master_in_millimetres(directory: Path, rng: np.random.Generator) -> None:
    master = _read(directory, "master.csv")
    for column in ("east", "north", "up"):
        master[column] = master[column] * 1000.0
    _write(directory, "master.csv", master)


def imu_time_scale(scale: float = 1000.0) -> Callable[[Path, np.random.Generator], None]:
    def apply(directory: Path, rng: np.random.Generator) -> None:
        imu = _read(directory, "imu.csv")
        imu["t"] = imu.t * scale
        _write(directory, "imu.csv", imu)

    return apply


def imu_time_shift(shift: float = 1000.0) -> Callable[[Path, np.random.Generator], None]:
    def apply(directory: Path, rng: np.random.Generator) -> None:
        imu = _read(directory, "imu.csv")
        imu["t"] = imu.t + shift
        _write(directory, "imu.csv", imu)

    return apply


def gyro_in_degrees(directory: Path, rng: np.random.Generator) -> None:
    imu = _read(directory, "imu.csv")
    for column in ("gx", "gy", "gz"):
        imu[column] = np.degrees(imu[column])
    _write(directory, "imu.csv", imu)


def imu_file_is_directory(directory: Path, rng: np.random.Generator) -> None:
    (directory / "imu.csv").unlink()
    (directory / "imu.csv").mkdir()


def garbage_header(directory: Path, rng: np.random.Generator) -> None:
    lines = (directory / "imu.csv").read_text().splitlines()
    junk = ",".join(f"col{k}_" + "x" * 20 for k in range(400))
    (directory / "imu.csv").write_text("\n".join([junk, *lines[1:]]) + "\n")


FAULTS: tuple[Fault, ...] = (
    Fault("imu-gap-2s", FaultClass.CRASH, Expectation.SURVIVE, "2 s of IMU samples missing", imu_gap()),
    Fault("conic-line", FaultClass.CRASH, Expectation.SURVIVE, "one conic row is a line", bad_conic("line")),
    Fault("conic-imaginary", FaultClass.CRASH, Expectation.SURVIVE, "one conic row is an imaginary ellipse", bad_conic("imaginary")),
    Fault("conic-hyperbola", FaultClass.CRASH, Expectation.SURVIVE, "one conic row is a hyperbola", bad_conic("hyperbola")),
    Fault("conic-1e300", FaultClass.CRASH, Expectation.SURVIVE, "one conic cell is 1e300", bad_conic("huge")),
    Fault("vision-outage-10s", FaultClass.DIVERGENCE, Expectation.SURVIVE, "no conics for 10 s mid-flight", vision_outage()),
    Fault("conics-deleted-30pct", FaultClass.DIVERGENCE, Expectation.SURVIVE, "30 % of conic rows deleted", delete_conic_rows()),
    Fault("camera-time+40ms", FaultClass.DIVERGENCE, Expectation.SURVIVE, "frame and conic times 40 ms late", camera_time_shift()),
    Fault("ahrs-heading+20deg", FaultClass.DIVERGENCE, Expectation.SURVIVE, "AHRS heading off by a constant 20 deg", ahrs_heading_offset()),
    Fault("uav-poses-1hz", FaultClass.DIVERGENCE, Expectation.SURVIVE, "master.csv thinned to 1 Hz", master_rate()),
    Fault("outlier-conics-5pct", FaultClass.OUTLIERS, Expectation.SURVIVE, "5 % of conics random ellipses elsewhere", outlier_conics()),
    Fault("identity-swaps-10pct", FaultClass.OUTLIERS, Expectation.SURVIVE, "marker ids swapped in 10 % of frames", identity_swaps()),
    Fault("focal-1e9", FaultClass.GARBAGE, Expectation.REFUSE, "camera fx = fy = 1e9", focal_length(), cause="focal"),
    Fault("principal-point-1e7", FaultClass.GARBAGE, Expectation.REFUSE, "camera cx = cy = 1e7", principal_point(), cause="principal point"),
    Fault("master-in-mm", FaultClass.GARBAGE, Expectation.REFUSE, "master.csv positions in mm", master_in_millimetres, cause="mm"),
    Fault("imu-times-ms", FaultClass.GARBAGE, Expectation.REFUSE, "imu.csv times in ms", imu_time_scale(), cause="ms"),
    Fault("imu-shifted", FaultClass.GARBAGE, Expectation.REFUSE, "imu.csv times on another base (+1000 s)", imu_time_shift(), cause="overlap"),
    Fault("gyro-deg-per-s", FaultClass.GARBAGE, Expectation.REFUSE, "imu.csv gyro in deg/s", gyro_in_degrees, cause="rad/s"),
    Fault("camera-mount-45deg", FaultClass.GARBAGE, Expectation.SUSPECT, "camera extrinsics turned 45 deg about the UAV's z",
          camera_mount_yaw(), cause="mount"),
    Fault("imu-csv-directory", FaultClass.FORMAT, Expectation.REFUSE, "imu.csv is a directory", imu_file_is_directory, cause="directory"),
    Fault("garbage-header", FaultClass.FORMAT, Expectation.REFUSE, "imu.csv header is 10 kB of junk", garbage_header, cause="column"),
)

FAULTS_BY_NAME = {fault.name: fault for fault in FAULTS}


def inject(fault: Fault, source: Path, destination: Path, seed: int = 0) -> Path:
    """Copy the flight ``source`` to ``destination`` and apply ``fault`` to the copy."""
    copy_flight(source, destination)
    fault.apply(destination, np.random.default_rng(seed))
    return destination
