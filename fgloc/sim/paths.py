"""UAV paths: survey lawnmower, complex and agile paths with exact derivatives.

A path is built in three steps:

1. a *reference* made of straight legs and circular turns (arc-length parameterised), each with a
   target speed and altitude;
2. a speed controller (bounded acceleration) walks along it from a hover start, giving a reference
   position and track heading at 20 Hz;
3. Gaussian smoothing (removes the curvature jumps at line/arc joins, like a real autopilot's
   corner cutting) and a quintic interpolating B-spline (C^4).

The spline's analytic derivatives are then the exact velocity, acceleration and jerk of the UAV,
which the slung-load dynamics and the attitude model use. The UAV attitude follows a multirotor's
thrust direction: ``z_B`` is parallel to ``dv/dt - g + c_d (v - w_mean)`` (it banks into turns and
pitches into its own drag), with the forward axis ``y_B`` along the heading (along track, or fixed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline
from scipy.ndimage import gaussian_filter1d, minimum_filter1d

from fgloc.base.errors import SimulationError

GRAVITY = np.array([0.0, 0.0, -9.80665])


class PathKind(str, Enum):
    """The built-in families of UAV paths."""

    SURVEY = "survey"  # lawnmower: parallel lines joined by turns
    COMPLEX = "complex"  # legs at changing headings, a figure eight, altitude changes, speed changes
    AGILE = "agile"  # fast slalom and racetrack, tight turns, up to ~10 m/s and ~25 deg bank


class HeadingMode(str, Enum):
    """How the UAV yaws: along its track, or held at the initial heading (multirotor crabbing)."""

    TRACK = "track"
    FIXED = "fixed"


@dataclass(frozen=True)
class Leg:
    """One reference element: a straight line (``radius == 0``, ``length`` m) or a turn of
    ``radius`` m through ``angle`` rad (positive = left/counter-clockwise); target ``speed`` (m/s)
    and altitude ``up`` (m) reached linearly along the element."""

    length: float = 0.0
    radius: float = 0.0
    angle: float = 0.0
    speed: float = 4.0
    up: float = 30.0


class ManoeuvreKind(str, Enum):
    """A calibration manoeuvre flown before the path (see :class:`Manoeuvre`)."""

    NONE = "none"
    ZIGZAG = "zigzag"  # lateral S-turns about the first leg's direction
    FIGURE_EIGHT = "figure-eight"  # two opposite full circles, repeated
    WOBBLE = "wobble"  # small fast circles at a held heading, faster than the pendulum


@dataclass(frozen=True)
class Manoeuvre:
    """A calibration manoeuvre prepended to the path, to make the rope change direction as the
    camera sees it (vision and the rope alone pin only l + dt_z; their difference needs the rope's
    direction in the camera frame to vary). The UAV's turns tilt it at once while the bird follows
    as a ~5 s pendulum, so each reversal of the turn swings the rope relative to the camera.

    ``zigzag``: arcs of ``radius`` m through +-``angle_deg`` about the first leg's heading, ``repeats``
    full left-right cycles (one cycle lasts ``4 angle radius / speed``; near the pendulum's period it
    pumps the swing). ``figure-eight``: ``repeats`` pairs of opposite full circles of ``radius`` m.
    Flown at ``speed`` m/s; the bank of a coordinated turn is ``atan(speed^2 / (radius g))``.

    ``wobble``: in the hover before the path, ``repeats`` circles of ``radius`` m (a few decimetres)
    in ``period`` s each, heading held (``speed`` and ``angle_deg`` unused). Why: a turn slower
    than the pendulum tilts the UAV and the rope alike (a quasi-static swing is invisible to the
    camera), while a circle faster than the pendulum tilts the UAV by ``atan(radius w^2 / g)`` and
    leaves the bird nearly still: the rope sweeps a cone in the camera frame with a swing from the
    vertical of only ``radius / rope`` times ``w^2 / (w^2 - w0^2)``. The circles' amplitude rises
    and falls with a ``sin^4`` envelope (the path stays C^4; the free pendulum is barely excited).
    They are added after the corner smoothing, which would otherwise remove them."""

    kind: ManoeuvreKind = ManoeuvreKind.NONE
    radius: float = 6.0
    angle_deg: float = 60.0
    speed: float = 5.0
    repeats: int = 1
    period: float = 2.0  # s per circle (wobble only)

    @property
    def active(self) -> bool:
        """Whether there is a manoeuvre to fly."""
        return self.kind is not ManoeuvreKind.NONE and self.repeats > 0

    def legs(self, altitude: float) -> list["Leg"]:
        """The manoeuvre's reference legs (none for ``kind: none``); it ends on the initial heading."""
        if not self.active or self.kind is ManoeuvreKind.WOBBLE:  # a wobble is flown in the hover
            return []
        if self.kind is ManoeuvreKind.FIGURE_EIGHT:
            circle = 2.0 * math.pi
            return [Leg(radius=self.radius, angle=sign * circle, speed=self.speed, up=altitude)
                    for _ in range(self.repeats) for sign in (1.0, -1.0)]
        half = math.radians(self.angle_deg)
        turns = [half] + [(-2.0 if k % 2 == 0 else 2.0) * half for k in range(2 * self.repeats - 1)] + [half]
        return [Leg(radius=self.radius, angle=a, speed=self.speed, up=altitude) for a in turns]

    def arc_length(self) -> float:
        """Length (m) of the manoeuvre's reference."""
        return sum(abs(leg.angle) * leg.radius for leg in self.legs(0.0))

    def nominal_duration(self) -> float:
        """Flight time (s) of the manoeuvre at its speed, plus the time to accelerate to it: the
        extra flight time it costs."""
        if not self.active:
            return 0.0
        if self.kind is ManoeuvreKind.WOBBLE:
            return self.repeats * self.period
        return self.arc_length() / self.speed + 0.5 * self.speed / _MANOEUVRE_ACCELERATION

    def bank_deg(self) -> float:
        """Bank angle (deg) of the UAV in the manoeuvre's steady turns (a wobble: at its full radius)."""
        if self.kind is ManoeuvreKind.WOBBLE:
            return math.degrees(math.atan(self.radius * (2.0 * math.pi / self.period) ** 2 / 9.80665))
        return math.degrees(math.atan(self.speed**2 / (self.radius * 9.80665)))


    def wobble_offset(self, tau: np.ndarray) -> np.ndarray:
        """(N, 3) horizontal offset (m) of a wobble ``tau`` s after it starts (zero outside it and
        for other kinds): circles of ``radius`` under a ``sin^4`` envelope."""
        tau = np.asarray(tau, dtype=float)
        out = np.zeros((len(tau), 3))
        if self.kind is not ManoeuvreKind.WOBBLE or not self.active:
            return out
        total = self.nominal_duration()
        inside = (tau > 0.0) & (tau < total)
        phase = 2.0 * math.pi * tau[inside] / self.period
        envelope = self.radius * np.sin(math.pi * tau[inside] / total) ** 4
        out[inside, 0] = envelope * np.sin(phase)
        out[inside, 1] = -envelope * np.cos(phase)
        return out


_MANOEUVRE_ACCELERATION = 1.5  # m/s^2, PathSpec's default along-track acceleration


@dataclass(frozen=True)
class PathSpec:
    """Parameters of a path family (see :func:`reference_legs`)."""

    kind: PathKind = PathKind.SURVEY
    speed: float = 4.0
    max_speed: float = 6.0
    altitude: float = 30.0
    line_length: float = 60.0
    line_spacing: float = 10.0
    turn_radius: float = 5.0
    heading: HeadingMode = HeadingMode.TRACK
    start_heading_deg: float = 90.0  # direction of the first leg, from East toward North
    hover: float = 3.0  # s of hover before the UAV starts to move
    max_acceleration: float = 1.5  # m/s^2, along track
    smoothing: float = 1.5  # s, sigma of the Gaussian corner smoothing (gentle turn entries)
    drag_per_mass: float = 0.25  # 1/s, linear body drag of the UAV (sets its pitch at speed)
    manoeuvre: Manoeuvre = Manoeuvre()  # a calibration manoeuvre flown first (none by default)


def reference_legs(spec: PathSpec, duration: float, rng: np.random.Generator) -> list[Leg]:
    """The reference legs for a path family, long enough to fly for ``duration`` seconds.

    ``rng`` only varies details (leg lengths, altitude steps) so that seeds give different but
    similar flights."""
    legs: list[Leg] = []
    total_time = 0.0
    k = 0

    def add(leg: Leg) -> None:
        nonlocal total_time
        legs.append(leg)
        arc = leg.length if leg.radius == 0.0 else abs(leg.angle) * leg.radius
        total_time += arc / max(leg.speed, 0.5)

    budget = duration + 30.0  # spare path so smoothing and end effects stay outside the flight
    for leg in spec.manoeuvre.legs(spec.altitude):
        add(leg)
    if spec.kind is PathKind.SURVEY:
        while total_time < budget:
            add(Leg(length=spec.line_length, speed=spec.speed, up=spec.altitude))
            side = 1.0 if k % 2 == 0 else -1.0
            # A lawnmower turn: half circle of diameter = line spacing.
            add(Leg(radius=0.5 * spec.line_spacing, angle=side * math.pi, speed=0.9 * spec.speed, up=spec.altitude))
            k += 1
    elif spec.kind is PathKind.COMPLEX:
        pattern = [
            lambda: Leg(length=spec.line_length * rng.uniform(0.6, 1.0), speed=spec.speed, up=spec.altitude),
            lambda: Leg(radius=spec.turn_radius * 1.6, angle=math.radians(135.0), speed=0.8 * spec.speed, up=spec.altitude + 3.0),
            lambda: Leg(length=0.6 * spec.line_length, speed=spec.max_speed, up=spec.altitude + 3.0),
            # a figure eight: two opposite full circles
            lambda: Leg(radius=spec.turn_radius * 2.0, angle=math.radians(-270.0), speed=0.7 * spec.speed, up=spec.altitude + 3.0),
            lambda: Leg(radius=spec.turn_radius * 2.0, angle=math.radians(300.0), speed=0.7 * spec.speed, up=spec.altitude),
            lambda: Leg(length=0.5 * spec.line_length * rng.uniform(0.8, 1.2), speed=0.6 * spec.speed, up=spec.altitude - 2.0),
            lambda: Leg(radius=spec.turn_radius, angle=math.radians(-100.0), speed=0.7 * spec.speed, up=spec.altitude - 2.0),
            lambda: Leg(length=0.7 * spec.line_length, speed=spec.speed, up=spec.altitude),
            lambda: Leg(radius=spec.turn_radius * 1.2, angle=math.radians(160.0), speed=0.8 * spec.speed, up=spec.altitude),
        ]
        while total_time < budget:
            add(pattern[k % len(pattern)]())
            k += 1
    elif spec.kind is PathKind.AGILE:
        # Bank angle of a coordinated turn is atan(v^2 / (r g)): choose radii for ~20-22 deg at the
        # leg's speed; smoothing lowers the peaks slightly, drag tilt adds a little.
        def radius(speed: float, bank_deg: float) -> float:
            return speed * speed / (9.80665 * math.tan(math.radians(bank_deg)))

        fast, medium = spec.max_speed, 0.5 * (spec.speed + spec.max_speed)
        # Straight legs between the turns keep the turn sequence from pumping the ~5 s pendulum
        # (a slalom with a ~5 s period would swing the bird to absurd angles).
        pattern = [
            lambda: Leg(length=spec.line_length, speed=fast, up=spec.altitude),
            lambda: Leg(radius=radius(medium, 26.0), angle=math.radians(180.0), speed=medium, up=spec.altitude + 2.0),
            lambda: Leg(length=0.5 * spec.line_length, speed=medium, up=spec.altitude + 2.0),
            lambda: Leg(radius=radius(spec.speed, 26.0), angle=math.radians(-120.0), speed=spec.speed, up=spec.altitude + 2.0),
            lambda: Leg(length=0.4 * spec.line_length, speed=fast, up=spec.altitude),
            lambda: Leg(radius=radius(spec.speed, 26.0), angle=math.radians(150.0), speed=spec.speed, up=spec.altitude),
            lambda: Leg(length=spec.line_length * rng.uniform(0.7, 1.0), speed=fast, up=spec.altitude - 2.0),
            lambda: Leg(radius=radius(medium, 26.0), angle=math.radians(-200.0), speed=medium, up=spec.altitude),
            lambda: Leg(length=0.3 * spec.line_length, speed=medium, up=spec.altitude),
        ]
        while total_time < budget:
            add(pattern[k % len(pattern)]())
            k += 1
    else:  # pragma: no cover - enum is exhaustive
        raise SimulationError(f"unknown path kind {spec.kind!r}")
    return legs


def _sample_reference(legs: list[Leg], start_heading: float, ds: float = 0.05) -> tuple[np.ndarray, ...]:
    """Dense samples along the legs: arc length, horizontal position, altitude, track heading, speed."""
    s_list, xy_list, up_list, heading_list, speed_list = [np.zeros(1)], [np.zeros((1, 2))], [], [np.array([start_heading])], []
    position = np.zeros(2)
    heading = start_heading
    s0 = 0.0
    up0 = legs[0].up
    up_list.append(np.array([up0]))
    speed_list.append(np.array([legs[0].speed]))
    for leg in legs:
        arc = leg.length if leg.radius == 0.0 else abs(leg.angle) * leg.radius
        n = max(int(math.ceil(arc / ds)), 1)
        s = np.linspace(0.0, arc, n + 1)[1:]
        if leg.radius == 0.0:
            xy = position + np.outer(s, [math.cos(heading), math.sin(heading)])
            h = np.full(n, heading)
        else:
            turn = math.copysign(1.0, leg.angle)
            h = heading + turn * s / leg.radius
            # Centre of the turn lies to the left (turn > 0) or right of the track.
            centre = position + leg.radius * np.array([-math.sin(heading), math.cos(heading)]) * turn
            xy = centre + leg.radius * turn * np.column_stack([np.sin(h), -np.cos(h)])
        s_list.append(s0 + s)
        xy_list.append(xy)
        up_list.append(up0 + (leg.up - up0) * s / arc)
        heading_list.append(h)
        speed_list.append(np.full(n, leg.speed))
        position, heading, s0, up0 = xy[-1], float(h[-1]), s0 + arc, leg.up
    return (
        np.concatenate(s_list),
        np.concatenate(xy_list),
        np.concatenate(up_list),
        np.concatenate(heading_list),
        np.concatenate(speed_list),
    )


@dataclass
class UavPath:
    """A smooth UAV path: quintic B-splines of position (m, ENU) and heading (rad) over time."""

    position_spline: BSpline
    heading_spline: BSpline
    spec: PathSpec
    wind_mean: np.ndarray  # (3,) m/s, the UAV leans into it
    t_start: float
    t_end: float

    def position(self, t: np.ndarray, derivative: int = 0) -> np.ndarray:
        """(N, 3) position or its ``derivative``-th time derivative at times ``t``."""
        return self.position_spline(np.asarray(t, dtype=float), nu=derivative)

    def heading(self, t: np.ndarray, derivative: int = 0) -> np.ndarray:
        """(N,) heading of the forward axis y_B from East toward North (rad), or its derivative."""
        return self.heading_spline(np.asarray(t, dtype=float), nu=derivative)

    def thrust_direction(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) unit z_B: specific force of the airframe, including its own linear drag."""
        f = self.position(t, 2) - GRAVITY + self.spec.drag_per_mass * (self.position(t, 1) - self.wind_mean)
        return f / np.linalg.norm(f, axis=1, keepdims=True)

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """(N, 3, 3) attitude ``R_GB`` (columns x right, y forward, z up of the body in G)."""
        return frame_from_z_and_heading(self.thrust_direction(t), self.heading(t))

    def bank_angles(self, t: np.ndarray) -> np.ndarray:
        """(N,) tilt of the UAV from level (rad): the angle between z_B and up."""
        return np.arccos(np.clip(self.thrust_direction(t)[:, 2], -1.0, 1.0))


def frame_from_z_and_heading(z: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations whose third column is the unit vector ``z`` and whose forward axis (second
    column) lies in the vertical plane of the horizontal direction ``heading`` (from East to North)."""
    z = np.atleast_2d(z)
    h = np.column_stack([np.cos(heading), np.sin(heading), np.zeros_like(heading)])
    x = np.cross(h, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def build_path(spec: PathSpec, duration: float, rng: np.random.Generator, wind_mean: np.ndarray, margin: float = 5.0) -> UavPath:
    """A UAV path covering ``[-margin, duration + margin]`` s (the flight itself is ``[0, duration]``;
    the margins keep interpolation and camera exposures inside the path). Time 0 is ``hover``
    seconds before the UAV starts moving."""
    legs = reference_legs(spec, duration + 2 * margin, rng)
    start_heading = math.radians(spec.start_heading_deg)
    s_ref, xy_ref, up_ref, heading_ref, speed_ref = _sample_reference(legs, start_heading)
    # Walk along the reference with a speed controller: bounded acceleration toward the target,
    # slowing down early enough for the next leg (look-ahead on arc length).
    dt = 0.05
    hover = spec.hover + (spec.manoeuvre.nominal_duration() if spec.manoeuvre.kind is ManoeuvreKind.WOBBLE else 0.0)
    t_total = duration + 2 * margin + hover
    n_steps = int(math.ceil(t_total / dt)) + 1
    s, v = 0.0, 0.0
    s_hist = np.empty(n_steps)
    # Target speed is the minimum within a braking distance either side, so the UAV slows down
    # before turns (and, conservatively, accelerates only once clear of them).
    window = max(int((spec.max_speed**2 / (2 * spec.max_acceleration)) / 0.05), 1)
    look = minimum_filter1d(speed_ref, size=2 * window + 1, mode="nearest")
    a_max = spec.max_acceleration
    for k in range(n_steps):
        s_hist[k] = s
        t_now = k * dt - margin
        if t_now < hover:
            continue
        target = float(np.interp(s, s_ref, look))
        a = min(max((target - v) / 1.0, -a_max), a_max)
        v = max(v + a * dt, 0.0)
        s = min(s + v * dt, s_ref[-1])
    if s_hist[-1] >= s_ref[-1]:
        raise SimulationError("reference path too short for the requested duration")
    times = np.arange(n_steps) * dt - margin
    xy = np.column_stack([np.interp(s_hist, s_ref, xy_ref[:, k]) for k in range(2)])
    up = np.interp(s_hist, s_ref, up_ref)
    heading = np.interp(s_hist, s_ref, heading_ref)
    if spec.heading is HeadingMode.FIXED:
        heading = np.full_like(heading, start_heading)
    sigma = spec.smoothing / dt
    position = gaussian_filter1d(np.column_stack([xy, up]), sigma, axis=0, mode="nearest")
    heading = gaussian_filter1d(heading, sigma, mode="nearest")
    position += spec.manoeuvre.wobble_offset(times - spec.hover)
    # A quintic spline through 10 Hz samples of the smoothed path: C^4, so acceleration (attitude)
    # and jerk (angular rate) are continuous.
    stride = 2
    knots_t = times[::stride]
    position_spline = make_interp_spline(knots_t, position[::stride], k=5)
    heading_spline = make_interp_spline(knots_t, heading[::stride], k=5)
    return UavPath(position_spline, heading_spline, spec, np.asarray(wind_mean, dtype=float), float(knots_t[0]), float(knots_t[-1]))
