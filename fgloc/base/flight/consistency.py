"""Checks across the files of a flight, before anything is estimated from them.

Each reader checks its own file (types, ranges, order). What no single file can show is whether the
files belong together: the same time base, a camera matrix that fits the image, markers seen at a
distance the rope allows, a UAV track in metres. A flight that fails here would give an estimate of
metres of error with exit 0, so these checks refuse it with :class:`InconsistentFlightError`,
naming the files and the likely cause.

:func:`screen_conics` is the other gate: every conic row is tested (finite, a real ellipse, of a
plausible size inside the image) before any geometry is computed from it; rows that fail are
dropped and counted per :class:`ConicReject` reason, never a crash.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from enum import Enum

import numpy as np

from fgloc.base.errors import InconsistentFlightError
from fgloc.base.flight.types import ConicSeries, Flight, FlightConfig, PoseSeries, Ring

# Plausibility limits, each wide enough for any survey camera and UAV.
FOCAL_RANGE = (0.05, 50.0)  # fx / image width: fields of view of ~170 deg down to ~1 deg
MAX_UAV_SPEED = 100.0  # m/s, robust (90th percentile) speed between master rows
MIN_OVERLAP = 0.5  # fraction of the vision span every sensor stream must cover
RATE_TOLERANCE = 5.0  # sample interval vs the stated rate, either way
RANGE_FACTOR = 2.0  # camera-to-marker range vs what the rope and lever arms allow, either way
MIN_SEMI_AXIS_PX = 0.5
RANGE_FRAMES = 50  # first frames whose conics measure the range


class ConicReject(str, Enum):
    """Why a conic row cannot be used."""

    NOT_FINITE = "not-finite"
    NOT_AN_ELLIPSE = "not-an-ellipse"  # line, parabola, hyperbola, degenerate
    IMAGINARY = "imaginary"  # x^T C x = 0 has no real point
    TOO_SMALL = "too-small"
    TOO_LARGE = "too-large"
    OUTSIDE_IMAGE = "outside-image"


@dataclass(frozen=True)
class ConicScreen:
    """The conics that passed, and the count of rejected rows per reason (zero counts left out)."""

    conics: ConicSeries
    rejected: dict[ConicReject, int]

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())


def conic_reject_reasons(coefficients: np.ndarray, width: int, height: int) -> np.ndarray:
    """Per row of ``coefficients`` (N, 6: a, b, c, d, e, f in undistorted pixels) the first
    :class:`ConicReject` that applies, or None when the row is a usable ellipse. Pure and vectorized."""
    coefficients = np.asarray(coefficients, dtype=float)
    reasons = np.full(len(coefficients), None, dtype=object)
    finite = np.all(np.isfinite(coefficients), axis=1)
    reasons[~finite] = ConicReject.NOT_FINITE
    # Scale by the largest magnitude first: squaring 1e300 would overflow before normalizing.
    scale = np.max(np.abs(np.where(finite[:, None], coefficients, 0.0)), axis=1)
    zero = finite & (scale == 0.0)
    reasons[zero] = ConicReject.NOT_AN_ELLIPSE
    ok = finite & ~zero
    c = np.where(ok[:, None], coefficients, 1.0) / np.where(ok, scale, 1.0)[:, None]
    a, b, cc, d, e, f = c.T
    det2 = a * cc - b * b
    det3 = a * (cc * f - e * e) - b * (b * f - e * d) + d * (b * e - cc * d)
    # Relative tolerance: a conic within rounding of a parabola or a point is not an ellipse either.
    flat = det2 <= 1e-12 * np.maximum(a * a + cc * cc + 2 * b * b, 1e-300)
    reasons[ok & flat & (reasons == None)] = ConicReject.NOT_AN_ELLIPSE  # noqa: E711
    ellipse = ok & ~flat
    imaginary = ellipse & (det3 * (a + cc) >= 0.0)
    reasons[imaginary] = ConicReject.IMAGINARY
    real = ellipse & ~imaginary
    if np.any(real):
        idx = np.flatnonzero(real)
        A = np.stack([np.stack([a[idx], b[idx]], -1), np.stack([b[idx], cc[idx]], -1)], -2)
        g = np.stack([d[idx], e[idx]], -1)
        centre = -np.linalg.solve(A, g[..., None])[..., 0]
        f_centre = f[idx] + np.einsum("ni,ni->n", g, centre)
        eigenvalues = np.linalg.eigvalsh(A)
        with np.errstate(divide="ignore", invalid="ignore"):
            semi = np.sqrt(-f_centre[:, None] / eigenvalues)
        major, minor = np.nanmax(semi, axis=1), np.nanmin(semi, axis=1)
        diagonal = float(np.hypot(width, height))
        small = ~(minor >= MIN_SEMI_AXIS_PX)
        large = ~small & (major > diagonal)
        outside = ~small & ~large & (
            (centre[:, 0] < -major) | (centre[:, 0] > width + major) | (centre[:, 1] < -major) | (centre[:, 1] > height + major)
        )
        reasons[idx[small]] = ConicReject.TOO_SMALL
        reasons[idx[large]] = ConicReject.TOO_LARGE
        reasons[idx[outside]] = ConicReject.OUTSIDE_IMAGE
    return reasons


def screen_conics(conics: ConicSeries, config: FlightConfig) -> ConicScreen:
    """Drop the conic rows that are not usable ellipses in this camera's image, counting why."""
    camera = config.camera.model
    reasons = conic_reject_reasons(conics.coefficients, camera.width, camera.height)
    bad = reasons != None  # noqa: E711
    counts = Counter(reason for reason in reasons if reason is not None)
    return ConicScreen(conics.select(~bad) if np.any(bad) else conics, {k: counts[k] for k in ConicReject if counts[k]})


# --------------------------------------------------------------------------------------------
# Across files


@dataclass(frozen=True)
class Span:
    """The time interval a file covers (s)."""

    name: str
    first: float
    last: float

    def overlap(self, other: "Span") -> float:
        return max(0.0, min(self.last, other.last) - max(self.first, other.first))


def _span(name: str, t: np.ndarray) -> Span:
    return Span(name, float(t[0]), float(t[-1]))


def check_time_bases(flight: Flight) -> None:
    """imu, ahrs and master must cover most of the span the camera saw (one time base), and the IMU
    and AHRS must sample at about the rate flight.yaml states (catches times in ms)."""
    config = flight.config
    for name, t, rate in (("imu.csv", flight.imu.t, config.imu.rate), ("ahrs.csv", flight.ahrs.t, config.ahrs.rate)):
        if rate > 0 and len(t) > 10:
            interval = float(np.median(np.diff(t)))
            expected = 1.0 / rate
            if not (expected / RATE_TOLERANCE <= interval <= expected * RATE_TOLERANCE):
                raise InconsistentFlightError(
                    f"{name} samples every {interval:.4g} s but flight.yaml states {rate:g} Hz ({expected:.4g} s): "
                    f"times in ms, or the wrong rate in flight.yaml?", files=(name, "flight.yaml"))
    if flight.conics is None or len(flight.conics) == 0:
        return
    vision = _span("conics.csv", flight.conics.t)
    length = max(vision.last - vision.first, 1e-9)
    for span in (_span("imu.csv", flight.imu.t), _span("ahrs.csv", flight.ahrs.t), _span("master.csv", flight.master.t)):
        fraction = span.overlap(vision) / length
        if fraction < MIN_OVERLAP:
            raise InconsistentFlightError(
                f"{span.name} covers t = [{span.first:.6g}, {span.last:.6g}] s but conics.csv [{vision.first:.6g}, "
                f"{vision.last:.6g}] s: they overlap by {100 * fraction:.0f} % (another time base, or times in ms?)",
                files=(span.name, "conics.csv"))


def check_camera(config: FlightConfig) -> None:
    """The focal lengths and principal point of flight.yaml's K must fit the image size."""
    camera = config.camera.model
    K = np.asarray(camera.K, float)
    for axis, f in (("fx", K[0, 0]), ("fy", K[1, 1])):
        ratio = f / camera.width
        if not (FOCAL_RANGE[0] <= ratio <= FOCAL_RANGE[1]):
            raise InconsistentFlightError(
                f"camera.K focal length {axis} = {f:.6g} px is {ratio:.3g} image widths ({camera.width} px); "
                f"plausible is {FOCAL_RANGE[0]:g}-{FOCAL_RANGE[1]:g} (K in other units, or of another camera?)",
                files=("flight.yaml",))
    cx, cy = K[0, 2], K[1, 2]
    if not (0.0 <= cx <= camera.width and 0.0 <= cy <= camera.height):
        raise InconsistentFlightError(
            f"camera.K principal point ({cx:.6g}, {cy:.6g}) px lies outside the {camera.width} x {camera.height} image "
            f"(K of another camera or resolution?)", files=("flight.yaml",))


def check_uav_speed(master: PoseSeries) -> None:
    """The UAV's speed between master rows must be that of an aircraft (catches positions in mm)."""
    if len(master.t) < 3:
        return
    speed = np.linalg.norm(np.diff(master.position, axis=0), axis=1) / np.diff(master.t)
    typical = float(np.percentile(speed, 90))
    if typical > MAX_UAV_SPEED:
        row = int(np.argmax(speed > MAX_UAV_SPEED)) + 2
        raise InconsistentFlightError(
            f"master.csv: the UAV moves at {typical:.4g} m/s (90th percentile; first above {MAX_UAV_SPEED:g} m/s at row "
            f"{row}): positions in mm or another unit, or the wrong time column?", files=("master.csv",))


def marker_ranges(flight: Flight, frames: int = RANGE_FRAMES) -> np.ndarray:
    """Camera-to-marker ranges (m) implied by the outer-ring conics of the first ``frames`` frames:
    a circle of radius r at range z images with semi-major axis about fx r / z, whatever its tilt."""
    conics = flight.conics
    if conics is None or len(conics) == 0:
        return np.zeros(0)
    first = np.unique(conics.frame)[:frames]
    rows = np.flatnonzero(np.isin(conics.frame, first) & (conics.ring == Ring.OUTER.value))
    if len(rows) == 0:
        return np.zeros(0)
    camera = flight.config.camera.model
    good = conic_reject_reasons(conics.coefficients[rows], camera.width, camera.height) == None  # noqa: E711
    rows = rows[good]
    c = conics.coefficients[rows] / np.max(np.abs(conics.coefficients[rows]), axis=1, keepdims=True)
    a, b, cc, d, e, f = c.T
    A = np.stack([np.stack([a, b], -1), np.stack([b, cc], -1)], -2)
    g = np.stack([d, e], -1)
    centre = -np.linalg.solve(A, g[..., None])[..., 0]
    f_centre = f + np.einsum("ni,ni->n", g, centre)
    major = np.sqrt(-f_centre / np.linalg.eigvalsh(A)[:, 0])
    radius = np.array([flight.config.marker(int(m)).radius(Ring.OUTER) for m in conics.marker[rows]])
    return float(np.asarray(camera.K, float)[0, 0]) * radius / major


def check_marker_range(flight: Flight) -> None:
    """The markers must be seen at a distance the rope allows: the median range of the first frames'
    fixes within a factor :data:`RANGE_FACTOR` of the rope plus lever arms (catches K, marker sizes or
    conics in the wrong units)."""
    ranges = marker_ranges(flight)
    if len(ranges) == 0:
        return
    config = flight.config
    lever = float(np.linalg.norm(np.asarray(config.rope.p_BA) - np.asarray(config.extrinsics.p_BC)))
    offset = max(float(np.linalg.norm(m.t_LF)) for m in config.markers)
    low = max(config.rope.length - lever - offset, 0.05) / RANGE_FACTOR
    high = (config.rope.length + lever + offset) * RANGE_FACTOR
    median = float(np.median(ranges))
    if not (low <= median <= high):
        raise InconsistentFlightError(
            f"the markers appear {median:.4g} m from the camera (median of {len(ranges)} outer rings of the first frames) "
            f"but the rope ({config.rope.length:g} m) and lever arms allow {low:.3g}-{high:.3g} m: camera.K, the marker "
            f"diameters or the conics in other units?", files=("conics.csv", "flight.yaml"))


def check_flight(flight: Flight) -> None:
    """Every check across files, cheapest first; raises :class:`InconsistentFlightError` at the first
    that fails."""
    check_camera(flight.config)
    check_time_bases(flight)
    check_uav_speed(flight.master)
    check_marker_range(flight)
