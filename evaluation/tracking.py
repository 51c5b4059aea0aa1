"""Metrics of the visual processing module against rendered truth (paper §IV-A).

* Tracker endurance (paper Table "trackers"): a tracker initialized once on a marker and never
  re-detected fails at the first frame where its centre is farther from the true marker centre than
  the true outer radius (it is no longer on the marker). Frames where the truth does not show the
  marker entirely are not judged.
* Success rates (paper Table "VP / VPED"): over every (frame, marker) whose outer ring is in the
  truth, VP succeeds when some ROI of the frame contains the whole true outer ellipse, VPED when the
  output conic of that marker's outer ring (right identity) matches the truth: centre within 10 % of
  the true semi-major axis and both semi-axes within 10 % (and the inner ring, when output, too).

Everything here works on plain arrays and tables (truth from ``truth_conics.csv``, ROIs and conics
from the vision stage), so it imports nothing outside ``fgloc.base.geometry`` and ``fgloc.base.flight``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from fgloc.base.flight import CONIC_COLUMNS, ConicSeries
from fgloc.base.geometry.camera import Camera
from fgloc.base.geometry.conics import coefficients_to_matrix, conic_to_ellipse

# Tolerances of a matching conic, relative to the true semi-major axis / semi-axes.
CENTER_TOLERANCE = 0.10
AXIS_TOLERANCE = 0.10


@dataclass(frozen=True)
class TruthRing:
    """One true ring in one frame: undistorted centre, semi-axes (px) and raw (distorted) centre."""

    frame: int
    marker: int
    ring: str
    center: np.ndarray
    axes: tuple[float, float]
    raw_center: np.ndarray


def read_truth(path: Path | str, camera: Camera) -> dict[tuple[int, int, str], TruthRing]:
    """truth_conics.csv as (frame, marker, ring) -> :class:`TruthRing`."""
    table = pd.read_csv(path)
    truth = {}
    for row in table.itertuples(index=False):
        ellipse = conic_to_ellipse(coefficients_to_matrix(np.array([getattr(row, c) for c in CONIC_COLUMNS], float)))
        center = np.array(ellipse.center)
        raw = camera.distort_pixels(center[None])[0]
        key = (int(row.frame), int(row.marker), str(row.ring).strip())
        truth[key] = TruthRing(key[0], key[1], key[2], center, (ellipse.major, ellipse.minor), raw)
    return truth


@dataclass(frozen=True)
class EnduranceResult:
    """First failure time (s since the tracker's start; the sequence length when it never failed),
    sequence length (s), frames judged and mean frames per second of the tracker updates."""

    failure_time: float
    sequence_time: float
    frames: int
    fps: float
    failed: bool


def first_failure(times: np.ndarray, centers: np.ndarray, truth_centers: np.ndarray, truth_radii: np.ndarray, update_seconds: float) -> EnduranceResult:
    """Endurance of one tracker run: ``centers`` (N, 2) its raw-pixel centres per frame, truth
    centres (N, 2) and outer radii (N,) with NaN where the marker is not judged, ``times`` (N,) the
    frame times (the first is the initialization frame), ``update_seconds`` the total update time."""
    times = np.asarray(times, float)
    error = np.linalg.norm(np.asarray(centers, float) - np.asarray(truth_centers, float), axis=1)
    judged = np.isfinite(error) & np.isfinite(truth_radii)
    failed = judged & (error > truth_radii)
    length = float(times[-1] - times[0]) if len(times) > 1 else 0.0
    fps = (len(times) - 1) / update_seconds if update_seconds > 0 else float("inf")
    if failed.any():
        k = int(np.flatnonzero(failed)[0])
        return EnduranceResult(float(times[k] - times[0]), length, int(judged.sum()), fps, True)
    return EnduranceResult(length, length, int(judged.sum()), fps, False)


def _ellipse_of(coefficients: np.ndarray):
    try:
        return conic_to_ellipse(coefficients_to_matrix(coefficients))
    except Exception:  # a degenerate output conic counts as a wrong one
        return None


def _matches(ellipse, truth: TruthRing) -> bool:
    if ellipse is None:
        return False
    distance = float(np.hypot(ellipse.center[0] - truth.center[0], ellipse.center[1] - truth.center[1]))
    major, minor = truth.axes
    return (
        distance <= CENTER_TOLERANCE * major
        and abs(ellipse.major - major) <= AXIS_TOLERANCE * major
        and abs(ellipse.minor - minor) <= AXIS_TOLERANCE * minor
    )


def success_rates(truth: dict[tuple[int, int, str], TruthRing], regions: pd.DataFrame, conics: ConicSeries, frames: list[int] | None = None) -> dict:
    """VP and VPED success rates (module doc) over ``frames`` (default: every frame with truth).

    ``regions``: one row per ROI with columns frame, x, y (raw centre), half (half side, px);
    ``conics``: the vision output. Also returns the number of judged (frame, marker) pairs, wrong
    conics (output that does not match the truth of its marker and ring) and the median centre error (px)
    of the matched outer conics. A conic with no truth for its (frame, marker, ring) counts as
    wrong when it matches another marker's ring (a swapped identity), else as unjudged (the ring
    is cut by the image border, where the rendered truth has none)."""
    frame_set = set(frames) if frames is not None else {k[0] for k in truth}
    targets = [t for k, t in truth.items() if k[2] == "outer" and k[0] in frame_set]
    by_frame: dict[int, np.ndarray] = {int(f): g[["x", "y", "half"]].to_numpy(float) for f, g in regions.groupby("frame")} if len(regions) else {}
    output: dict[tuple[int, int, str], np.ndarray] = {}
    for k in range(len(conics)):
        output[(int(conics.frame[k]), int(conics.marker[k]), str(conics.ring[k]))] = conics.coefficients[k]
    vp = vped = 0
    errors = []
    for target in targets:
        boxes = by_frame.get(target.frame)
        if boxes is not None:
            margin = np.maximum(np.abs(boxes[:, 0] - target.raw_center[0]), np.abs(boxes[:, 1] - target.raw_center[1])) + target.axes[0]
            vp += bool(np.any(margin <= boxes[:, 2] + 1.0))
        outer = output.get((target.frame, target.marker, "outer"))
        ellipse = _ellipse_of(outer) if outer is not None else None
        ok = _matches(ellipse, target)
        inner_truth = truth.get((target.frame, target.marker, "inner"))
        inner = output.get((target.frame, target.marker, "inner"))
        if ok and inner is not None and inner_truth is not None:
            ok = _matches(_ellipse_of(inner), inner_truth)
        if ok:
            vped += 1
            errors.append(float(np.hypot(ellipse.center[0] - target.center[0], ellipse.center[1] - target.center[1])))
    wrong = unjudged = 0
    for key, coefficients in output.items():
        if key[0] not in frame_set:
            continue
        t = truth.get(key)
        ellipse = _ellipse_of(coefficients)
        if t is not None:
            wrong += not _matches(ellipse, t)
            continue
        # No truth for this ring: the rendered truth holds only rings entirely inside the image,
        # so a marker cut by the image border is not judged, unless the conic is another marker's.
        others = [v for k, v in truth.items() if k[0] == key[0] and k[2] == key[2] and k[1] != key[1]]
        if any(_matches(ellipse, o) for o in others):
            wrong += 1
        else:
            unjudged += 1
    n = len(targets)
    return {
        "judged": n,
        "vp": vp / n if n else float("nan"),
        "vped": vped / n if n else float("nan"),
        "wrong_conics": wrong,
        "unjudged_conics": unjudged,
        "median_center_error_px": float(np.median(errors)) if errors else float("nan"),
    }


def truth_track(truth: dict[tuple[int, int, str], TruthRing], marker: int, frames: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Raw centres (N, 2) and outer radii (N,) of ``marker`` in ``frames`` (NaN where absent)."""
    centers = np.full((len(frames), 2), np.nan)
    radii = np.full(len(frames), np.nan)
    for k, frame in enumerate(frames):
        t = truth.get((int(frame), int(marker), "outer"))
        if t is not None:
            centers[k] = t.raw_center
            radii[k] = float(np.sqrt(t.axes[0] * t.axes[1]))
    return centers, radii
