"""Fiducial fixes from ring conics, and the geometry the filter and the smoother share.

Shared API (used by the UKF in :mod:`fgloc.ukf` and by the factor-graph smoother; keep it stable,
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

1. ``Q = K^T C K`` for each ring; both circle poses per ring (Kanatani; ``circle_poses_batch``).
2. Sign disambiguation: with two markers in the frame, the pair of outer-ring solutions whose
   normals agree best (paper). With one marker, the solution closest to that marker's most recent
   resolved normal (within ``options.temporal_window``); otherwise the two solutions are averaged and
   half their difference enters the covariance (the ambiguity becomes uncertainty, not a guess).
   Each ring then takes its solution closest to the marker's normal.
3. Rings combined by information weighting when their centres agree (squared Mahalanobis distance
   below ``options.ring_gate``). Otherwise (a partial arc or a bad fit on one ring; nothing in the
   conic says which) by default the midpoint with the covariance widened by the disagreement
   (``RingConflict.UNION``; ``OUTER`` keeps the outer ring, ``DROP`` drops the fix).
4. Rolling shutter: the conic's centre row ``v`` is exposed at ``t + readout (v / (height-1) - 0.5)``.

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
from enum import Enum

import numpy as np
from scipy.stats import chi2

from fgloc.flight import Flight, FlightConfig, Ring

# Median of the chi-square distribution with 3 degrees of freedom: the ring-disagreement statistic
# with unit edge noise divided by it gives sigma^2.
_CHI2_3_MEDIAN = float(chi2.ppf(0.5, 3))
# Fallback edge noise (px) when a flight has too few two-ring fixes to self-calibrate.
DEFAULT_EDGE_NOISE_PX = 0.5


class RingConflict(str, Enum):
    """What to do when a marker's two rings disagree (beyond ``ring_gate``)."""

    UNION = "union"  # midpoint, covariance widened by the disagreement (default)
    OUTER = "outer"  # trust the outer (larger) ring
    DROP = "drop"  # no fix from this marker in this frame


class NormalResolution(str, Enum):
    """How the circle-pose sign ambiguity of a fix was resolved."""

    TWO_MARKERS = "two_markers"  # paper: normals of two markers in the same frame agree best
    TEMPORAL = "temporal"  # closest to the same marker's recent resolved normal
    UNRESOLVED = "unresolved"  # both solutions averaged, difference added to the covariance


@dataclass(frozen=True)
class MeasurementOptions:
    """Knobs of :func:`fiducial_fixes`.

    ``edge_noise_px``: one-sigma edge-point noise (px); None self-calibrates from ring disagreement.
    ``edge_spacing_px``: perimeter length (px) per edge point. ``ring_gate``: squared Mahalanobis
    distance below which the two rings are fused (default chi-square 3 dof, 99.9 %).
    ``temporal_window``: s within which a marker's previous normal resolves its sign.
    ``min_score``: conics with a lower score are ignored. ``covariance_floor``: m^2 added to the
    diagonal (model error not captured by edge noise, e.g. sub-pixel bias).
    """

    edge_noise_px: float | None = None
    edge_spacing_px: float = 1.0
    ring_gate: float = float(chi2.ppf(0.999, 3))
    temporal_window: float = 0.5
    min_score: float = -np.inf
    covariance_floor: float = 1e-8
    min_calibration_pairs: int = 20
    ring_conflict: RingConflict = RingConflict.UNION


@dataclass(frozen=True)
class FiducialFix:
    """One marker seen in one frame: the marker centre in the camera frame C.

    ``t`` exposure time of the conic centre's row (s, rolling-shutter corrected); ``t_frame`` the
    frame stamp; ``position_C`` (3,) m; ``covariance_C`` (3, 3) m^2; ``normal_C`` (3,) unit normal
    (toward the camera); ``ring_agreement`` squared Mahalanobis distance between the rings' centres
    (NaN with one ring); ``rings`` the rings fused into the fix; ``conics`` pixel conic (3x3) per ring;
    ``resolution`` how the sign ambiguity was resolved; ``row`` the centre row (px);
    ``edge_noise_px`` the edge noise the covariance was computed with.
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


# --------------------------------------------------------------------------------------------
# Batched conic geometry


def circle_poses_batch(Q: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both circle poses for each of (N, 3, 3) normalized-camera conics: centres (N, 2, 3) and unit
    normals (N, 2, 3), the same two solutions and conventions as
    :func:`fgloc.geometry.conics.circle_poses_from_conic` (``p_z > 0``, ``n_z < 0``). Rows that are
    not images of a circle come back NaN."""
    Q = np.asarray(Q, dtype=float)
    Q = 0.5 * (Q + np.swapaxes(Q, -1, -2))
    Q = Q / np.linalg.norm(Q, axis=(-2, -1), keepdims=True)
    w, V = np.linalg.eigh(Q)
    # Two positive eigenvalues required; flip the sign of conics with one.
    flip = np.sum(w > 0.0, axis=-1) == 1
    w = np.where(flip[:, None], -w[:, ::-1], w)
    V = np.where(flip[:, None, None], V[:, :, ::-1], V)
    valid = (w[:, 2] >= w[:, 1]) & (w[:, 1] > 0.0) & (w[:, 0] < 0.0)
    l1, l2, l3 = w[:, 2], w[:, 1], w[:, 0]
    v1, v3 = V[:, :, 2], V[:, :, 0]
    span = np.where(valid, l1 - l3, 1.0)
    alpha = np.sqrt(np.clip(l1 - l2, 0.0, None) / span)
    beta = np.sqrt(np.clip(l2 - l3, 0.0, None) / span)
    scale = np.asarray(radius, dtype=float) / np.sqrt(np.where(valid, -l1 * l3, 1.0))
    centers = np.empty((len(Q), 2, 3))
    normals = np.empty((len(Q), 2, 3))
    for k, s2 in enumerate((1.0, -1.0)):
        n = alpha[:, None] * v1 + s2 * beta[:, None] * v3
        p = scale[:, None] * (l3[:, None] * alpha[:, None] * v1 + s2 * l1[:, None] * beta[:, None] * v3)
        toward = np.where(n[:, 2] > 0.0, -1.0, 1.0)[:, None]
        n, p = n * toward, p * toward
        p = p * np.where(p[:, 2] < 0.0, -1.0, 1.0)[:, None]
        normals[:, k] = n / np.linalg.norm(n, axis=-1, keepdims=True)
        centers[:, k] = p
    centers[~valid] = np.nan
    normals[~valid] = np.nan
    return centers, normals


def conic_to_theta(C: np.ndarray) -> np.ndarray:
    """(N, 3, 3) ellipse conics to ``theta = (c_u, c_v, A11, A12, A22)`` with
    ``(x - c)^T A (x - c) = 1`` (px, 1/px^2). Non-ellipses give NaN rows."""
    C = np.asarray(C, dtype=float)
    A0 = C[:, :2, :2]
    det = A0[:, 0, 0] * A0[:, 1, 1] - A0[:, 0, 1] ** 2
    ok = det > 0.0
    safe = np.where(ok[:, None, None], A0, np.eye(2))
    c = -np.linalg.solve(safe, C[:, :2, 2:3])[:, :, 0]
    f_center = C[:, 2, 2] + np.einsum("ni,ni->n", C[:, :2, 2], c)
    ok &= f_center * A0[:, 0, 0] < 0.0
    A = safe / np.where(ok, -f_center, 1.0)[:, None, None]
    theta = np.column_stack([c, A[:, 0, 0], A[:, 0, 1], A[:, 1, 1]])
    theta[~ok] = np.nan
    return theta


def theta_to_conic(theta: np.ndarray) -> np.ndarray:
    """Inverse of :func:`conic_to_theta` (unnormalized conics, (N, 3, 3))."""
    c = theta[:, :2]
    A = np.empty((len(theta), 2, 2))
    A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1] = theta[:, 2], theta[:, 3], theta[:, 3], theta[:, 4]
    C = np.empty((len(theta), 3, 3))
    C[:, :2, :2] = A
    Ac = np.einsum("nij,nj->ni", A, c)
    C[:, :2, 2] = C[:, 2, :2] = -Ac
    C[:, 2, 2] = np.einsum("ni,ni->n", c, Ac) - 1.0
    return C


def ellipse_information(theta: np.ndarray, spacing_px: float = 1.0, samples: int = 64) -> np.ndarray:
    """Fisher information (N, 5, 5) of ``theta`` for unit edge-point noise (1 px, isotropic) with one
    edge point every ``spacing_px`` along the perimeter (see the module docstring)."""
    A = np.empty((len(theta), 2, 2))
    A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1] = theta[:, 2], theta[:, 3], theta[:, 3], theta[:, 4]
    w, U = np.linalg.eigh(A)  # A = U diag(w) U^T, semi-axes 1/sqrt(w)
    axes = 1.0 / np.sqrt(np.clip(w, 1e-300, None))
    s = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    local = np.stack([np.cos(s)[None] * axes[:, :1], np.sin(s)[None] * axes[:, 1:]], -1)  # (N, S, 2)
    d = np.einsum("nij,nsj->nsi", U, local)  # x - c
    tangent_local = np.stack([-np.sin(s)[None] * axes[:, :1], np.cos(s)[None] * axes[:, 1:]], -1)
    arc = np.linalg.norm(tangent_local, axis=-1) * (2.0 * np.pi / samples)  # perimeter per sample
    weight = arc / spacing_px  # edge points represented by each sample
    grad = 2.0 * np.einsum("nij,nsj->nsi", A, d)
    dF = np.stack([-grad[..., 0], -grad[..., 1], d[..., 0] ** 2, 2.0 * d[..., 0] * d[..., 1], d[..., 1] ** 2], -1)
    g = dF / np.linalg.norm(grad, axis=-1, keepdims=True)
    return np.einsum("ns,nsi,nsj->nij", weight, g, g)


def _ring_geometry(conics: np.ndarray, radii: np.ndarray, K: np.ndarray, spacing_px: float):
    """Poses, unit-noise position covariances and centre rows of (N,3,3) pixel conics."""
    theta = conic_to_theta(conics)
    Q = np.einsum("ji,njk,kl->nil", K, conics, K)
    centers, normals = circle_poses_batch(Q, radii)
    info = ellipse_information(np.nan_to_num(theta, nan=1.0), spacing_px)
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
            Qm = np.einsum("ji,njk,kl->nil", K, Cm, K)
            cm, nm = circle_poses_batch(Qm, radii)
            # Follow each nominal branch: the perturbed solution with the closer normal.
            dots = np.einsum("nbi,nci->nbc", normals, nm)
            pick = np.argmax(dots, axis=2)  # (N, 2)
            derivative.append(np.take_along_axis(cm, pick[:, :, None], axis=1))
        jac[:, :, :, k] = (derivative[0] - derivative[1]) / (2.0 * step[:, k, None, None])
    info_reg = info + 1e-12 * np.eye(5) * np.trace(info, axis1=1, axis2=2)[:, None, None]
    cov_theta = np.linalg.inv(info_reg)
    cov_theta = np.nan_to_num(cov_theta, nan=0.0)
    cov = np.einsum("nbik,nkl,nbjl->nbij", jac, cov_theta, jac)
    return centers, normals, cov, theta


def _fuse(p1, S1, p2, S2):
    I1, I2 = np.linalg.inv(S1), np.linalg.inv(S2)
    S = np.linalg.inv(I1 + I2)
    return S @ (I1 @ p1 + I2 @ p2), 0.5 * (S + S.T)


@dataclass
class _MarkerObs:
    marker: int
    rings: dict  # Ring -> (centers (2,3), normals (2,3), unit covariances (2,3,3), theta (5,), conic)


def _unit_fixes(flight: Flight, options: MeasurementOptions):
    """Per (frame, marker) observations with unit-noise covariances, grouped by frame."""
    conics = flight.conics
    if conics is None or len(conics) == 0:
        return []
    keep = conics.score >= options.min_score
    conics = conics.select(keep)
    config = flight.config
    radii = np.array([config.marker(int(m)).radius(r) for m, r in zip(conics.marker, conics.ring)])
    matrices = conics.matrices()
    matrices = matrices / np.linalg.norm(matrices, axis=(1, 2), keepdims=True)
    K = config.camera.model.K
    centers, normals, cov, theta = _ring_geometry(matrices, radii, K, options.edge_spacing_px)
    good = np.all(np.isfinite(centers.reshape(len(centers), -1)), axis=1) & np.all(np.isfinite(theta), axis=1)
    frames: dict[int, tuple[float, dict[int, _MarkerObs]]] = {}
    for i in np.flatnonzero(good):
        frame = int(conics.frame[i])
        t_frame, markers = frames.setdefault(frame, (float(conics.t[i]), {}))
        marker = int(conics.marker[i])
        obs = markers.setdefault(marker, _MarkerObs(marker, {}))
        obs.rings[Ring(conics.ring[i])] = (centers[i], normals[i], cov[i], theta[i], matrices[i])
    return sorted(((f, t, m) for f, (t, m) in frames.items()), key=lambda item: item[1])


def _resolve(obs_by_marker: dict[int, _MarkerObs], history: dict[int, tuple[float, np.ndarray]], t: float,
             window: float) -> dict[int, tuple[int | None, NormalResolution]]:
    """Chosen outer-ring (or only ring) solution index per marker, and how it was chosen."""
    def reference(obs: _MarkerObs):
        return obs.rings.get(Ring.OUTER) or obs.rings.get(Ring.INNER)

    result: dict[int, tuple[int | None, NormalResolution]] = {}
    ids = sorted(obs_by_marker)
    if len(ids) >= 2:
        # Paper: the pair of solutions whose normals agree best; with more markers, the first two
        # fix the reference normal and the others follow it.
        ref = {m: reference(obs_by_marker[m]) for m in ids}
        n1, n2 = ref[ids[0]][1], ref[ids[1]][1]
        dots = n1 @ n2.T
        i, j = np.unravel_index(int(np.argmax(dots)), dots.shape)
        normal = n1[i] + n2[j]
        for m in ids:
            result[m] = (int(np.argmax(ref[m][1] @ normal)), NormalResolution.TWO_MARKERS)
        return result
    m = ids[0]
    ref = reference(obs_by_marker[m])
    previous = history.get(m)
    if previous is not None and t - previous[0] <= window:
        return {m: (int(np.argmax(ref[1] @ previous[1])), NormalResolution.TEMPORAL)}
    return {m: (None, NormalResolution.UNRESOLVED)}


def _marker_fix(obs: _MarkerObs, choice: int | None, sigma2: float, options: MeasurementOptions):
    """Position, covariance, normal, ring agreement and rings of one marker in one frame."""
    ref_ring = Ring.OUTER if Ring.OUTER in obs.rings else Ring.INNER
    ref = obs.rings[ref_ring]
    per_ring = {}
    if choice is None:
        normal = ref[1][0] + ref[1][1]
        normal /= np.linalg.norm(normal)
        for ring, (c, n, S, _, _) in obs.rings.items():
            p = 0.5 * (c[0] + c[1])
            half = 0.5 * (c[0] - c[1])
            per_ring[ring] = (p, 0.5 * (S[0] + S[1]) * sigma2 + np.outer(half, half))
    else:
        normal = ref[1][choice]
        for ring, (c, n, S, _, _) in obs.rings.items():
            k = int(np.argmax(n @ normal))
            per_ring[ring] = (c[k], S[k] * sigma2)
    floor = options.covariance_floor * np.eye(3)
    if len(per_ring) == 2:
        (p1, S1), (p2, S2) = per_ring[Ring.OUTER], per_ring[Ring.INNER]
        diff = p1 - p2
        agreement = float(diff @ np.linalg.solve(S1 + S2 + 2 * floor, diff))
        if agreement <= options.ring_gate:
            p, S = _fuse(p1, S1 + floor, p2, S2 + floor)
            return p, S, normal, agreement, (Ring.OUTER, Ring.INNER)
        if options.ring_conflict is RingConflict.OUTER:
            return p1, S1 + floor, normal, agreement, (Ring.OUTER,)
        if options.ring_conflict is RingConflict.DROP:
            return None
        # UNION: one of the two is wrong and nothing says which; the midpoint with half the
        # disagreement as one sigma along it covers both.
        return 0.5 * (p1 + p2), 0.5 * (S1 + S2) + floor + 0.25 * np.outer(diff, diff), normal, agreement, (Ring.OUTER, Ring.INNER)
    (ring, (p, S)), = per_ring.items()
    return p, S + floor, normal, float("nan"), (ring,)


def calibrate_edge_noise(flight: Flight, options: MeasurementOptions = MeasurementOptions()) -> float | None:
    """Edge-point noise (px) that makes the outer/inner ring disagreement chi-square(3) in the median.

    The rings of a marker are independent fits of the same centre, so with unit edge noise their
    squared Mahalanobis distance is ``sigma^2 chi2(3)``; the median ratio estimates ``sigma^2``
    robustly (outliers do not move a median). None if fewer than ``options.min_calibration_pairs``
    frames show both rings of a marker."""
    return _calibrate(_unit_fixes(flight, options), options)


def _calibrate(grouped, options: MeasurementOptions) -> float | None:
    stats = []
    history: dict[int, tuple[float, np.ndarray]] = {}
    for _, t, markers in grouped:
        choices = _resolve(markers, history, t, options.temporal_window)
        for m, (choice, _) in choices.items():
            obs = markers[m]
            if len(obs.rings) != 2 or choice is None:
                continue
            ref = obs.rings[Ring.OUTER]
            normal = ref[1][choice]
            history[m] = (t, normal)
            pr = []
            for ring in (Ring.OUTER, Ring.INNER):
                c, n, S, _, _ = obs.rings[ring]
                k = int(np.argmax(n @ normal))
                pr.append((c[k], S[k]))
            diff = pr[0][0] - pr[1][0]
            stats.append(float(diff @ np.linalg.solve(pr[0][1] + pr[1][1], diff)))
    if len(stats) < options.min_calibration_pairs:
        return None
    return float(np.sqrt(np.median(stats) / _CHI2_3_MEDIAN))


def fiducial_fixes(flight: Flight, options: MeasurementOptions = MeasurementOptions()) -> list[FiducialFix]:
    """Marker-centre fixes in the camera frame from a flight's conics, sorted by exposure time.

    See the module docstring for the steps and the covariance model. Conics that are not images of
    a circle are skipped. Returns an empty list when the flight has no conics."""
    grouped = _unit_fixes(flight, options)
    sigma = options.edge_noise_px
    if sigma is None:
        sigma = _calibrate(grouped, options) or DEFAULT_EDGE_NOISE_PX
    sigma2 = sigma * sigma
    camera = flight.config.camera
    height = camera.model.height
    fixes: list[FiducialFix] = []
    history: dict[int, tuple[float, np.ndarray]] = {}
    for frame, t_frame, markers in grouped:
        choices = _resolve(markers, history, t_frame, options.temporal_window)
        for m, (choice, how) in choices.items():
            obs = markers[m]
            fused = _marker_fix(obs, choice, sigma2, options)
            if fused is None:
                continue
            p, S, normal, agreement, rings = fused
            if choice is not None:
                history[m] = (t_frame, normal)
            row = float(obs.rings[rings[0]][3][1])
            t = t_frame + camera.readout * (row / (height - 1) - 0.5)
            fixes.append(
                FiducialFix(
                    t=t, frame=frame, marker=m, position_C=p, covariance_C=0.5 * (S + S.T), normal_C=normal,
                    ring_agreement=agreement, rings=rings,
                    conics={ring: value[4] for ring, value in obs.rings.items()},
                    resolution=how, t_frame=t_frame, row=row, edge_noise_px=float(sigma),
                )
            )
    fixes.sort(key=lambda fix: (fix.t, fix.marker))
    return fixes


def with_covariance_scale(fixes: list[FiducialFix], scale: float) -> list[FiducialFix]:
    """The same fixes with covariances multiplied by ``scale`` (for sensitivity studies)."""
    return [replace(fix, covariance_C=fix.covariance_C * scale) for fix in fixes]
