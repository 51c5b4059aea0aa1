"""The bird's estimate at a survey sensor's own sample times (a magnetometer at 10-1000 Hz).

An estimator writes its samples at its own rate (the UKF at 10 Hz, the smoothers one per camera
frame); a surveyor needs the position at every magnetometer sample, in a known quality.
:func:`samples_at` resamples an estimate with :attr:`Interpolation.MOTION` (cubic in position and
rotation, linear in variance), moves the point to the sensor by its lever arm on the bird, and
flags each sample: inside the estimate, inside a vision outage (the estimate there rests on the
IMU and the rope alone, and its sigmas say how much that is), or outside the estimate's span (no
value: NaN, never an extrapolation).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from fgloc.base.flight.types import POSITION_COLUMNS, Interpolation, Trajectory
from fgloc.base.geometry import so3

ROTATION_STD_COLUMNS = ("roll", "pitch", "yaw")  # the rotation's tangent in G, as the smoothers write it


class SampleStatus(str, Enum):
    """Quality of one resampled value."""

    OK = "ok"
    VISION_OUTAGE = "vision_outage"
    OUTSIDE = "outside"


@dataclass
class SurveySamples:
    """The estimate at the requested times: ``trajectory`` (position of the sensor, R_GL, std of
    east/north/up and, where the estimate has them, roll/pitch/yaw), ``status`` (M,) of
    :class:`SampleStatus` values, and whether a lever arm was applied and whether its sigma
    includes the attitude's share (only when the estimate has rotation sigmas)."""

    trajectory: Trajectory
    status: np.ndarray
    lever_arm: np.ndarray | None = None
    lever_arm_attitude_sigma: bool = False

    def counts(self) -> dict[str, int]:
        """Samples per status."""
        return {s.value: int(np.sum(self.status == s.value)) for s in SampleStatus}


def samples_at(estimate: Trajectory, t: np.ndarray, outages: list[tuple[float, float]] = (),
               lever_arm: np.ndarray | None = None) -> SurveySamples:
    """The estimate at times ``t`` (s, any order), flagged (module docstring). ``outages`` are the
    vision outages (s, start and end); ``lever_arm`` the sensor's position in the bird frame L (m):
    the position becomes ``p_L + R_GL t_LM`` and its variance gains the attitude's share
    ``[R t]x P_theta [R t]x^T`` (diagonal, from std_roll/pitch/yaw in G) when the estimate has it."""
    t = np.asarray(t, dtype=float)
    pose = Trajectory(estimate.t, estimate.position, estimate.quaternion, estimate.velocity,
                      std={name: estimate.std[name] for name in (*POSITION_COLUMNS, *ROTATION_STD_COLUMNS) if name in estimate.std})
    resampled = pose.at(t, Interpolation.MOTION)  # the pose alone: the other columns are not exported
    status = np.full(len(t), SampleStatus.OK.value, dtype=f"<U{max(len(s.value) for s in SampleStatus)}")
    for start, end in outages:
        status[(t > start) & (t < end)] = SampleStatus.VISION_OUTAGE.value
    outside = (t < estimate.t[0]) | (t > estimate.t[-1])
    status[outside] = SampleStatus.OUTSIDE.value
    std = {name: resampled.std[name] for name in (*POSITION_COLUMNS, *ROTATION_STD_COLUMNS) if name in resampled.std}
    with_attitude = False
    if lever_arm is not None:
        arm = so3.quaternion_to_matrix(resampled.quaternion) @ np.asarray(lever_arm, dtype=float)  # R_GL t_LM in G
        resampled.position = resampled.position + arm
        with_attitude = all(name in std for name in ROTATION_STD_COLUMNS) and all(name in std for name in POSITION_COLUMNS)
        if with_attitude:
            # d(R t) = dtheta x (R t) = -[R t]x dtheta for a rotation perturbed in G.
            skew = so3.hat(arm)
            attitude_variance = np.column_stack([std[name] ** 2 for name in ROTATION_STD_COLUMNS])
            added = np.einsum("mij,mj->mi", skew * skew, attitude_variance)
            for k, name in enumerate(POSITION_COLUMNS):
                std[name] = np.sqrt(std[name] ** 2 + added[:, k])
    resampled.position[outside] = np.nan
    resampled.quaternion[outside] = np.nan
    for values in std.values():
        values[outside] = np.nan
    trajectory = Trajectory(t=t.copy(), position=resampled.position, quaternion=resampled.quaternion, std=std)
    return SurveySamples(trajectory, status, None if lever_arm is None else np.asarray(lever_arm, dtype=float), with_attitude)
