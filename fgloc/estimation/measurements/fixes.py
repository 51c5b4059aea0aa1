"""Fiducial fixes from ring conics (the front end every estimator shares), and the fix geometry.

Shared API (used by the UKF in :mod:`fgloc.estimation.ukf` and by the factor-graph smoother; keep it stable,
extend only by adding optional fields/arguments):

* :func:`fiducial_fixes` ``(flight, options) -> list[FiducialFix]`` sorted by exposure time ``t``.
  One fix per (frame, marker): the marker centre ``position_C`` in the camera frame C (m), its
  covariance ``covariance_C`` (m^2), the plane normal ``normal_C`` (unit, toward the camera),
  ``ring_agreement`` (squared Mahalanobis distance between the outer- and inner-ring centres, NaN
  with one ring) and the pixel conics that produced it.
* :func:`attach_point` ``p_A = p_B + R_GB p_BA``; :func:`camera_pose` ``R_CG = R_CB R_BG``,
  ``t_CB = -R_CB p_BC``; :func:`predict_fiducial` the paper's position measurement model
  ``y = R_CG (p_L + R_GL t_LF - p_B) + t_CB + dt_CB``. All accept single elements or batches.

Per frame and marker (paper section III-B-1):

1. ``Q = K^T C K`` for each ring; both circle poses per ring (Kanatani; :func:`fgloc.base.geometry.conics.circle_poses_batch`).
2. Sign disambiguation: with two markers in the frame, the pair of outer-ring solutions whose
   normals agree best (paper). With one marker, the solution closest to that marker's most recent
   resolved normal (within ``options.temporal_window``); otherwise the two solutions are averaged and
   half their difference enters the covariance (the ambiguity becomes uncertainty, not a guess).
   Each ring then takes its solution closest to the marker's normal.
3. Rings combined by information weighting when their centres agree (squared Mahalanobis distance
   below ``options.ring_gate``). Otherwise (a partial arc or a bad fit on one ring; nothing in the
   conic says which) by default the midpoint with the covariance widened by the disagreement
   (``RingConflict.UNION``; ``OUTER`` keeps the outer ring, ``DROP`` drops the fix).
4. Rolling shutter: the conic's centre's raw (distorted) row ``v`` is exposed at ``t + readout (v / (height-1) - 0.5)``.

Measurement covariance (first-order propagation of edge-point noise through the pose formula):
the ellipse is parametrised by ``theta = (c_u, c_v, A11, A12, A22)`` with
``(x - c)^T A (x - c) = 1``. Edge points are assumed every ``edge_spacing_px`` along the
perimeter with isotropic noise ``sigma`` (px); the geometric fit's information is
``I = sum_i g_i g_i^T / sigma^2`` with ``g_i = dF/dtheta / |grad_x F|`` the normal displacement of
the curve at point ``i`` per unit parameter change (``F = (x-c)^T A (x-c) - 1``). Then
``Sigma_p = J I^-1 J^T`` with ``J = d p_C / d theta`` by central differences through
``theta -> C -> Q -> p``. Smaller (farther) ellipses have fewer, relatively noisier edge points and a
larger ``dp/dtheta``; oblique views shrink the minor axis and make ``p`` sensitive to it, so the
covariance grows with range and obliquity without a hand-made model. ``sigma`` is either given
(``options.edge_noise_px``) or self-calibrated per flight from the ring disagreement (the two rings
of a marker are independent measurements of the same centre, so the median of their unit-noise
Mahalanobis distances fixes the scale; see :func:`calibrate_edge_noise`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum, IntEnum

import numpy as np

from fgloc.base.flight import Flight, FlightConfig, Ring
from fgloc.base.geometry.camera import Camera
from fgloc.base.geometry.conics import (
    circle_centre_given_normal,
    circle_poses_batch,
    conic_to_theta,
    ellipse_information,
    tangent_basis,
    theta_to_conic,
)
from fgloc.base.geometry.so3 import hat, wxyz_to_xyzw
from fgloc.estimation.measurements.arrays import chi_square_quantile
from fgloc.estimation.measurements.correlation import MIN_PAIRS, INDEPENDENT, CorrelationFactors, correlation_factors, inflate
from fgloc.estimation.measurements.temporal import tolerance, track_expectation

# Median of the chi-square distribution with 3 degrees of freedom: the ring-disagreement statistic
# with unit edge noise divided by it gives sigma^2.
_CHI2_3_MEDIAN = chi_square_quantile(0.5, 3)
# Fallback edge noise (px) when a flight has too few two-ring fixes to self-calibrate.
DEFAULT_EDGE_NOISE_PX = 0.5


class RingConflict(str, Enum):
    """What to do when a marker's two rings disagree (beyond ``ring_gate``)."""

    UNION = "union"  # midpoint, covariance widened by the disagreement (default)
    OUTER = "outer"  # trust the outer (larger) ring
    DROP = "drop"  # no fix from this marker in this frame


class RingUse(IntEnum):
    """Which rings a fix was made from (an int enum: it is held per fix in a numpy array while the
    fixes are built)."""

    OUTER_ONLY = 1  # only the outer ring was seen
    INNER_ONLY = 2  # only the inner ring was seen
    FUSED = 3  # both, information-weighted (their centres agree)
    UNION = 4  # both, midpoint widened by their disagreement (RingConflict.UNION)

    @property
    def rings(self) -> tuple[Ring, ...]:
        return {RingUse.OUTER_ONLY: (Ring.OUTER,), RingUse.INNER_ONLY: (Ring.INNER,)}.get(self, (Ring.OUTER, Ring.INNER))


class NormalResolution(str, Enum):
    """How the circle-pose sign ambiguity of a fix was resolved."""

    TWO_MARKERS = "two_markers"  # paper: normals of two markers in the same frame agree best
    TEMPORAL = "temporal"  # closest to the same marker's recent resolved normal
    UNRESOLVED = "unresolved"  # both solutions averaged, difference added to the covariance
    ATTITUDE = "attitude"  # no ambiguity: the plane normal came from the attitudes (NormalSource.ATTITUDE)


class NormalSource(str, Enum):
    """Where the marker plane's orientation of a fix comes from.

    ``CONIC``: the circle pose's own normal (paper, Kanatani). Its range is biased under edge noise:
    near-frontal views (the bird below a downward camera) turn the noise's ellipticity into an
    apparent tilt, and a tilted circle of the same major axis is nearer, so the range comes out
    short at first order in the noise (measured on simulated flights: -0.08 % outer, -0.44 % inner
    ring, 5-30 mm at 7 m). ``ATTITUDE``: the normal ``+z_L`` in C from the bird's AHRS and the UAV's
    GNSS/INS attitude (``R_CG R_GL e_z``, ~0.2 deg against ~2.5 deg from the conic), and the centre of
    the circle of that orientation in the conic's cone (:func:`circle_centre_given_normal`);
    the attitude error enters the fix covariance. Used only when the flight's data say the attitude
    normal is the more precise one (else the conic's, e.g. with a degraded AHRS)."""

    CONIC = "conic"
    ATTITUDE = "attitude"


@dataclass(frozen=True)
class PriorKnowledge:
    """What every estimator is told before the first measurement, so that the filter and the
    smoothers start from the same knowledge: one-sigma of the virtual rope constraint (m; a taut rope
    under the bird's weight). The priors on the rope length, the camera offset dt and the marker
    centres t_F are the flight's own (flight.yaml ``priors:``, :class:`fgloc.base.flight.Priors`).

    ``radius_scale_sigma`` / ``radius_scale_time`` (relative, s): the Gauss-Markov model of a marker's
    apparent-radius scale error in images, the estimators' optional per-marker state
    (``radius_scale_state``); the fix is ``1 + s`` times the model's along its line of sight.
    Measured on rendered GoPro video against truth (benchmarks/radius_error.py): a slow part of
    0.06 % (median over 16 flight-markers) decaying over ~1 s beside the white part the fix
    covariance holds."""

    rope_sigma: float = 0.005
    radius_scale_sigma: float = 6e-4
    radius_scale_time: float = 1.0


PRIORS = PriorKnowledge()


@dataclass(frozen=True)
class MeasurementOptions:
    """Knobs of :func:`fiducial_fixes`.

    ``edge_noise_px``: one-sigma edge-point noise (px); None self-calibrates from ring disagreement.
    ``edge_spacing_px``: perimeter length (px) per edge point. ``ring_gate``: squared Mahalanobis
    distance below which the two rings are fused (default chi-square 3 dof, 99.9 %).
    ``temporal_window``: s within which a marker's previous normal resolves its sign.
    ``min_score``: conics with a lower score are ignored. ``covariance_floor``: m^2 added to the
    diagonal (model error not captured by edge noise, e.g. sub-pixel bias). ``normal_source``: the
    marker plane's orientation from the conic (paper) or from the attitudes (:class:`NormalSource`).
    ``edge_bias_px``: one-sigma radial shift of all edge points of a ring in a frame (px; the
    detector's systematic edge localization: threshold, blur, print quality), which scales the
    ellipse and moves the centre along the line of sight by ``range * bias / radius_px``; None
    calibrates it together with the edge noise from the rings' disagreement along and across the
    line of sight (:func:`_calibrate`); 0 leaves it out of the covariance.
    ``edge_offset_px``: systematic radial offset of both rings' edges (measured minus true radius,
    px; the same for every ring of the flight: the detector's edge model on blurred or rasterized
    rings, see docs/design.md), removed from every ring's centre before the rings are fused; None
    estimates it per flight from the mean disagreement of the two rings along the line of sight
    (:func:`estimate_edge_offset`); 0 leaves the conics as they are. Only the part that differs
    between the rings is seen by their disagreement: an offset of the same relative size on both
    (a wrong marker scale) is not, and needs a pre-flight calibration of the printed markers.
    ``outlier_window`` (s; None: off), ``outlier_acceleration`` (m/s^2), ``outlier_sigmas``: a fix
    farther from its marker's track than the pendulum's curvature over the window plus this many
    of its own sigmas is dropped (:mod:`fgloc.estimation.measurements.temporal`).
    ``conic_covariance``: a conic that carries its own covariance (conics.csv ``cov_*`` columns, from
    the vision's edge points) uses it for its edge noise instead of the flight's edge model; False
    ignores those columns (the edge model for every conic, as for files without them).
    ``error_correlation``: inflate every fix's covariance by its errors' integrated correlation
    (``1 + 2 sum rho_k``, lags up to ``correlation_window`` s) along and across the line of
    sight, estimated without truth on the flight's own two-ring frames (the series of the rings'
    centre difference), capped at ``correlation_cap``
    (:mod:`fgloc.estimation.measurements.correlation`): time-correlated fix errors then count
    once, not once per fix. ``correlation_lateral`` False applies the range factor alone.
    ``correlation_factor``: a stated factor for both axes instead of the estimate (e.g. from a
    flight with a truth; the estimate sees only the part of the error where the rings differ).
    """

    edge_noise_px: float | None = None
    edge_spacing_px: float = 1.0
    ring_gate: float = chi_square_quantile(0.999, 3)
    temporal_window: float = 0.5
    min_score: float = -np.inf
    covariance_floor: float = 1e-8
    min_calibration_pairs: int = 20
    ring_conflict: RingConflict = RingConflict.UNION
    normal_source: NormalSource = NormalSource.CONIC
    edge_bias_px: float | None = 0.0
    edge_offset_px: float | None = 0.0
    outlier_window: float | None = 0.2
    outlier_acceleration: float = 5.0
    outlier_sigmas: float = 5.0
    conic_covariance: bool = True
    error_correlation: bool = False
    correlation_window: float = 1.0
    correlation_cap: float = 30.0
    correlation_lateral: bool = True
    correlation_factor: float | None = None


CALIBRATED_FIXES = MeasurementOptions(normal_source=NormalSource.ATTITUDE, edge_bias_px=None, edge_offset_px=None)
"""The fix front-end every estimator uses by default (the UKF and the smoothers see the same fixes):
the attitude normal where the flight's data say it is the more precise, the rings' systematic
radial edge offset estimated and removed, and their random radial edge bias calibrated into the
covariance. ``MeasurementOptions()`` is the paper's front-end."""


@dataclass(frozen=True, slots=True)
class FiducialFix:
    """One marker seen in one frame: the marker centre in the camera frame C.

    ``t`` exposure time of the conic centre's row (s, rolling-shutter corrected); ``t_frame`` the
    frame stamp; ``position_C`` (3,) m; ``covariance_C`` (3, 3) m^2; ``normal_C`` (3,) unit normal
    (toward the camera); ``ring_agreement`` squared Mahalanobis distance between the rings' centres
    (NaN with one ring); ``rings`` the rings fused into the fix; ``conics`` pixel conic (3x3) per ring;
    ``resolution`` how the sign ambiguity was resolved; ``row`` the centre row (px);
    ``edge_noise_px`` the edge noise the covariance was computed with, ``edge_bias_px`` the random
    radial edge bias in it, ``edge_offset_px`` the systematic radial edge offset removed.
    """

    t: float
    frame: int
    marker: int
    position_C: np.ndarray
    covariance_C: np.ndarray
    normal_C: np.ndarray
    ring_agreement: float
    rings: tuple[Ring, ...]
    conics: dict[Ring, np.ndarray] = field(repr=False)
    resolution: NormalResolution = NormalResolution.TWO_MARKERS
    t_frame: float = 0.0
    row: float = 0.0
    edge_noise_px: float = DEFAULT_EDGE_NOISE_PX
    edge_bias_px: float = 0.0
    edge_offset_px: float = 0.0
    own_covariance: int = 0  # how many of its conics carried their own covariance
    correlation_range: float = 1.0  # the covariance inflation along the line of sight (error_correlation)
    correlation_lateral: float = 1.0  # ... and across it

    @property
    def range(self) -> float:
        """Distance camera to marker centre (m)."""
        return float(np.linalg.norm(self.position_C))


# --------------------------------------------------------------------------------------------
# Shared geometry


def attach_point(config: FlightConfig, R_GB: np.ndarray, p_B: np.ndarray) -> np.ndarray:
    """Rope attach point in G, ``p_A = p_B + R_GB p_BA`` (single (3,3),(3,) or batches (N,3,3),(N,3))."""
    return np.asarray(p_B) + np.einsum("...ij,j->...i", R_GB, config.rope.p_BA)


def camera_pose(config: FlightConfig, R_GB: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera rotation ``R_CG = R_CB R_BG`` and the translation ``t_CB = -R_CB p_BC`` (camera frame,
    m) of the paper's measurement model, for one (3,3) or (N,3,3) UAV attitude ``R_GB``."""
    R_CB = config.extrinsics.R_BC.T
    R_CG = np.einsum("ij,...kj->...ik", R_CB, R_GB)
    t_CB = -R_CB @ config.extrinsics.p_BC
    return R_CG, t_CB


def predict_fiducial(
    R_CG: np.ndarray,
    t_CB: np.ndarray,
    p_B: np.ndarray,
    R_GL: np.ndarray,
    p_L: np.ndarray,
    t_LF: np.ndarray,
    dt_CB: np.ndarray | None = None,
) -> np.ndarray:
    """Paper's fiducial position measurement ``y = R_CG (p_L + R_GL t_LF - p_B) + t_CB + dt_CB``
    (camera frame, m). Arrays broadcast over leading dimensions (e.g. sigma points)."""
    p_F = p_L + np.einsum("...ij,...j->...i", R_GL, t_LF)
    y = np.einsum("...ij,...j->...i", R_CG, p_F - p_B) + t_CB
    return y if dt_CB is None else y + dt_CB


def fiducial_to_global(R_CG: np.ndarray, t_CB: np.ndarray, p_B: np.ndarray, position_C: np.ndarray,
                       dt_CB: np.ndarray | None = None) -> np.ndarray:
    """Inverse of :func:`predict_fiducial` for the marker centre: ``p_F`` in G (m)."""
    y = position_C - t_CB - (0.0 if dt_CB is None else dt_CB)
    return p_B + np.einsum("...ji,...j->...i", R_CG, y)


def edge_noise_scale(camera: Camera, centers_px: np.ndarray) -> np.ndarray:
    """Factor (N,) by which the lens stretches the edge-point noise of conics centred at (N, 2)
    undistorted pixels: undistortion magnifies the image locally by ``s = det(J)^-1/2`` (``J`` the
    distortion's Jacobian; a fisheye's periphery, s ~ 1.6 at 45 deg), so raw edge points spaced
    ``spacing`` with noise ``sigma`` become points spaced ``s spacing`` with noise ``s sigma``:
    the fit's information drops by ``s^3`` and its standard deviations grow by ``s^1.5``. The
    isotropic ``s`` is the geometric mean of the radial and tangential stretch."""
    normalized = camera.pixels_to_normalized(np.nan_to_num(np.atleast_2d(centers_px)))
    det = np.linalg.det(camera.distortion_jacobian(normalized))
    return np.where(det > 1e-9, np.maximum(det, 1e-9) ** -0.75, 1.0)


def _ring_geometry(conics: np.ndarray, radii: np.ndarray, camera: Camera, spacing_px: float, own: np.ndarray | None = None):
    """Poses, unit-noise position covariances and centre rows of (N,3,3) pixel conics; the unit is
    one raw-image pixel of edge noise (:func:`edge_noise_scale`). With ``own`` (N, 5, 5), the conics'
    own theta covariances (NaN rows: none), also the position covariances they give (N, 2, 3, 3)."""
    K = camera.K
    theta = conic_to_theta(conics)
    Q = K.T @ conics @ K
    centers, normals = circle_poses_batch(Q, radii)
    info = ellipse_information(np.nan_to_num(theta, nan=1.0), spacing_px)
    info = info / edge_noise_scale(camera, theta[:, :2])[:, None, None] ** 2
    # Relative steps: pixels for the centre, a small fraction of A for its entries.
    step = np.column_stack([np.full(len(theta), 1e-3), np.full(len(theta), 1e-3),
                            np.repeat(1e-4 * np.abs(theta[:, [2, 4]]).max(axis=1, keepdims=True), 3, axis=1)])
    step = np.nan_to_num(step, nan=1e-6)
    jac = np.zeros((len(theta), 2, 3, 5))
    for k in range(5):
        derivative = []
        for sign in (1.0, -1.0):
            moved = theta.copy()
            moved[:, k] += sign * step[:, k]
            Cm = theta_to_conic(moved)
            Qm = K.T @ Cm @ K
            cm, nm = circle_poses_batch(Qm, radii)
            # Follow each nominal branch: the perturbed solution with the closer normal.
            dots = normals @ np.swapaxes(nm, 1, 2)
            pick = np.argmax(dots, axis=2)  # (N, 2)
            derivative.append(np.take_along_axis(cm, pick[:, :, None], axis=1))
        jac[:, :, :, k] = (derivative[0] - derivative[1]) / (2.0 * step[:, k, None, None])
    info_reg = info + 1e-12 * np.eye(5) * np.trace(info, axis1=1, axis2=2)[:, None, None]
    cov_theta = np.linalg.inv(info_reg)
    cov_theta = np.nan_to_num(cov_theta, nan=0.0)
    cov = jac @ cov_theta[:, None] @ np.swapaxes(jac, -1, -2)
    own = np.full((len(theta), 5, 5), np.nan) if own is None else own
    cov_own = jac @ np.nan_to_num(own)[:, None] @ np.swapaxes(jac, -1, -2)
    return centers, normals, cov, theta, cov_theta, cov_own


def _attitude_normals(flight: Flight, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marker-plane normals ``+z_L`` in C (N, 3) at times ``t`` from the AHRS (slerp) and the master
    attitude, and their covariances (N, 3, 3): flight.yaml's AHRS and GNSS/INS roll/pitch and heading
    sigmas about G's axes, mapped through ``d(R z) = -hat(R z) dtheta``."""
    from scipy.spatial.transform import Rotation, Slerp

    ahrs = flight.ahrs
    times = np.clip(t, ahrs.t[0], ahrs.t[-1])
    if len(ahrs.t) > 1:
        R_GL = Slerp(ahrs.t, Rotation.from_quat(wxyz_to_xyzw(ahrs.quaternion)))(times).as_matrix()
    else:
        R_GL = np.repeat(ahrs.rotations()[:1], len(t), axis=0)
    R_GB, _ = flight.master.interpolate(t)
    R_CG, _ = camera_pose(flight.config, R_GB)
    z_G = R_GL[:, :, 2]
    a, g = flight.config.ahrs, flight.config.gnss
    S_theta = np.diag([a.roll_pitch_sigma**2 + g.roll_pitch_sigma**2, a.roll_pitch_sigma**2 + g.roll_pitch_sigma**2,
                       a.heading_sigma**2 + g.heading_sigma**2])
    H = hat(z_G)
    S_G = H @ S_theta @ np.swapaxes(H, 1, 2)
    return np.einsum("nij,nj->ni", R_CG, z_G), R_CG @ S_G @ np.swapaxes(R_CG, 1, 2)


def _attitude_geometry(conics: np.ndarray, radii: np.ndarray, normals: np.ndarray, S_normal: np.ndarray,
                       K: np.ndarray, cov_theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres given the normals (:func:`circle_centre_given_normal`) of (N,3,3) pixel conics, their
    unit-edge-noise covariances (``J cov_theta J^T``, ``cov_theta`` the (N,5,5) unit-noise
    covariance of theta, ``J`` by central differences through theta, as for the conic's own pose)
    and the covariance due to the normal's error (``J_n S_normal J_n^T``)."""
    theta = conic_to_theta(conics)
    radii = np.asarray(radii, dtype=float)
    Q = K.T @ conics @ K
    centre = circle_centre_given_normal(Q, normals, radii)
    step = np.column_stack([np.full(len(theta), 1e-3), np.full(len(theta), 1e-3),
                            np.repeat(1e-4 * np.abs(theta[:, [2, 4]]).max(axis=1, keepdims=True), 3, axis=1)])
    step = np.nan_to_num(step, nan=1e-6)
    jac = np.zeros((len(theta), 3, 5))
    for k in range(5):
        moved = [theta.copy(), theta.copy()]
        moved[0][:, k] += step[:, k]
        moved[1][:, k] -= step[:, k]
        plus, minus = (circle_centre_given_normal(K.T @ theta_to_conic(m) @ K, normals, radii) for m in moved)
        jac[:, :, k] = (plus - minus) / (2.0 * step[:, k, None])
    # cov_theta (N, 5, 5), or (N, K, 5, 5) for K covariances of each conic at once.
    cov = np.nan_to_num(np.einsum("nij,n...jk,nlk->n...il", jac, cov_theta, jac), nan=0.0)
    # Normal error: two tangent directions, central differences of the centre.
    e1, e2 = tangent_basis(normals)
    T = np.stack([e1, e2], axis=2)  # (N, 3, 2)
    eps = 1e-4
    J_n = np.zeros((len(theta), 3, 2))
    for j, e in enumerate((e1, e2)):
        plus = circle_centre_given_normal(Q, normals + eps * e, radii)
        minus = circle_centre_given_normal(Q, normals - eps * e, radii)
        J_n[:, :, j] = (plus - minus) / (2.0 * eps)
    S_t = np.swapaxes(T, 1, 2) @ S_normal @ T
    cov_normal = np.nan_to_num(J_n @ S_t @ np.swapaxes(J_n, 1, 2), nan=0.0)
    return centre, cov, cov_normal


def _scale_sensitivity(conics: np.ndarray, radii: np.ndarray, normals: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Centre displacement (N, 3, m/px) per px of radial edge shift of (N,3,3) pixel conics: the
    ellipse scaled about its centre by ``1 + b / rho`` (``rho`` its mean semi-axis), the plane
    orientation held (a uniform scaling does not change the ellipse's shape)."""
    theta = conic_to_theta(conics)
    rho = np.abs(theta[:, 2] * theta[:, 4] - theta[:, 3] ** 2) ** -0.25
    b = 1e-2
    out = []
    for sign in (1.0, -1.0):
        moved = theta.copy()
        moved[:, 2:] /= ((1.0 + sign * b / rho) ** 2)[:, None]
        out.append(circle_centre_given_normal(K.T @ theta_to_conic(moved) @ K, normals, radii))
    return np.nan_to_num((out[0] - out[1]) / (2.0 * b), nan=0.0)


@dataclass
class ConicObservations:
    """One row per (frame, marker) with both rings' candidate solutions (NaN when a ring is absent):
    the per-conic geometry of the fix front end, which depends on the conics, the camera and the
    markers only (not on the AHRS, the master or the calibrated edge noise). It is the costly part
    of :func:`fiducial_fixes`; an estimator computes it once per run (:func:`conic_observations`)
    and hands it to each use of the front end (heading alignment, fixes).

    ``centers``/``normals`` (G, 2 rings, 2 solutions, 3), ``cov`` unit-noise covariances
    (G, 2, 2, 3, 3), ``present`` (G, 2) outer/inner seen, ``row`` (G,) centre row (px) of the
    reference ring, ``conics`` (G, 2, 3, 3) pixel conics; ``key`` the options it was made with
    (``min_score``, ``edge_spacing_px``)."""

    t: np.ndarray
    frame: np.ndarray
    marker: np.ndarray
    centers: np.ndarray
    normals: np.ndarray
    cov: np.ndarray
    present: np.ndarray
    row: np.ndarray
    conics: np.ndarray
    cov_theta: np.ndarray | None = None  # (G, 2, 5, 5) unit-noise covariance of each ring's theta
    own: np.ndarray | None = None  # (G, 2) the ring's conic carries its own covariance
    cov_own: np.ndarray | None = None  # (G, 2, 2, 3, 3) position covariances from the conic's own
    own_theta: np.ndarray | None = None  # (G, 2, 5, 5) the conic's own theta covariance (0 where none)
    key: tuple[float, float, bool] = (-np.inf, 1.0, True)

    def until(self, t_max: float) -> "ConicObservations":
        """The rows of frames stamped at or before ``t_max`` (s): what the conics up to then give,
        row for row (each conic's geometry is its own, and the rows stay in time order)."""
        rows = self.t <= t_max

        def cut(array: np.ndarray | None) -> np.ndarray | None:
            return None if array is None else array[rows]

        return ConicObservations(self.t[rows], self.frame[rows], self.marker[rows], self.centers[rows], self.normals[rows],
                                 self.cov[rows], self.present[rows], self.row[rows], self.conics[rows],
                                 cut(self.cov_theta), cut(self.own), cut(self.cov_own), cut(self.own_theta), self.key)

    @property
    def reference_normals(self) -> np.ndarray:
        """(G, 2, 3) candidate normals of the outer ring, or of the inner one when it is alone."""
        return np.where(self.present[:, 0, None, None], self.normals[:, 0], self.normals[:, 1])


_GEOMETRY_CHUNK = 2048  # conics per call of the per-conic geometry (_ring_geometry, _attitude_geometry, _scale_sensitivity)


def _observation_key(options: MeasurementOptions) -> tuple[float, float, bool]:
    return (float(options.min_score), float(options.edge_spacing_px), bool(options.conic_covariance))


def conic_observations(flight: Flight, options: MeasurementOptions = MeasurementOptions()) -> ConicObservations | None:
    """Batched circle poses of every usable conic, grouped by (frame, marker) (None: no usable conic)."""
    conics = flight.conics
    if conics is None or len(conics) == 0:
        return None
    conics = conics.select(conics.score >= options.min_score)
    config = flight.config
    radius_of = {(m.id, r.value): m.radius(r) for m in config.markers for r in Ring}
    radii = np.array([radius_of[(int(m), str(r))] for m, r in zip(conics.marker, conics.ring)])
    matrices = conics.matrices()
    matrices = matrices / np.linalg.norm(matrices, axis=(1, 2), keepdims=True)
    # The conics' own theta covariances (None: none carry one, NaN rows for each chunk).
    own_all = conics.covariance if options.conic_covariance and conics.covariance is not None else None
    # In chunks of conics: each conic's geometry is its own, and the perturbed poses of a whole
    # 30-minute flight at once took ~2 GB of temporaries. Each chunk goes straight into arrays for
    # the flight, and the groups are scattered in their final (time) order: a list of chunks
    # concatenated and reordered copies held the flight's geometry three times over (30 minutes:
    # 1.1 GB peak for 180 MB of result).
    parts = None
    for i in range(0, len(matrices), _GEOMETRY_CHUNK):
        part = _ring_geometry(matrices[i : i + _GEOMETRY_CHUNK], radii[i : i + _GEOMETRY_CHUNK], config.camera.model, options.edge_spacing_px,
                              np.full((len(matrices[i : i + _GEOMETRY_CHUNK]), 5, 5), np.nan) if own_all is None else own_all[i : i + _GEOMETRY_CHUNK])
        if parts is None:
            parts = [np.empty((len(matrices),) + array.shape[1:], dtype=array.dtype) for array in part]
        for whole, array in zip(parts, part):
            whole[i : i + len(array)] = array
    centers, normals, cov, theta, cov_theta, cov_own = parts
    has_own = np.zeros(len(matrices), bool) if own_all is None else np.all(np.isfinite(own_all.reshape(len(own_all), -1)), axis=1)
    good = np.all(np.isfinite(centers.reshape(len(centers), -1)), axis=1) & np.all(np.isfinite(theta), axis=1)
    idx = np.flatnonzero(good)
    if len(idx) == 0:
        return None
    keys = np.stack([conics.frame[idx], conics.marker[idx]], axis=1)
    unique, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.reshape(-1)
    G = len(unique)
    t = np.zeros(G)
    t[group] = conics.t[idx]
    order = np.lexsort((unique[:, 1], t))
    rank = np.empty(G, dtype=np.intp)
    rank[order] = np.arange(G)
    group = rank[group]  # each group's row in time order
    unique, t = unique[order], t[order]
    ring = (conics.ring[idx] == Ring.INNER.value).astype(int)
    out_centers = np.full((G, 2, 2, 3), np.nan)
    out_normals = np.full((G, 2, 2, 3), np.nan)
    out_cov = np.full((G, 2, 2, 3, 3), np.nan)
    out_conics = np.full((G, 2, 3, 3), np.nan)
    present = np.zeros((G, 2), bool)
    rows = np.full((G, 2), np.nan)
    out_centers[group, ring] = centers[idx]
    out_normals[group, ring] = normals[idx]
    out_cov[group, ring] = cov[idx]
    out_conics[group, ring] = matrices[idx]
    out_cov_theta = np.zeros((G, 2, 5, 5))
    out_cov_theta[group, ring] = cov_theta[idx]
    present[group, ring] = True
    out_own = np.zeros((G, 2), bool)
    out_own[group, ring] = has_own[idx]
    out_cov_own = np.zeros((G, 2, 2, 3, 3))
    out_cov_own[group, ring] = cov_own[idx]
    out_own_theta = np.zeros((G, 2, 5, 5))
    if own_all is not None:
        out_own_theta[group, ring] = np.nan_to_num(own_all[idx])
    # Rolling shutter runs over raw image rows: each centre distorted back into the raw image.
    rows[group, ring] = config.camera.model.distort_pixels(theta[idx, :2])[:, 1]
    row = np.where(present[:, 0], rows[:, 0], rows[:, 1])
    return ConicObservations(t, unique[:, 0], unique[:, 1], out_centers, out_normals, out_cov, present, row, out_conics, out_cov_theta,
                             out_own, out_cov_own, out_own_theta, _observation_key(options))


def _resolve_all(obs: ConicObservations, window: float) -> tuple[np.ndarray, np.ndarray]:
    """Chosen reference solution per (frame, marker) (-1 unresolved) and how (NormalResolution)."""
    G = len(obs.t)
    choice = np.full(G, -1)
    how = np.full(G, NormalResolution.UNRESOLVED.value, dtype=object)
    ref = obs.reference_normals
    # Frames with several markers: the paper's rule on the first two, the others follow.
    frames, start, count = np.unique(obs.frame, return_index=True, return_counts=True)
    multi = count >= 2
    if multi.any():
        a = start[multi]
        b = a + 1
        dots = ref[a] @ np.swapaxes(ref[b], 1, 2)  # (F, 2, 2)
        best = np.argmax(dots.reshape(len(a), 4), axis=1)
        i, j = best // 2, best % 2
        normal = ref[a, i] + ref[b, j]
        for offset in range(int(count.max())):
            has = multi & (count > offset)
            rows = start[has] + offset
            nrm = normal[np.searchsorted(a, start[has])]
            choice[rows] = np.argmax(np.einsum("gki,gi->gk", ref[rows], nrm), axis=1)
            how[rows] = NormalResolution.TWO_MARKERS.value
    # Lone markers: the same marker's latest resolved normal within the window (in time order).
    lone = np.flatnonzero(choice < 0)
    if len(lone):
        last: dict[int, tuple[float, np.ndarray]] = {}
        resolved = np.flatnonzero(choice >= 0)
        pointer = 0
        for g in lone:
            while pointer < len(resolved) and obs.t[resolved[pointer]] <= obs.t[g]:
                r = resolved[pointer]
                last[int(obs.marker[r])] = (obs.t[r], ref[r, choice[r]])
                pointer += 1
            previous = last.get(int(obs.marker[g]))
            if previous is not None and obs.t[g] - previous[0] <= window:
                choice[g] = int(np.argmax(ref[g] @ previous[1]))
                how[g] = NormalResolution.TEMPORAL.value
                last[int(obs.marker[g])] = (obs.t[g], ref[g, choice[g]])
    return choice, how


def _select(obs: ConicObservations, choice: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per ring, the solution matching the marker's chosen normal (averaged when unresolved):
    positions (G, 2, 3), unit-noise covariances (G, 2, 3, 3), the marker normal (G, 3), the
    ambiguity covariance (G, 2, 3, 3; half the solutions' difference, zero when resolved) and the
    covariances from the conics' own (G, 2, 3, 3; zero where a conic has none)."""
    G = len(obs.t)
    ref = obs.reference_normals
    resolved = choice >= 0
    normal = np.where(resolved[:, None], ref[np.arange(G), np.maximum(choice, 0)], ref[:, 0] + ref[:, 1])
    normal = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    k = np.argmax(np.einsum("grsi,gi->grs", np.nan_to_num(obs.normals), normal), axis=2)  # (G, 2)
    g_idx, r_idx = np.meshgrid(np.arange(G), np.arange(2), indexing="ij")
    p = obs.centers[g_idx, r_idx, k]
    S = obs.cov[g_idx, r_idx, k]
    S_own = obs.cov_own[g_idx, r_idx, k]
    ambiguity = np.zeros_like(S)
    if (~resolved).any():
        u = ~resolved
        c = obs.centers[u]  # (U, 2, 2, 3)
        half = 0.5 * (c[:, :, 0] - c[:, :, 1])
        p[u] = 0.5 * (c[:, :, 0] + c[:, :, 1])
        S[u] = 0.5 * (obs.cov[u][:, :, 0] + obs.cov[u][:, :, 1])
        S_own[u] = 0.5 * (obs.cov_own[u][:, :, 0] + obs.cov_own[u][:, :, 1])
        ambiguity[u] = half[..., :, None] * half[..., None, :]
    return p, S, normal, ambiguity, S_own


def _ring_statistics(p: np.ndarray, S: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance between the two rings' centres with unit-noise covariances (G,);
    NaN where a ring is missing."""
    both = present.all(axis=1)
    out = np.full(len(p), np.nan)
    if both.any():
        d = p[both, 0] - p[both, 1]
        out[both] = np.einsum("gi,gi->g", d, np.linalg.solve(S[both, 0] + S[both, 1], d[..., None])[..., 0])
    return out


def estimate_edge_offset(p: np.ndarray, S_unit: np.ndarray, scale: np.ndarray, present: np.ndarray, usable: np.ndarray,
                         min_pairs: int) -> float:
    """Systematic radial edge offset (px, measured minus true radius, common to both rings) from the
    two rings' disagreement ``d = p_outer - p_inner``: an offset ``o`` moves each ring's centre by
    ``o s_ring`` (``s``: :func:`_scale_sensitivity`, along the line of sight and larger for the
    smaller ring), so ``d = o (s_outer - s_inner) + noise``. Per (frame, marker) with both rings the
    one-pair estimate ``o_g = w^T d / w^T w`` (``w = s_outer - s_inner``); their weighted mean with
    weights ``(w^T w)^2 / (w^T S w)`` (``S`` the pair's unit-noise covariance: far and oblique views
    count less), after dropping pairs beyond 3 robust sigmas of the median (a ring on the rope's
    edge). 0 with fewer than ``min_pairs`` pairs."""
    rows = present.all(axis=1) & usable & np.all(np.isfinite(p.reshape(len(p), -1)), axis=1)
    w = scale[:, 0] - scale[:, 1]
    ww = np.einsum("gi,gi->g", w, w)
    rows &= ww > 0.0
    if rows.sum() < min_pairs:
        return 0.0
    w, ww = w[rows], ww[rows]
    d = p[rows, 0] - p[rows, 1]
    one = np.einsum("gi,gi->g", w, d) / ww
    spread = np.einsum("gi,gij,gj->g", w, S_unit[rows, 0] + S_unit[rows, 1], w)
    weight = ww**2 / np.maximum(spread, 1e-300)
    centre = float(np.median(one))
    mad = 1.4826 * float(np.median(np.abs(one - centre)))
    keep = np.abs(one - centre) <= 3.0 * max(mad, 1e-6)
    return float(np.sum(weight[keep] * one[keep]) / np.sum(weight[keep]))


def _without_edge_offset(poses: "_Poses", obs: "ConicObservations", options: MeasurementOptions) -> tuple[np.ndarray, float]:
    """The ring centres (G, 2, 3) with the systematic radial edge offset removed, and the offset (px):
    ``options.edge_offset_px``, or estimated (:func:`estimate_edge_offset`) when None."""
    offset = options.edge_offset_px
    if offset is None:
        offset = estimate_edge_offset(poses.p, poses.S_unit, poses.scale, obs.present, poses.usable, options.min_calibration_pairs)
    return (poses.p - offset * poses.scale if offset != 0.0 else poses.p), float(offset)


def calibrate_edge_noise(flight: Flight, options: MeasurementOptions = MeasurementOptions()) -> float | None:
    """Edge-point noise (px) that makes the outer/inner ring disagreement chi-square(3) in the median.

    The rings of a marker are independent fits of the same centre, so with unit edge noise their
    squared Mahalanobis distance is ``sigma^2 chi2(3)``; the median ratio estimates ``sigma^2``
    robustly (outliers do not move a median). None if fewer than ``options.min_calibration_pairs``
    frames show both rings of a marker with a resolved sign."""
    obs = conic_observations(flight, options)
    if obs is None:
        return None
    choice, _ = _resolve_all(obs, options.temporal_window)
    poses = _poses(flight, obs, choice, options)
    p, _ = _without_edge_offset(poses, obs, options)
    calibrated = _calibrate(p, poses.S_unit, poses.scale, obs.present, poses.usable, options)
    return None if calibrated is None else calibrated[0]


def _calibrate(p: np.ndarray, S_unit: np.ndarray, scale: np.ndarray, present: np.ndarray, usable: np.ndarray,
               options: MeasurementOptions) -> tuple[float, float] | None:
    """Edge noise and edge bias (px) from the two rings' disagreement (None: too few pairs).

    With the bias known (``options.edge_bias_px`` a number) only the edge noise is fitted: the
    median squared Mahalanobis distance equals the chi-square(3) median. With ``edge_bias_px`` None
    both are fitted from the two parts of the disagreement ``d`` that each dominates: across the line
    of sight (the bias moves the centre along it) the median 2-dof statistic fixes the noise, along it
    the median 1-dof statistic fixes the bias; alternated to a fixed point (each median is monotone
    in its own parameter)."""
    from scipy.optimize import brentq

    rows = present.all(axis=1) & usable & np.all(np.isfinite(p.reshape(len(p), -1)), axis=1)
    if rows.sum() < options.min_calibration_pairs:
        return None
    d = p[rows, 0] - p[rows, 1]
    Su = S_unit[rows, 0] + S_unit[rows, 1]
    s0, s1 = scale[rows, 0], scale[rows, 1]
    Sb = s0[:, :, None] * s0[:, None, :] + s1[:, :, None] * s1[:, None, :]
    bias = options.edge_bias_px
    if bias is not None:
        stats = np.einsum("gi,gi->g", d, np.linalg.solve(Su + bias**2 * Sb, d[..., None])[..., 0])
        if bias == 0.0:
            return float(np.sqrt(np.median(stats) / _CHI2_3_MEDIAN)), 0.0
        # The bias term does not scale with the noise: solve median(stat(sigma)) = chi2(3) median.
        ratio = lambda sg: np.median(np.einsum("gi,gi->g", d, np.linalg.solve(sg**2 * Su + bias**2 * Sb, d[..., None])[..., 0])) - _CHI2_3_MEDIAN  # noqa: E731
        return (float(brentq(ratio, 1e-4, 1e3)) if ratio(1e-4) > 0.0 > ratio(1e3) else float(np.sqrt(np.median(stats) / _CHI2_3_MEDIAN))), float(bias)
    u = s0 + s1
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
    P = np.stack(tangent_basis(u), axis=2)  # (G, 3, 2) across the line of sight
    PT = np.swapaxes(P, 1, 2)
    d_across = np.einsum("gji,gj->gi", P, d)
    Su_across, Sb_across = PT @ Su @ P, PT @ Sb @ P
    d_along = np.einsum("gi,gi->g", u, d)
    su_along, sb_along = np.einsum("gi,gij,gj->g", u, Su, u), np.einsum("gi,gij,gj->g", u, Sb, u)
    chi2_2, chi2_1 = chi_square_quantile(0.5, 2), chi_square_quantile(0.5, 1)
    noise, bias = float(np.sqrt(np.median(np.einsum("gi,gi->g", d, np.linalg.solve(Su, d[..., None])[..., 0])) / _CHI2_3_MEDIAN)), 0.0
    for _ in range(20):
        across = lambda sg: np.median(np.einsum("gi,gi->g", d_across, np.linalg.solve(sg**2 * Su_across + bias**2 * Sb_across, d_across[..., None])[..., 0])) - chi2_2  # noqa: E731
        noise_new = float(brentq(across, 1e-4, 1e3)) if across(1e-4) > 0.0 > across(1e3) else noise
        along = lambda sb: np.median(d_along**2 / (noise_new**2 * su_along + sb**2 * sb_along)) - chi2_1  # noqa: E731
        bias_new = float(brentq(along, 0.0, 1e2)) if along(0.0) > 0.0 > along(1e2) else 0.0
        done = abs(noise_new - noise) < 1e-4 * noise and abs(bias_new - bias) < 1e-4 * max(bias, 1e-3)
        noise, bias = noise_new, bias_new
        if done:
            break
    return noise, bias


def _exposure_times(flight: Flight, obs: ConicObservations) -> np.ndarray:
    """Rolling-shutter exposure time of each (frame, marker)'s centre row (s)."""
    camera = flight.config.camera
    return obs.t + camera.readout * (obs.row / (camera.model.height - 1) - 0.5)


def _attitude_normal_better(obs: ConicObservations, choice: np.ndarray, conic_normal: np.ndarray, normals: np.ndarray,
                            S_normal: np.ndarray) -> bool:
    """Whether the attitudes' normal is the more precise one on this flight: the angle between the
    conic's resolved normal and the attitudes' has per-axis variance ``s_conic^2 + s_att^2`` (median
    of the 2-dof squared angle over the chi-square(2) median); ``s_att^2`` is the stated attitude
    variance (mean over the flight). A poor AHRS (e.g. one without a usable magnetometer whose tilt
    suffers from sustained accelerations) keeps the conic's own normal."""
    rows = (choice >= 0) & obs.present[:, 0]
    if rows.sum() < 20:
        return True
    cosine = np.clip(np.einsum("gi,gi->g", conic_normal[rows], normals[rows]), -1.0, 1.0)
    total = float(np.median(np.arccos(cosine) ** 2) / chi_square_quantile(0.5, 2))
    attitude = float(np.mean(np.trace(S_normal[rows], axis1=1, axis2=2)) / 2.0)
    return attitude < total - attitude


@dataclass
class _Poses:
    """Per (frame, marker) and ring, the circle poses a fix is made from (see :func:`_poses`)."""

    p: np.ndarray  # (G, 2, 3) centres
    S_unit: np.ndarray  # (G, 2, 3, 3) unit-edge-noise covariances
    normal: np.ndarray  # (G, 3) the marker plane's normal
    ambiguity: np.ndarray  # (G, 2, 3, 3) sign-ambiguity covariance
    shared: np.ndarray  # (G, 3, 3) covariance common to both rings (the attitude normal's error)
    usable: np.ndarray  # (G,) orientation resolved: usable for the edge-noise calibration
    attitude: np.ndarray  # (G,) the attitude normal was used
    scale: np.ndarray  # (G, 2, 3) centre shift per px of radial edge bias
    S_own: np.ndarray  # (G, 2, 3, 3) covariances from the conics' own (zero where none: obs.own)


def _poses(flight: Flight, obs: ConicObservations, choice: np.ndarray, options: MeasurementOptions) -> _Poses:
    """Per (frame, marker) and ring: centres (G, 2, 3), unit-edge-noise covariances (G, 2, 3, 3),
    the marker normal (G, 3), the sign-ambiguity covariance (G, 2, 3, 3), the covariance shared by
    both rings (G, 3, 3; the attitude normal's error), which rows have a resolved orientation
    (usable for the edge-noise calibration), which use the attitude normal, and the centres' shift
    per px of radial edge bias (G, 2, 3; zero when the bias is not modelled). With
    ``NormalSource.ATTITUDE``, when the attitudes' normal is the more precise one on the flight
    (:func:`_attitude_normal_better`), rows whose attitude-normal centres are all finite use them;
    the others keep the conic's own pose."""
    p, S_unit, normal, ambiguity, S_own = _select(obs, choice)
    G = len(obs.t)
    shared = np.zeros((G, 3, 3))
    usable = choice >= 0
    attitude = np.zeros(G, bool)
    # The rings present, one row each, and their radii (m).
    g_idx, r_idx = np.nonzero(obs.present)
    radius_of = {(m.id, r): m.radius(r) for m in flight.config.markers for r in Ring}
    rings = (Ring.OUTER, Ring.INNER)
    radii = np.array([radius_of[(int(obs.marker[g]), rings[r])] for g, r in zip(g_idx, r_idx)])
    if options.normal_source is NormalSource.ATTITUDE:
        normals, S_normal = _attitude_normals(flight, _exposure_times(flight, obs))
    if options.normal_source is NormalSource.ATTITUDE and _attitude_normal_better(obs, choice, normal, normals, S_normal):
        p_att = np.full((G, 2, 3), np.nan)
        S_att = np.zeros((G, 2, 3, 3))
        S_att_own = np.zeros((G, 2, 3, 3))
        S_n = np.zeros((G, 2, 3, 3))
        # In chunks of rings, each ring's geometry its own: the whole flight's stacked theta
        # covariances and Jacobian temporaries at once were the filter stage's memory peak.
        for i in range(0, len(g_idx), _GEOMETRY_CHUNK):
            g, r = g_idx[i : i + _GEOMETRY_CHUNK], r_idx[i : i + _GEOMETRY_CHUNK]
            p_att[g, r], cov, S_n[g, r] = _attitude_geometry(
                obs.conics[g, r], radii[i : i + _GEOMETRY_CHUNK], normals[g], S_normal[g], flight.config.camera.model.K,
                np.stack([obs.cov_theta[g, r], obs.own_theta[g, r]], axis=1))
            S_att[g, r], S_att_own[g, r] = cov[:, 0], cov[:, 1]
        finite = np.all(np.isfinite(p_att), axis=2) | ~obs.present
        attitude = np.all(finite, axis=1) & (len(g_idx) > 0)
        p[attitude] = np.where(obs.present[attitude, :, None], p_att[attitude], p[attitude])
        S_unit[attitude] = S_att[attitude]
        S_own[attitude] = S_att_own[attitude]
        normal[attitude] = normals[attitude]
        ambiguity[attitude] = 0.0
        count = np.maximum(obs.present.sum(axis=1), 1)[:, None, None]
        shared[attitude] = (S_n.sum(axis=1) / count)[attitude]
        usable = usable | attitude
        del p_att, S_att, S_att_own, S_n, finite
    scale = np.zeros((G, 2, 3))
    if options.edge_bias_px is None or options.edge_bias_px > 0.0 or options.edge_offset_px is None or options.edge_offset_px != 0.0:
        for i in range(0, len(g_idx), _GEOMETRY_CHUNK):
            g, r = g_idx[i : i + _GEOMETRY_CHUNK], r_idx[i : i + _GEOMETRY_CHUNK]
            scale[g, r] = _scale_sensitivity(obs.conics[g, r], radii[i : i + _GEOMETRY_CHUNK], normal[g], flight.config.camera.model.K)
    return _Poses(p, S_unit, normal, ambiguity, shared, usable, attitude, scale, S_own)


def _screen_by_track(flight: Flight, options: MeasurementOptions, t: np.ndarray, marker: np.ndarray, p: np.ndarray,
                     S_ring: np.ndarray, position: np.ndarray, covariance: np.ndarray, rings: np.ndarray,
                     keep: np.ndarray, conflict: np.ndarray) -> None:
    """Drop the fixes their marker's track cannot explain and settle ring conflicts by the track
    (:mod:`fgloc.estimation.measurements.temporal`), in place: a fix whose rings disagree by more
    than a track could tell apart takes the ring the track agrees with, or is dropped when neither
    does; smaller conflicts, and any no track judges, stay the union."""
    R_GB, _ = flight.master.interpolate(t)
    R_CG, t_CB = camera_pose(flight.config, R_GB)
    relative = np.einsum("nji,nj->ni", R_CG, position - t_CB)
    window, a, k = options.outlier_window, options.outlier_acceleration, options.outlier_sigmas
    size = lambda C: np.sqrt(np.trace(C, axis1=-2, axis2=-1))  # noqa: E731
    # Twice: outliers in a row (a tracker that swapped identities for a few frames) skew the first
    # pass's track near them; without them the second pass sees the ones that hid there.
    for _ in range(2):
        track = track_expectation(t, marker, relative, keep & ~conflict, window)
        plain = track.judged & ~conflict
        offset_G = relative - np.nan_to_num(track.expected)
        miss = np.linalg.norm(offset_G, axis=1)
        # The fix's own sigma along the miss (in C): a swap moves a fix sideways, where it is precise.
        along = np.einsum("nij,nj->ni", R_CG, offset_G) / np.maximum(miss, 1e-12)[:, None]
        sigma_along = np.sqrt(np.einsum("ni,nij,nj->n", along, covariance, along))
        used = np.where(track.judged, track.window, window)
        keep &= ~(plain & (miss > tolerance(sigma_along, used, a, k)))
    gross = conflict & (np.linalg.norm(p[:, 0] - p[:, 1], axis=1) > tolerance(size(S_ring).min(axis=1), used, a, k))
    for g in np.flatnonzero(gross & track.judged & keep):
        ring_miss = [np.linalg.norm(R_CG[g].T @ (p[g, j] - t_CB) - track.expected[g]) for j in range(2)]
        best = int(np.argmin(ring_miss))
        if ring_miss[best] <= tolerance(size(S_ring[g, best]), used[g], a, k):
            position[g], covariance[g] = p[g, best], S_ring[g, best]
            rings[g] = RingUse.OUTER_ONLY if best == 0 else RingUse.INNER_ONLY
        else:
            keep[g] = False


def _correlation(options: MeasurementOptions, obs: ConicObservations, p: np.ndarray, S: np.ndarray,
                 usable: np.ndarray) -> CorrelationFactors:
    """The fix errors' integrated correlation from the series of the two rings' centre difference
    (:func:`correlation_factors`), over the frames where both rings were seen and the orientation
    was resolved."""
    both = obs.present.all(axis=1) & usable & np.all(np.isfinite(p), axis=(1, 2))
    stamps = np.unique(obs.t)
    if both.sum() < MIN_PAIRS or len(stamps) < 2:
        return INDEPENDENT
    rate = 1.0 / float(np.median(np.diff(stamps)))
    return correlation_factors(obs.frame[both], obs.marker[both], p[both, 0] - p[both, 1], S[both, 0] + S[both, 1],
                               p[both, 1], max(int(round(options.correlation_window * rate)), 1), options.correlation_cap)


def fiducial_fixes(flight: Flight, options: MeasurementOptions = MeasurementOptions(),
                   observations: ConicObservations | None = None) -> list[FiducialFix]:
    """Marker-centre fixes in the camera frame from a flight's conics, sorted by exposure time.

    See the module docstring for the steps and the covariance model. Conics that are not images of
    a circle are skipped. Returns an empty list when the flight has no conics. ``observations``:
    the flight's :func:`conic_observations`, when already computed (with other options' score
    threshold or edge spacing they are recomputed)."""
    obs = observations if observations is not None and observations.key == _observation_key(options) \
        else conic_observations(flight, options)
    if obs is None:
        return []
    choice, how = _resolve_all(obs, options.temporal_window)
    poses = _poses(flight, obs, choice, options)
    p, S_unit, normal, ambiguity, shared, usable, attitude, scale = (
        poses.p, poses.S_unit, poses.normal, poses.ambiguity, poses.shared, poses.usable, poses.attitude, poses.scale)
    how[attitude] = NormalResolution.ATTITUDE.value
    p, offset = _without_edge_offset(poses, obs, options)
    sigma, bias = options.edge_noise_px, options.edge_bias_px
    if sigma is None or bias is None:
        calibrated = _calibrate(p, S_unit, scale, obs.present, usable,
                                options if sigma is None else replace(options, edge_bias_px=None))
        if sigma is None:
            sigma = calibrated[0] if calibrated is not None else DEFAULT_EDGE_NOISE_PX
        if bias is None:
            bias = calibrated[1] if calibrated is not None else 0.0
    sigma2 = sigma * sigma
    # A conic that carries its own covariance (conics.csv cov_* columns) states its edge noise
    # itself; the others take the flight's calibrated edge model. The radial bias and the sign
    # ambiguity are not in a single fit's residuals and are added to both.
    noise = np.where(obs.own[..., None, None], poses.S_own, S_unit * sigma2)
    S = noise + ambiguity + bias**2 * scale[..., :, None] * scale[..., None, :]
    floor = options.covariance_floor * np.eye(3)
    G = len(obs.t)
    both = obs.present.all(axis=1)
    agreement = np.full(G, np.nan)
    agreement[both] = _ring_statistics(p[both], S[both] + 2 * floor, obs.present[both])
    position = np.where(obs.present[:, 0, None], p[:, 0], p[:, 1])
    covariance = np.where(obs.present[:, 0, None, None], S[:, 0], S[:, 1]) + floor
    rings = np.where(obs.present[:, 0], RingUse.OUTER_ONLY, RingUse.INNER_ONLY)
    keep = np.ones(G, bool)
    fuse = both & (agreement <= options.ring_gate)
    if fuse.any():
        I1 = np.linalg.inv(S[fuse, 0] + floor)
        I2 = np.linalg.inv(S[fuse, 1] + floor)
        fused = np.linalg.inv(I1 + I2)
        covariance[fuse] = 0.5 * (fused + np.swapaxes(fused, 1, 2))
        position[fuse] = (fused @ ((I1 @ p[fuse, 0][..., None]) + (I2 @ p[fuse, 1][..., None])))[..., 0]
        rings[fuse] = RingUse.FUSED
        del I1, I2, fused
    conflict = both & ~(agreement <= options.ring_gate)
    if conflict.any():
        if options.ring_conflict is RingConflict.DROP:
            keep &= ~conflict
        elif options.ring_conflict is RingConflict.UNION:
            # One ring is wrong and nothing says which: the midpoint, with half the disagreement as
            # one sigma along it.
            d = p[conflict, 0] - p[conflict, 1]
            position[conflict] = 0.5 * (p[conflict, 0] + p[conflict, 1])
            covariance[conflict] = 0.5 * (S[conflict, 0] + S[conflict, 1]) + floor + 0.25 * d[:, :, None] * d[:, None, :]
            rings[conflict] = RingUse.UNION
    # The attitude normal's error is common to both rings: it is not in their disagreement and not
    # reduced by fusing them.
    covariance = covariance + shared
    t = _exposure_times(flight, obs)
    if options.outlier_window is not None:
        _screen_by_track(flight, options, t, obs.marker, p, S + floor + shared[:, None], position, covariance, rings, keep, conflict)
    factors = INDEPENDENT
    if options.error_correlation:
        factors = _correlation(options, obs, p, S, usable) if options.correlation_factor is None else \
            CorrelationFactors(max(options.correlation_factor, 1.0), max(options.correlation_factor, 1.0), 0, 0, 0)
        applied = factors if options.correlation_lateral else replace(factors, lateral=1.0)
        covariance[keep] = inflate(position[keep], covariance[keep], applied)
    # The per-ring arrays are done with: freed before the records are built, where the filter
    # stage's peak memory is (each (G, 2, 3, 3) array is ~15 MB at 30 minutes).
    del poses, p, S_unit, S, noise, ambiguity, shared, scale, usable, attitude
    fixes = []
    kept = np.flatnonzero(keep)
    # Made in their final order, by exposure time then marker (a stable sort, as list.sort was):
    # sorting the records afterwards held a key tuple per fix at the front end's memory peak.
    kept = kept[np.lexsort((obs.marker[kept], t[kept]))]
    # Per-fix values as Python lists first: indexing numpy arrays element by element was most of
    # this loop's time.
    present = obs.present[kept].tolist()
    own = np.sum(obs.own[kept] & obs.present[kept], axis=1).tolist()
    ring_tuples = {int(u): RingUse(int(u)).rings for u in np.unique(rings[kept])}
    resolutions = {h: NormalResolution(h) for h in set(how[kept].tolist())}
    for g, t_g, frame, marker, agree, use, h, t_frame, row, seen, n_own in zip(
            kept.tolist(), t[kept].tolist(), obs.frame[kept].tolist(), obs.marker[kept].tolist(), agreement[kept].tolist(),
            rings[kept].tolist(), how[kept].tolist(), obs.t[kept].tolist(), obs.row[kept].tolist(), present, own):
        fixes.append(FiducialFix(
            t=t_g, frame=int(frame), marker=int(marker), position_C=position[g],
            covariance_C=covariance[g], normal_C=normal[g], ring_agreement=agree,
            rings=ring_tuples[int(use)],
            conics={r: obs.conics[g, k] for k, r in enumerate((Ring.OUTER, Ring.INNER)) if seen[k]},
            resolution=resolutions[h], t_frame=t_frame, row=row,
            edge_noise_px=float(sigma), edge_bias_px=float(bias), edge_offset_px=float(offset),
            own_covariance=int(n_own),
            correlation_range=factors.range, correlation_lateral=factors.lateral,
        ))
    return fixes


def with_covariance_scale(fixes: list[FiducialFix], scale: float) -> list[FiducialFix]:
    """The same fixes with covariances multiplied by ``scale`` (for sensitivity studies)."""
    return [replace(fix, covariance_C=fix.covariance_C * scale) for fix in fixes]
