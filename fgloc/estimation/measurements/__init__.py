"""fgloc.estimation.measurements: what the estimators measure, one module per kind of measurement.

* :mod:`.fixes` — the fiducial-fix front end from ring conics (the fixes every estimator shares),
  with the fix geometry (attach point, camera pose, the paper's position model).
* :mod:`.kinds` — :class:`MeasurementKind`, the names of the registered kinds.
* :mod:`.fiducial`, :mod:`.conic`, :mod:`.rope`, :mod:`.ahrs` — one module per kind: its UKF
  measurement function (where the UKF uses it), its graph factor and the factor's vectorized form.
* :mod:`.registry` — the kinds in the order the estimators apply them; the UKF's updates and the
  smoothers' factor lists are derived from it.

The fix front end's public names are exported here (the API the UKF and the smoothers share).
"""

from fgloc.estimation.measurements.fixes import (
    CALIBRATED_FIXES,
    DEFAULT_EDGE_NOISE_PX,
    PRIORS,
    FiducialFix,
    MeasurementOptions,
    NormalResolution,
    NormalSource,
    PriorKnowledge,
    RingConflict,
    attach_point,
    calibrate_edge_noise,
    camera_pose,
    conic_observations,
    ConicObservations,
    fiducial_fixes,
    fiducial_to_global,
    predict_fiducial,
    with_covariance_scale,
)
from fgloc.estimation.measurements.kinds import MeasurementKind

__all__ = [
    "CALIBRATED_FIXES", "DEFAULT_EDGE_NOISE_PX", "PRIORS", "FiducialFix", "MeasurementKind", "MeasurementOptions",
    "NormalResolution", "NormalSource", "PriorKnowledge", "RingConflict", "attach_point", "calibrate_edge_noise",
    "camera_pose", "conic_observations", "ConicObservations", "fiducial_fixes", "fiducial_to_global", "predict_fiducial", "with_covariance_scale",
]
