"""Output samples of the filter as a :class:`fgloc.base.flight.Trajectory` with std columns."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from fgloc.base.flight import Flight, Trajectory
from fgloc.base.geometry.so3 import xyzw_to_wxyz


def trajectory_from_samples(flight: Flight, t: np.ndarray, rotations: np.ndarray, vectors: np.ndarray,
                            variances: np.ndarray, P_pos: np.ndarray, consider: np.ndarray | None,
                            clock: bool = False, scales: int = 0) -> tuple[Trajectory, np.ndarray]:
    """Estimate trajectory (with std columns) from output samples in the manifold layout: rotations
    (N,3,3), vector parts (N, 10+3m [+6 biases] [+1 time offset, ``clock``]), the diagonals of the
    tangent covariances (N, dim) and their position blocks (N, 3, 3). The time offset (s) is the
    column ``time_offset``; the ``scales`` radius scales after it (one per marker, relative) the
    columns ``radius_scale<id>``."""
    q = xyzw_to_wxyz(Rotation.from_matrix(rotations).as_quat())
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    std = np.sqrt(np.clip(variances, 0.0, None))
    if consider is not None:
        P_pos = P_pos + consider
    columns = {"rope_length": vectors[:, 6]}
    stds = {}
    for k, axis in enumerate("xyz"):
        columns[f"dt_{axis}"] = vectors[:, 7 + k]
        stds[f"dt_{axis}"] = std[:, 10 + k]
    for j, marker in enumerate(flight.config.markers):
        for k, axis in enumerate("xyz"):
            columns[f"tf{marker.id}_{axis}"] = vectors[:, 10 + 3 * j + k]
            stds[f"tf{marker.id}_{axis}"] = std[:, 13 + 3 * j + k]
    m = len(flight.config.markers)
    if scales:
        for j, marker in enumerate(flight.config.markers):
            name = f"radius_scale{marker.id}"
            columns[name], stds[name] = vectors[:, -scales + j], std[:, vectors.shape[1] + 3 - scales + j]
    if clock:
        columns["time_offset"], stds["time_offset"] = vectors[:, -1 - scales], std[:, -1 - scales]
    if vectors.shape[1] - (1 if clock else 0) - scales >= 16 + 3 * m:  # IMU bias states
        b = 10 + 3 * m
        for k, axis in enumerate("xyz"):
            columns[f"bg_{axis}"], stds[f"bg_{axis}"] = vectors[:, b + k], std[:, 3 + b + k]
            columns[f"ba_{axis}"], stds[f"ba_{axis}"] = vectors[:, b + 3 + k], std[:, 3 + b + 3 + k]
    pos_std = np.sqrt(np.diagonal(P_pos, axis1=1, axis2=2))
    std_columns = {"east": pos_std[:, 0], "north": pos_std[:, 1], "up": pos_std[:, 2],
                   "ve": std[:, 6], "vn": std[:, 7], "vu": std[:, 8], "rope_length": std[:, 9]}
    std_columns.update(stds)
    trajectory = Trajectory(t=t, position=vectors[:, 0:3].copy(), quaternion=q, velocity=vectors[:, 3:6].copy(),
                            columns=columns, std=std_columns)
    return trajectory, P_pos
