"""Camera-to-IMU clock offset from the data (``fgloc sync``): the bird's rotation seen by the camera
against the rotation its own gyro measured.

Per frame, the two markers' outer conics give the bird's attitude in the camera, ``R_CL``: the
rings' common plane normal is ``z_L`` and the line between the two centres is the markers' baseline
``t_LF2 - t_LF1`` (circle pose, paper section III-B). Over a lag of a few frames the bird turns by
``dR_vis = R_GL(k)^T R_GL(k+m)`` with ``R_GL = R_GB(t + tau) R_BC R_CL``, while the integrated gyro
says ``dR_imu(t_k + tau, t_k+m + tau)``. Both agree only at the true offset ``tau`` (exposure time
= frame time + tau): the offset is the minimum over a search window of a robust mean of
``|log(dR_vis^T dR_imu)|^2``, found on a coarse grid, refined on a fine one and by a parabola.

Its standard error is the Gauss-Newton one of that least-squares problem at the minimum (residual
variance over the squared sensitivity of the residuals to tau); the two halves of the flight are
solved apart as a check; the contrast is the cost at the minimum over the lowest cost farther than
a pendulum-free distance from it (near 1: another offset explains the data as well). The swing and
yaw of a hanging bird, gusts and the UAV's turns make the rotation signal aperiodic enough for one
clear minimum within a few seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fgloc.base.errors import EstimationError
from fgloc.base.flight import Flight, Ring
from fgloc.base.geometry.conics import circle_poses_batch, normalize_conics, pixel_to_normalized_conic
from fgloc.base.geometry.so3 import wxyz_to_xyzw

TRIM = 0.9  # share of the residuals kept in the robust mean (the rest: misfitted conics, swaps)
COARSE_STEP = 0.01  # s
FINE_STEP = 0.001  # s
DISTINCT = 0.25  # s: minima closer than this to the best one are the same minimum


@dataclass(frozen=True)
class SyncOptions:
    """Search window (s, either sign), lag between compared frames (s), least frames needed."""

    max_offset: float = 3.0
    lag: float = 0.3
    min_pairs: int = 50


@dataclass(frozen=True)
class SyncResult:
    """The offset to add to the camera's frame times (s, exposure = frame time + offset), its
    standard error (s), the frame period (s), the contrast of the minimum (module doc; lower is
    clearer), the offsets of the two halves (s), the frame pairs used, and whether the estimate is
    to be trusted (standard error under a fifth of a frame, contrast under 0.5, halves within a
    frame of each other)."""

    offset: float
    std: float
    frame_period: float
    contrast: float
    halves: tuple[float, float]
    pairs: int
    confident: bool


def camera_attitudes(flight: Flight) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame numbers, exposure times (the frame time moved to the markers' rows under the rolling
    shutter) and ``R_CL`` (N, 3, 3) of every frame in which both of the first two markers' outer
    rings were measured (the solution pair whose normals agree best)."""
    if flight.conics is None or len(flight.config.markers) < 2:
        raise EstimationError("clock sync needs conics.csv and two markers in flight.yaml")
    first, second = flight.config.markers[:2]
    conics = flight.conics
    K = flight.config.camera.model.K
    poses = {}
    for marker in (first, second):
        rows = np.flatnonzero((conics.marker == marker.id) & (conics.ring == Ring.OUTER.value))
        Q, ok = normalize_conics(np.array([pixel_to_normalized_conic(C, K) for C in conics.matrices()[rows]]) if len(rows) else np.zeros((0, 3, 3)))
        centres, normals = circle_poses_batch(Q, np.full(len(rows), marker.radius(Ring.OUTER)))
        keep = ok & np.isfinite(centres).all(axis=(1, 2))
        poses[marker.id] = {int(f): (c, n, t) for f, c, n, t in zip(conics.frame[rows][keep], centres[keep], normals[keep], conics.t[rows][keep])}
    common = sorted(set(poses[first.id]) & set(poses[second.id]))
    if not common:
        raise EstimationError("no frame has both markers' outer rings: nothing to align the clocks with")
    baseline_L = np.asarray(second.t_LF, float) - np.asarray(first.t_LF, float)
    E = _frame(np.array([0.0, 0.0, 1.0]), baseline_L)
    frames, times, R_CL, centres = [], [], [], []
    for f in common:
        c1, n1, t = poses[first.id][f]
        c2, n2, _ = poses[second.id][f]
        i, j = np.unravel_index(int(np.argmax(n1 @ n2.T)), (2, 2))
        normal = n1[i] + n2[j]
        R_CL.append(_frame(normal, c2[j] - c1[i]) @ E.T)  # circle normals point toward the camera, as +z_L does
        frames.append(f)
        times.append(t)
        centres.append(0.5 * (c1[i] + c2[j]))
    # Rolling shutter: the markers were exposed when their rows were read, not at the centre row.
    camera = flight.config.camera
    rows = camera.model.project(np.array(centres), distorted=True)[:, 1]
    times = np.array(times) + camera.readout * (rows / (camera.model.height - 1) - 0.5)
    return np.array(frames), times, np.array(R_CL)


def _frame(z: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Orthonormal axes (columns) with the third along ``z`` and the first toward ``x``."""
    z = z / np.linalg.norm(z)
    x = x - (x @ z) * z
    x = x / np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def integrated_gyro(flight: Flight) -> Slerp:
    """The bird's attitude from its gyro alone (arbitrary start), as an interpolant over the IMU
    times; each sample is the mean rate over [t_k, t_k+1] (the flight format's convention)."""
    imu = flight.imu
    steps = Rotation.from_rotvec(imu.gyro[:-1] * np.diff(imu.t)[:, None])
    q = np.empty((len(imu.t), 4))
    current = Rotation.identity()
    q[0] = current.as_quat()
    for k, step in enumerate(steps):
        current = current * step
        q[k + 1] = current.as_quat()
    return Slerp(imu.t, Rotation.from_quat(q))


@dataclass
class _Problem:
    """Everything the cost of an offset needs, precomputed. ``weights``: per-axis inverse variances
    of the residual (the rings' normal is far noisier than the baseline between the markers)."""

    t0: np.ndarray  # frame times of the pairs' first and second frames
    t1: np.ndarray
    R0: np.ndarray  # R_BC R_CL of both frames
    R1: np.ndarray
    uav: Slerp
    gyro: Slerp
    span: tuple[float, float]
    weights: np.ndarray = field(default_factory=lambda: np.ones(3))

    def residuals(self, tau: float, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """(N, 3) ``log(dR_vis^T dR_imu)`` (rad) of the pairs ``rows`` at offset ``tau``."""
        a = np.clip(self.t0[rows] + tau, *self.span)
        b = np.clip(self.t1[rows] + tau, *self.span)
        G0, G1 = self.uav(a).as_matrix() @ self.R0[rows], self.uav(b).as_matrix() @ self.R1[rows]
        vision = np.swapaxes(G0, 1, 2) @ G1
        imu = (self.gyro(a).inv() * self.gyro(b)).as_matrix()
        return Rotation.from_matrix(np.swapaxes(vision, 1, 2) @ imu).as_rotvec()

    def cost(self, tau: float, rows: np.ndarray | slice = slice(None)) -> float:
        """Trimmed mean of the weighted squared residuals."""
        squared = np.sort(np.sum(self.weights * self.residuals(tau, rows) ** 2, axis=1))
        return float(np.mean(squared[: max(1, int(TRIM * len(squared)))]))


def _problem(flight: Flight, options: SyncOptions) -> tuple[_Problem, float]:
    frames, times, R_CL = camera_attitudes(flight)
    period = 1.0 / flight.config.camera.fps
    lag = max(1, int(round(options.lag / period)))
    index = {f: k for k, f in enumerate(frames)}
    first = np.array([k for k, f in enumerate(frames) if f + lag in index], dtype=int)
    if len(first) < options.min_pairs:
        raise EstimationError(f"only {len(first)} frame pairs {lag} frames apart see both markers (need {options.min_pairs})")
    second = np.array([index[frames[k] + lag] for k in first])
    R_BC = flight.config.extrinsics.R_BC
    master = flight.master
    uav = Slerp(master.t, Rotation.from_quat(wxyz_to_xyzw(master.quaternion)))
    span = (max(flight.imu.t[0], master.t[0]), min(flight.imu.t[-1], master.t[-1]))
    # Pairs that leave the IMU's span under some offset of the window would be clamped: keep the rest.
    inside = (times[first] - options.max_offset >= span[0]) & (times[second] + options.max_offset <= span[1])
    if inside.sum() < options.min_pairs:
        inside = (times[first] >= span[0]) & (times[second] <= span[1])
    first, second = first[inside], second[inside]
    if len(first) < options.min_pairs:
        raise EstimationError(f"only {len(first)} frame pairs fall inside the IMU's time span (need {options.min_pairs})")
    return _Problem(times[first], times[second], R_BC @ R_CL[first], R_BC @ R_CL[second], uav, integrated_gyro(flight), span), period


def _grid(problem: _Problem, centre: float, window: float, step: float, rows: np.ndarray | slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
    grid = np.arange(centre - window, centre + window + 1e-9, step)
    return grid, np.array([problem.cost(tau, rows) for tau in grid])


def _refine(problem: _Problem, centre: float, rows: np.ndarray | slice = slice(None)) -> float:
    """The minimum near ``centre``: a fine grid, then a parabola through its lowest three."""
    fine, costs = _grid(problem, centre, 2 * COARSE_STEP, FINE_STEP, rows)
    k = int(np.clip(np.argmin(costs), 1, len(fine) - 2))
    c0, c1, c2 = costs[k - 1 : k + 2]
    curvature = c0 - 2 * c1 + c2
    shift = 0.5 * (c0 - c2) / curvature if curvature > 0 else 0.0
    return float(fine[k] + np.clip(shift, -1.0, 1.0) * FINE_STEP)


def estimate_time_offset(flight: Flight, options: SyncOptions = SyncOptions()) -> SyncResult:
    """The camera clock's offset against the IMU/UAV clock (module doc)."""
    problem, period = _problem(flight, options)
    n = len(problem.t0)
    # Coarse search on every 4th pair, where the basin (a few tenths of a second wide) is all that matters.
    grid, costs = _grid(problem, 0.0, options.max_offset, 2 * COARSE_STEP, np.arange(0, n, 4))
    start = float(grid[int(np.argmin(costs))])
    # Per-axis weights from the residuals there, then the search again, weighted: the contrast from
    # the whole window, the minimum from around the start.
    r = problem.residuals(start)
    scale = np.median(np.abs(r), axis=0) * 1.4826
    problem.weights = 1.0 / np.maximum(scale, 1e-9) ** 2
    grid, costs = _grid(problem, 0.0, options.max_offset, 2 * COARSE_STEP, np.arange(0, n, 4))
    local, local_costs = _grid(problem, start, 4 * COARSE_STEP, COARSE_STEP)
    tau = _refine(problem, float(local[int(np.argmin(local_costs))]))
    far = np.abs(grid - tau) > DISTINCT
    contrast = float(costs[~far].min() / costs[far].min()) if far.any() and (~far).any() else 1.0
    # Gauss-Newton standard error on the kept residuals (weighted).
    w = np.sqrt(problem.weights)
    r = problem.residuals(tau) * w
    kept = np.argsort(np.sum(r**2, axis=1))[: max(2, int(TRIM * len(r)))]
    h = FINE_STEP
    J = (problem.residuals(tau + h, kept) - problem.residuals(tau - h, kept)) * w / (2 * h)
    variance = float(np.sum(r[kept] ** 2) / (r[kept].size - 1))
    std = float(np.sqrt(variance / max(np.sum(J**2), 1e-300)))
    halves = tuple(_refine(problem, tau, rows) for rows in (np.arange(n // 2), np.arange(n // 2, n)))
    confident = std < period / 5 and contrast < 0.5 and abs(halves[0] - halves[1]) < period
    return SyncResult(tau, std, period, contrast, halves, n, bool(confident))
