"""An estimate against a reference trajectory that is not a simulated truth (another system's
solution, a survey-grade track), the way evo's ``evo_ape`` does it, so that evo users find their
options and their numbers:

* **association** of estimate and reference poses by time: ``nearest`` (evo's ``nearest_time``:
  each pose of the shorter trajectory with the closest pose of the longer within ``t_max_diff`` s,
  after adding ``t_offset`` to the estimate's times) or ``interpolate`` (evo's ``interpolation``:
  the longer trajectory resampled, linearly and by slerp, at the matched times of the shorter);
* **alignment** of the estimate onto the reference: none, SE(3) (Umeyama, evo's ``-a``) or Sim(3)
  (with scale, ``-as``), over the first ``n_to_align`` pairs (all by default);
* **absolute pose error**: the translation error's statistics (evo's ``rmse, mean, median, std,
  min, max, sse``, metres) and the rotation error's angle (degrees), plus RMSE per E/N/U axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from fgloc.base.flight import Trajectory
from fgloc.base.geometry import so3


class Alignment(str, Enum):
    """Alignment of the estimate onto the reference before the errors (evo: none, ``-a``, ``-as``)."""

    NONE = "none"
    SE3 = "se3"
    SIM3 = "sim3"


class Association(str, Enum):
    """How poses are paired in time (evo's ``--sync_method``)."""

    NEAREST = "nearest"
    INTERPOLATE = "interpolate"


@dataclass(frozen=True)
class ReferenceOptions:
    """``t_max_diff`` (s) and ``t_offset`` (s, added to the estimate's times) of the association,
    its ``association`` method, the ``alignment`` and the number of pairs it uses (None: all)."""

    t_max_diff: float = 0.01
    t_offset: float = 0.0
    association: Association = Association.NEAREST
    alignment: Alignment = Alignment.NONE
    n_to_align: int | None = None


@dataclass
class ReferenceEvaluation:
    """The pairs and the errors (module docstring). ``t`` (P,) the estimate's (offset) times of the
    pairs; ``translation_error`` (P, 3) m, reference minus aligned estimate (E, N, U);
    ``rotation_error_deg`` (P,); ``rotation``/``translation``/``scale`` the alignment applied
    (identity for none); ``statistics`` of the translation error norm (m) and of the rotation angle
    (deg); ``rmse_axes`` (3,) m."""

    options: ReferenceOptions
    estimate_poses: int
    reference_poses: int
    t: np.ndarray
    translation_error: np.ndarray
    rotation_error_deg: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    statistics: dict[str, float] = field(default_factory=dict)
    rotation_statistics: dict[str, float] = field(default_factory=dict)
    rmse_axes: np.ndarray | None = None

    @property
    def pairs(self) -> int:
        return len(self.t)


def nearest_pairs(short: np.ndarray, long: np.ndarray, max_diff: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices into ``short`` and ``long`` (sorted times, s) of each ``short`` time's closest
    ``long`` time within ``max_diff`` (the later one wins only when strictly closer, as in evo)."""
    right = np.clip(np.searchsorted(long, short, side="right"), 0, len(long) - 1)
    left = np.clip(right - 1, 0, len(long) - 1)
    upper = long[right] - short
    lower = np.where(right > 0, short - long[left], np.inf)
    take_upper = (upper <= max_diff) & (upper < lower)
    take_lower = ~take_upper & (lower <= max_diff) & (lower <= upper)
    inside = (short >= long[0] - max_diff) & (short <= long[-1] + max_diff)
    keep = inside & (take_upper | take_lower)
    index = np.where(take_upper, right, left)
    return np.flatnonzero(keep), index[keep]


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``R, t, c`` with ``target ~ c R source + t`` for (N, 3) point sets (Umeyama
    1991; the sign fix keeps R a rotation). Raises ValueError when the points are degenerate."""
    mean_s, mean_t = source.mean(axis=0), target.mean(axis=0)
    ds, dt = source - mean_s, target - mean_t
    variance = float(np.mean(np.sum(ds * ds, axis=1)))
    covariance = dt.T @ ds / len(source)
    u, d, vt = np.linalg.svd(covariance)
    if np.count_nonzero(d > np.finfo(float).eps) < 2:
        raise ValueError("the poses are degenerate (on a line or a point): no alignment")
    flip = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        flip[2, 2] = -1.0
    R = u @ flip @ vt
    scale = float(np.trace(np.diag(d) @ flip) / variance) if with_scale else 1.0
    return R, mean_t - scale * R @ mean_s, scale


def _statistics(values: np.ndarray) -> dict[str, float]:
    return {"rmse": float(np.sqrt(np.mean(values**2))), "mean": float(np.mean(values)), "median": float(np.median(values)),
            "std": float(np.std(values)), "min": float(np.min(values)), "max": float(np.max(values)), "sse": float(np.sum(values**2))}


def evaluate_against_reference(estimate: Trajectory, reference: Trajectory, options: ReferenceOptions = ReferenceOptions()) -> ReferenceEvaluation:
    """Associate, align and score (module docstring). Raises ValueError when no pose pairs."""
    est_t = estimate.t + options.t_offset
    estimate_shorter = len(estimate) <= len(reference)
    short_t, long_t = (est_t, reference.t) if estimate_shorter else (reference.t, est_t)
    i_short, i_long = nearest_pairs(short_t, long_t, options.t_max_diff)
    if len(i_short) == 0:
        raise ValueError(f"no poses within {options.t_max_diff} s of each other (time offset {options.t_offset} s)")
    i_est, i_ref = (i_short, i_long) if estimate_shorter else (i_long, i_short)
    p_est, q_est = estimate.position[i_est], estimate.quaternion[i_est]
    p_ref, q_ref = reference.position[i_ref], reference.quaternion[i_ref]
    t = est_t[i_est]
    if options.association is Association.INTERPOLATE:
        # The longer one resampled at the shorter one's matched times (in its own time frame).
        if estimate_shorter:
            resampled = reference.at(est_t[i_est])
            p_ref, q_ref = resampled.position, resampled.quaternion
        else:
            resampled = estimate.at(reference.t[i_ref] - options.t_offset)
            p_est, q_est = resampled.position, resampled.quaternion
            t = reference.t[i_ref]
    R_align, t_align, scale = np.eye(3), np.zeros(3), 1.0
    if options.alignment is not Alignment.NONE:
        n = len(p_est) if options.n_to_align is None else max(1, min(options.n_to_align, len(p_est)))
        R_align, t_align, scale = umeyama(p_est[:n], p_ref[:n], options.alignment is Alignment.SIM3)
    aligned_p = scale * p_est @ R_align.T + t_align
    aligned_R = R_align @ so3.quaternion_to_matrix(q_est)
    error = p_ref - aligned_p
    rotation_error = np.degrees(np.linalg.norm(so3.log(np.swapaxes(so3.quaternion_to_matrix(q_ref), -1, -2) @ aligned_R), axis=1))
    norms = np.linalg.norm(error, axis=1)
    return ReferenceEvaluation(
        options=options, estimate_poses=len(estimate), reference_poses=len(reference), t=t, translation_error=error,
        rotation_error_deg=rotation_error, rotation=R_align, translation=t_align, scale=scale,
        statistics=_statistics(norms), rotation_statistics=_statistics(rotation_error),
        rmse_axes=np.sqrt(np.mean(error**2, axis=0)),
    )


def reference_to_dict(evaluation: ReferenceEvaluation) -> dict:
    """A JSON-ready dict of a reference evaluation (without the per-pair series)."""
    o = evaluation.options
    return {
        "association": {"method": o.association.value, "t_max_diff": o.t_max_diff, "t_offset": o.t_offset,
                        "pairs": evaluation.pairs, "estimate_poses": evaluation.estimate_poses, "reference_poses": evaluation.reference_poses},
        "alignment": {"method": o.alignment.value, "n_to_align": o.n_to_align, "rotation": evaluation.rotation.tolist(),
                      "translation": evaluation.translation.tolist(), "scale": evaluation.scale},
        "ape_translation_m": evaluation.statistics,
        "ape_rotation_deg": evaluation.rotation_statistics,
        "rmse_east_north_up_m": None if evaluation.rmse_axes is None else evaluation.rmse_axes.tolist(),
        "span": [float(evaluation.t[0]), float(evaluation.t[-1])],
    }
