"""The AHRS heading checked against vision, and corrected when it is off by more than it claims.

A bird AHRS without magnetometer aiding, or one disturbed by the survey payload, can report a
heading off by a constant tens of degrees. Both estimators take their initial attitude and their
attitude factors from the AHRS, so such an offset puts the markers' predicted positions centimetres
to decimetres away from the fixes, and the gates reject most of vision. The two markers give the
bird's heading directly: the vector between their centres, measured in G by the camera, against
the same vector in L rotated by the AHRS attitude. Its median over the flight is a robust
estimate of a constant AHRS heading offset, uncertain by what the marker centres' priors leave
open (the flight's marker prior on each end of a ~0.5 m baseline: several degrees). When the offset
exceeds :data:`OFFSET_SIGMAS` times the combined sigma of the stated AHRS heading and that
uncertainty, the AHRS series is rotated about G's z by it before estimating, and its heading
sigma becomes the combined sigma (what is now known of it). A normal AHRS error of its stated size
is left to the estimators, which model it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fgloc.base.flight import AttitudeSeries, Flight
from fgloc.base.geometry.so3 import wxyz_to_xyzw, xyzw_to_wxyz
from fgloc.estimation.measurements.fixes import (
    ConicObservations,
    FiducialFix,
    MeasurementOptions,
    camera_pose,
    fiducial_fixes,
    fiducial_to_global,
)

ALIGNMENT_SPAN = 60.0  # s of vision from the first conic that judge the AHRS heading (a constant offset shows at once)
OFFSET_SIGMAS = 3.0  # a constant offset beyond this many combined sigmas is corrected
MIN_FRAMES = 10  # frames with both markers needed to judge
MIN_BASELINE = 0.05  # m: horizontal marker separation below which a frame says nothing of heading
CORRELATION_FRAMES = 10.0  # neighbouring frames share errors: count one independent sample per this many


@dataclass(frozen=True)
class HeadingAlignment:
    """Vision-minus-AHRS heading about G's z (rad); its one-sigma from the frames' scatter
    (``sigma``) and from the marker centres' priors (``prior_sigma``), rad; the frames it came
    from; and whether the AHRS was corrected by it."""

    offset: float
    sigma: float
    prior_sigma: float
    frames: int
    applied: bool


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def heading_offsets(flight: Flight, fixes: list[FiducialFix]) -> np.ndarray:
    """Per frame with two markers, the heading (rad) that rotates the AHRS's marker baseline onto the
    camera's, about G's z."""
    config = flight.config
    if len(config.markers) < 2 or len(flight.ahrs.t) < 2:
        return np.zeros(0)
    first, second = config.markers[0], config.markers[1]
    by_frame: dict[int, dict[int, FiducialFix]] = {}
    for fix in fixes:
        by_frame.setdefault(fix.frame, {})[fix.marker] = fix
    pairs = [(f[first.id], f[second.id]) for f in by_frame.values() if first.id in f and second.id in f]
    if not pairs:
        return np.zeros(0)
    t = np.array([0.5 * (a.t + b.t) for a, b in pairs])
    R_GB, p_B = flight.master.interpolate(t)
    R_CG, t_CB = camera_pose(config, R_GB)
    p_first = fiducial_to_global(R_CG, t_CB, p_B, np.array([a.position_C for a, _ in pairs]))
    p_second = fiducial_to_global(R_CG, t_CB, p_B, np.array([b.position_C for _, b in pairs]))
    seen = p_second - p_first
    ahrs = flight.ahrs
    R_GL = Slerp(ahrs.t, Rotation.from_quat(wxyz_to_xyzw(ahrs.quaternion)))(np.clip(t, ahrs.t[0], ahrs.t[-1])).as_matrix()
    predicted = R_GL @ (np.asarray(second.t_LF, float) - np.asarray(first.t_LF, float))
    usable = (np.hypot(seen[:, 0], seen[:, 1]) > MIN_BASELINE) & (np.hypot(predicted[:, 0], predicted[:, 1]) > MIN_BASELINE)
    angle = np.arctan2(seen[:, 1], seen[:, 0]) - np.arctan2(predicted[:, 1], predicted[:, 0])
    return _wrap(angle[usable])


def estimate_heading_offset(flight: Flight, fixes: list[FiducialFix]) -> HeadingAlignment | None:
    """The robust (median) vision-minus-AHRS heading over the flight, or None with too few frames."""
    offsets = heading_offsets(flight, fixes)
    if len(offsets) < MIN_FRAMES:
        return None
    centre = float(np.median(offsets))
    spread = 1.4826 * float(np.median(np.abs(_wrap(offsets - centre))))
    sigma = 1.2533 * spread / np.sqrt(max(len(offsets) / CORRELATION_FRAMES, 1.0))
    first, second = flight.config.markers[0], flight.config.markers[1]
    baseline = np.asarray(second.t_LF, float) - np.asarray(first.t_LF, float)
    prior_sigma = float(np.sqrt(2.0) * flight.config.priors.marker_position / max(float(np.hypot(baseline[0], baseline[1])), MIN_BASELINE))
    return HeadingAlignment(offset=centre, sigma=sigma, prior_sigma=prior_sigma, frames=len(offsets), applied=False)


def rotate_heading(ahrs: AttitudeSeries, offset: float) -> AttitudeSeries:
    """The AHRS series with every attitude turned about G's z by ``offset`` (rad): ``Rz R_GL``."""
    turned = Rotation.from_rotvec([0.0, 0.0, offset]) * Rotation.from_quat(wxyz_to_xyzw(ahrs.quaternion))
    return replace(ahrs, quaternion=xyzw_to_wxyz(turned.as_quat()))


def align_ahrs_heading(flight: Flight, fixes: list[FiducialFix]) -> tuple[Flight, HeadingAlignment | None]:
    """The flight with its AHRS heading corrected (and its heading sigma widened to what is known
    after the correction) when vision shows a constant offset beyond :data:`OFFSET_SIGMAS`
    combined sigmas; otherwise the flight unchanged. Returns the alignment measured (None when
    vision could not judge)."""
    alignment = estimate_heading_offset(flight, fixes)
    if alignment is None:
        return flight, None
    ahrs = flight.config.ahrs
    combined = float(np.sqrt(ahrs.heading_sigma**2 + alignment.prior_sigma**2 + alignment.sigma**2))
    if abs(alignment.offset) <= OFFSET_SIGMAS * combined:
        return flight, alignment
    config = replace(flight.config, ahrs=replace(ahrs, heading_sigma=combined))
    return replace(flight, config=config, ahrs=rotate_heading(flight.ahrs, alignment.offset)), replace(alignment, applied=True)


def align_flight_heading(flight: Flight, options: MeasurementOptions = MeasurementOptions(),
                         observations: ConicObservations | None = None) -> tuple[Flight, HeadingAlignment | None]:
    """:func:`align_ahrs_heading` judged on the fixes of the first :data:`ALIGNMENT_SPAN` seconds of
    vision: what both estimators run on a flight before they use its AHRS. ``observations``: the
    flight's :func:`~fgloc.estimation.measurements.fixes.conic_observations` when the caller has
    them (their first seconds are the sample's own, row for row)."""
    conics = flight.conics
    if conics is None or len(conics) == 0:
        return flight, None
    t_max = conics.t[0] + ALIGNMENT_SPAN
    sample = replace(flight, conics=conics.select(conics.t <= t_max))
    return align_ahrs_heading(flight, fiducial_fixes(sample, options, None if observations is None else observations.until(t_max)))
