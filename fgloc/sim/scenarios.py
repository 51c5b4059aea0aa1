"""Simulation scenarios: the built-in flights of the paper and scenarios from YAML files.

A :class:`Scenario` fixes everything about a simulated flight except the random draws (seeded).
Built-ins follow the paper's section IV: ``flight1`` (112 s survey lawnmower, 21.96/9 cm markers),
``flight2`` (180 s, more complex path, 26.84/11 cm markers) and ``flight3`` (103 s, agile: up to
10 m/s and about 25 deg bank, 26.84/11 cm markers); beyond the paper, ``survey30`` (flight2 flown
for 30 minutes, a survey battery). A YAML file may start from a built-in
(``base: flight2``) and override any field; the keys are documented in ``docs/scenarios.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any, get_type_hints

import yaml

from fgloc.base.errors import SimulationError
from fgloc.base.flight import Priors
from fgloc.base.geometry.camera import LensModel
from fgloc.sim.conic_sim import ConicNoiseSpec
from fgloc.sim.dynamics import BirdSpec
from fgloc.sim.paths import HeadingMode, PathKind, PathSpec
from fgloc.sim.sensors import AhrsSpec, GnssSpec, ImuSpec


@dataclass(frozen=True)
class MarkerSpec:
    """A ring fiducial: id, outer/inner diameters (m) and its true centre ``t_LF`` in L (m)."""

    id: int
    outer_d: float
    inner_d: float
    t_LF: tuple[float, float, float]


@dataclass(frozen=True)
class CameraSpec:
    """The UAV's downward camera: image size (px), horizontal field of view (deg), lens model and
    its distortion (pinhole: OpenCV's ``(k1, k2, p1, p2, k3)``; fisheye: ``cv2.fisheye``'s
    ``(k1, k2, k3, k4)``; the focal length follows from the HFOV through the lens), frame rate (Hz), rolling-shutter readout (s, first to last row),
    exposure time (s, sets motion blur), mounting ``R_BC`` and nominal centre ``p_BC`` (m, in B)."""

    width: int = 2704
    height: int = 1520
    hfov_deg: float = 90.0
    distortion: tuple[float, ...] = (-0.045, 0.012, 0.0002, -0.0001, 0.0)
    lens: LensModel = LensModel.PINHOLE_RADTAN
    fps: float = 30.0
    readout: float = 0.015
    exposure: float = 0.002
    R_BC: tuple[tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))
    p_BC: tuple[float, float, float] = (0.0, 0.12, -0.15)
    start: float = 0.2  # s, stamp of the first frame (camera and IMU clocks start apart)


@dataclass(frozen=True)
class WindSpec:
    """Mean wind (speed m/s, direction it blows TOWARD, deg from East toward North) and Dryden-like
    gusts: per-axis sigma (m/s, horizontal and vertical) and correlation time (s) of a second-order
    low-pass filtered white noise."""

    speed: float = 2.0
    direction_deg: float = 30.0
    gust_sigma: float = 0.8
    gust_sigma_vertical: float = 0.3
    gust_tau: float = 1.5


@dataclass(frozen=True)
class ErrorSpec:
    """What the estimator does not know beyond its priors: residual camera time offset (s, magnitude
    range), camera rotation misalignment (deg, sigma per axis; 0 = none). The rope length, lever
    arm and marker errors are drawn from the scenario's ``priors`` (:class:`Scenario`)."""

    time_offset: tuple[float, float] = (0.002, 0.006)
    camera_rotation_deg: float = 0.0


# What the simulated user states in flight.yaml and what the simulator draws the truth from:
# a tape-measured rope (3 cm), a lever arm measured to 2 cm and marker centres to 1 cm per axis.
SIMULATED_PRIORS = Priors(rope_length=0.03, lever_arm=0.02, marker_position=0.01)


@dataclass(frozen=True)
class Scenario:
    """Everything that defines a simulated flight (see docs/scenarios.md for the YAML keys)."""

    name: str
    duration: float
    path: PathSpec
    markers: tuple[MarkerSpec, ...]
    rope_length: float = 7.0  # nominal (flight.yaml); the truth differs by N(0, priors.rope_length^2)
    p_BA: tuple[float, float, float] = (0.0, 0.0, -0.25)
    bird: BirdSpec = field(default_factory=BirdSpec)
    camera: CameraSpec = field(default_factory=CameraSpec)
    wind: WindSpec = field(default_factory=WindSpec)
    imu: ImuSpec = field(default_factory=ImuSpec)
    ahrs: AhrsSpec = field(default_factory=AhrsSpec)
    gnss: GnssSpec = field(default_factory=GnssSpec)
    conics: ConicNoiseSpec = field(default_factory=ConicNoiseSpec)
    errors: ErrorSpec = field(default_factory=ErrorSpec)
    priors: Priors = SIMULATED_PRIORS  # written to flight.yaml; the truth is drawn from them
    seed: int = 0
    dynamics_rate: float = 1000.0
    origin: tuple[float, float, float] = (51.0800, -114.1300, 1100.0)  # lat, lon (deg), h (m)

    def with_duration(self, duration: float) -> "Scenario":
        """A copy with another duration (s)."""
        return replace(self, duration=float(duration))

    def with_fisheye(self, distortion: tuple[float, float, float, float], focal_px: float | None = None) -> "Scenario":
        """A copy seen through an equidistant fisheye with ``distortion`` (k1..k4) whose focal
        length is ``focal_px`` (default: this camera's pinhole focal length, so that both see
        alike at the image centre); the HFOV follows through the lens: ``f theta_d(hfov/2) = W/2``."""
        from scipy.optimize import brentq

        cam = self.camera
        focal = 0.5 * cam.width / math.tan(math.radians(0.5 * cam.hfov_deg)) if focal_px is None else float(focal_px)
        k1, k2, k3, k4 = (float(k) for k in distortion)
        half = brentq(lambda t: t * (1 + t * t * (k1 + t * t * (k2 + t * t * (k3 + t * t * k4)))) - 0.5 * cam.width / focal, 1e-6, 0.5 * math.pi)
        lens = replace(cam, lens=LensModel.FISHEYE_EQUIDISTANT, distortion=tuple(distortion), hfov_deg=math.degrees(2.0 * half))
        return replace(self, camera=lens)


def _markers(outer: float, inner: float) -> tuple[MarkerSpec, ...]:
    # Two markers along the bird's long axis y_L (the axis it weathervanes into the airflow), 0.56 m
    # apart on its top surface. In forward flight the rope, which enters the image from the side of
    # the attach point (behind the camera), often crosses the rear marker (id 1).
    return (
        MarkerSpec(1, outer, inner, (0.02, -0.28, 0.07)),
        MarkerSpec(2, outer, inner, (0.02, 0.28, 0.07)),
    )


BUILTIN: dict[str, Scenario] = {
    "flight1": Scenario(
        name="flight1",
        duration=112.0,
        path=PathSpec(
            kind=PathKind.SURVEY, speed=4.0, max_speed=5.0, line_length=70.0, line_spacing=16.0, start_heading_deg=90.0, smoothing=1.5
        ),
        markers=_markers(0.2196, 0.09),
        seed=1,
    ),
    "flight2": Scenario(
        name="flight2",
        duration=180.0,
        path=PathSpec(kind=PathKind.COMPLEX, speed=5.0, max_speed=6.0, line_length=60.0, turn_radius=6.0, start_heading_deg=45.0),
        markers=_markers(0.2684, 0.11),
        wind=WindSpec(speed=3.0, direction_deg=-20.0, gust_sigma=1.0),
        seed=2,
    ),
    "flight3": Scenario(
        name="flight3",
        duration=103.0,
        path=PathSpec(
            kind=PathKind.AGILE, speed=6.0, max_speed=10.0, line_length=120.0, start_heading_deg=0.0, max_acceleration=1.5, smoothing=1.5
        ),
        markers=_markers(0.2684, 0.11),
        wind=WindSpec(speed=2.5, direction_deg=120.0, gust_sigma=1.0),
        seed=3,
    ),
}
# A survey-length flight (one battery, 30 minutes): flight2's path pattern, markers and wind flown
# ten times as long, so that its accuracy compares with flight2's and its cost measures how every
# stage scales with the flight (benchmarks/bench_scale.py).
BUILTIN["survey30"] = replace(BUILTIN["flight2"], name="survey30", duration=1800.0, seed=20)


# --------------------------------------------------------------------------------------------
# YAML


def _convert(value: Any, kind: Any, where: str) -> Any:
    """Convert a YAML value to the annotated field type, or raise SimulationError naming ``where``."""
    origin = getattr(kind, "__origin__", None)
    try:
        if isinstance(kind, type) and issubclass(kind, Enum):
            return kind(value)
        if kind is float:
            if isinstance(value, bool):
                raise TypeError
            result = float(value)
            if not math.isfinite(result):
                raise ValueError
            return result
        if kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError
            return int(value)
        if kind is str:
            return str(value)
        if origin is tuple:
            args = kind.__args__
            if not isinstance(value, (list, tuple)):
                raise TypeError
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(_convert(v, args[0], f"{where}[{k}]") for k, v in enumerate(value))
            if len(value) != len(args):
                raise ValueError
            return tuple(_convert(v, a, f"{where}[{k}]") for k, (v, a) in enumerate(zip(value, args)))
    except (TypeError, ValueError) as error:
        raise SimulationError(f"scenario key {where!r}: cannot use {value!r} as {getattr(kind, '__name__', kind)}") from error
    return value


def _override(instance: Any, data: dict, where: str) -> Any:
    if not isinstance(data, dict):
        raise SimulationError(f"scenario key {where or '<top>'!r} must be a mapping, got {data!r}")
    hints = get_type_hints(type(instance))
    names = {f.name for f in fields(instance)}
    changes = {}
    for key, value in data.items():
        path = f"{where}.{key}" if where else key
        if key not in names:
            raise SimulationError(f"unknown scenario key {path!r} (known: {sorted(names)})")
        current = getattr(instance, key)
        kind = hints[key]
        if key == "markers":
            if not isinstance(value, list) or not value:
                raise SimulationError(f"scenario key {path!r} must be a non-empty list of markers")
            template = MarkerSpec(0, 0.2, 0.1, (0.0, 0.0, 0.0))
            changes[key] = tuple(_override(template, item, f"{path}[{k}]") for k, item in enumerate(value))
        elif is_dataclass(current):
            changes[key] = _override(current, value, path)
        else:
            changes[key] = _convert(value, kind, path)
    return replace(instance, **changes)


def scenario_from_dict(data: dict, default_name: str = "custom") -> Scenario:
    """Build a scenario from parsed YAML: ``base`` (a built-in, default ``flight2``) plus overrides."""
    if not isinstance(data, dict):
        raise SimulationError("a scenario file must hold a mapping at the top level")
    data = dict(data)
    base_name = data.pop("base", "flight2")
    if base_name not in BUILTIN:
        raise SimulationError(f"unknown base scenario {base_name!r} (built-ins: {sorted(BUILTIN)})")
    data.setdefault("name", default_name)
    scenario = _override(BUILTIN[base_name], data, "")
    validate_scenario(scenario)
    return scenario


def _divides(rate: float, dynamics_rate: float) -> bool:
    """Sensor samples must fall on the dynamics grid (they are taken from it, not interpolated)."""
    if rate <= 0:
        return False
    ratio = dynamics_rate / rate
    return abs(ratio - round(ratio)) < 1e-9


def validate_scenario(scenario: Scenario) -> None:
    """Reject scenarios the simulator cannot run, with a message naming the key."""
    checks = [
        (scenario.duration > 0.5, "duration must exceed 0.5 s"),
        (scenario.rope_length > 0.5, "rope_length must exceed 0.5 m"),
        (scenario.path.speed > 0 and scenario.path.max_speed >= scenario.path.speed, "path.speed must be positive and <= path.max_speed"),
        (scenario.path.max_acceleration > 0, "path.max_acceleration must be positive"),
        (
            len(scenario.camera.distortion) == scenario.camera.lens.coefficients,
            f"camera.distortion must have {scenario.camera.lens.coefficients} coefficients for camera.lens {scenario.camera.lens.value}",
        ),
        (scenario.dynamics_rate >= 200.0, "dynamics_rate must be at least 200 Hz"),
        (scenario.camera.fps > 0 and scenario.imu.rate > 0 and scenario.ahrs.rate > 0 and scenario.gnss.rate > 0, "rates must be positive"),
        (_divides(scenario.imu.rate, scenario.dynamics_rate), "dynamics_rate must be a multiple of imu.rate"),
        (_divides(scenario.ahrs.rate, scenario.dynamics_rate), "dynamics_rate must be a multiple of ahrs.rate"),
        (_divides(scenario.gnss.rate, scenario.dynamics_rate), "dynamics_rate must be a multiple of gnss.rate"),
        (len({m.id for m in scenario.markers}) == len(scenario.markers), "marker ids must be unique"),
        (all(0 < m.inner_d < m.outer_d for m in scenario.markers), "markers need 0 < inner_d < outer_d"),
        (
            scenario.bird.mass > 0 and scenario.bird.drag_area >= 0 and scenario.bird.cross_drag_area >= 0,
            "bird.mass must be positive, bird.drag_area and bird.cross_drag_area non-negative",
        ),
    ]
    for ok, message in checks:
        if not ok:
            raise SimulationError(f"scenario {scenario.name!r}: {message}")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name (``flight1``, ``flight2``, ``flight3``, ``survey30``) or one from a YAML file."""
    key = str(name_or_path)
    if key in BUILTIN:
        return BUILTIN[key]
    path = Path(key)
    if not path.is_file():
        raise SimulationError(f"unknown scenario {key!r}: not a built-in ({', '.join(sorted(BUILTIN))}) and no such file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise SimulationError(f"scenario file {path}: not valid YAML ({error})") from error
    return scenario_from_dict(data or {}, default_name=path.stem)


def scenario_to_dict(scenario: Scenario) -> dict:
    """Plain-data form of a scenario (for flight.yaml metadata and docs)."""

    def plain(value: Any) -> Any:
        if isinstance(value, Enum):
            return value.value
        if is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in fields(value)}
        if isinstance(value, (tuple, list)):
            return [plain(v) for v in value]
        return value

    return plain(scenario)


__all__ = [
    "BUILTIN",
    "CameraSpec",
    "ConicNoiseSpec",
    "ErrorSpec",
    "HeadingMode",
    "MarkerSpec",
    "PathKind",
    "Scenario",
    "WindSpec",
    "load_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "validate_scenario",
]
