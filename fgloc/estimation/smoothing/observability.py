"""What a flight can tell about its parameters: the Fisher information of the batch graph at a
trajectory (the truth of a planned flight, or an estimate), the parameters' joint covariance, its
weakest directions with names ("l - dt_z"), the information of sliding windows (numerical rank and
condition) and the excitation that separates the rope length from the lever arm (the spread of the
rope's direction seen from the camera).

Why the directions are named: vision and the rope pin the sum of the rope length and the lever arm's
z (a marker 7 m below the camera moves by dl + dt_z along the optical axis), and only a rope that
changes direction in the camera frame (a tilted rope moves the marker sideways by dl, not by dt_z)
separates them. The paper's Lie-derivative rank is structural (any excitation, however small); the
windows here say how much each direction is determined, in units of the prior: an eigenvalue of
the window's information scaled by the prior covariance is ``(prior sigma / sigma from the window
alone)^2`` along its direction, so 1 means the window teaches as much as the prior already knew.

All parameter directions are in metres (rope length, dt, marker centres); the residual camera time
offset (s) is marginalized out of them and reported by its own sigma.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import scipy.sparse as sp
from scipy.linalg import LinAlgError, cho_solve_banded
from threadpoolctl import threadpool_limits

from fgloc.base.errors import EstimationError
from fgloc.base.flight import Flight, Trajectory
from fgloc.estimation.measurements import attach_point, camera_pose
from fgloc.estimation.smoothing.graph import FlightGraph

AXES = "xyz"
#: Scaled eigenvalues below this fraction of the largest are numerically zero (double precision on
#: a matrix whose physical condition reaches 1e13 leaves about three digits).
NUMERICAL_RANK_TOLERANCE = 1e-10
#: Regularization (1/m^2, per keyframe) of a window's information so that its factor exists where
#: a direction is not observed at all: a 1000 m sigma per keyframe, far below any measurement.
WINDOW_REGULARIZATION = 1e-6


def block_parameter_names(graph: FlightGraph) -> tuple[str, ...]:
    """Names of the parameter block of a keyframe, in the graph's key order
    (:meth:`Keys.parameters_of`): ``l, dt_x, dt_y, dt_z, t_F, tf<id>_x ...``."""
    names = ["l", *(f"dt_{a}" for a in AXES), "t_F"]
    for marker in graph.keys.marker_ids:
        names += [f"tf{marker}_{a}" for a in AXES]
    return tuple(names)


def prior_sigmas(graph: FlightGraph) -> np.ndarray:
    """The parameter block's prior one-sigmas (m; s for t_F), in :func:`block_parameter_names` order."""
    rope, offset, marker = graph.parameter_prior_sigmas()
    values = [rope, offset, offset, offset, graph.options.time_offset_prior_sigma]
    return np.array(values + [marker] * (3 * len(graph.keys.marker_ids)))


@dataclass(frozen=True)
class Direction:
    """A direction of the metre-unit parameters (unit ``vector`` over ``names``): ``label`` its
    dominant components (``"l - dt_z"``), ``sigma`` (m) of the estimate along it and ``prior_sigma``
    (m) of the prior along it; ``ratio`` near 1: the flight did not determine it."""

    label: str
    vector: np.ndarray
    sigma: float
    prior_sigma: float

    @property
    def ratio(self) -> float:
        return self.sigma / self.prior_sigma


@dataclass(frozen=True)
class WindowInformation:
    """The information of one sliding window's measurements alone (no priors) on the parameters
    (metre units), scaled by the prior covariance: ``eigenvalues`` (descending; each is (prior sigma
    / window sigma)^2 along its direction), ``rank`` (numerical: above
    :data:`NUMERICAL_RANK_TOLERANCE` of the largest), ``determined`` (directions with eigenvalue >= 1:
    the window alone knows them at least as well as the prior), ``condition`` (largest over
    smallest eigenvalue) and the ``weakest`` direction's label."""

    t_start: float
    t_end: float
    eigenvalues: np.ndarray
    rank: int
    determined: int
    condition: float
    weakest: str


@dataclass
class Information:
    """The batch graph's information at a trajectory: ``bound`` (the trajectory with its std columns,
    the Cramer-Rao one-sigmas over time), ``names`` of the parameter block, its joint ``covariance``
    at the last keyframe and the ``prior`` one-sigmas (same order)."""

    bound: Trajectory
    names: tuple[str, ...]
    covariance: np.ndarray
    prior: np.ndarray

    @property
    def metre_index(self) -> np.ndarray:
        """Indices of the metre-unit parameters (all but the time offset)."""
        return np.array([i for i, n in enumerate(self.names) if n != "t_F"])

    def weakest_directions(self, count: int = 3) -> list[Direction]:
        """The ``count`` directions of the metre-unit parameters the flight determines least
        relative to the prior (largest posterior over prior variance; the generalized eigenproblem
        ``S v = mu P v``), weakest first."""
        index = self.metre_index
        return _directions(self.covariance[np.ix_(index, index)], self.prior[index], tuple(self.names[i] for i in index), count)

    def rope_length_floor(self) -> float:
        """The best one-sigma (m) of the rope length a flight can give whatever its manoeuvres: the
        bird hangs along its rope (its z axis is the rope's direction), so vision and the rope
        measure each marker's ``l - tf_z``, never l apart from the markers' z, and only the priors
        separate them: ``1 / sqrt(1 / s_l^2 + sum_i 1 / s_tfi_z^2)`` (the IMU's lever-arm effects
        add a little; measured against plans in benchmarks/bench_planning.py)."""
        names = list(self.names)
        prior = np.asarray(self.prior, float)
        precision = 1.0 / prior[names.index("l")] ** 2
        precision += sum(1.0 / prior[i] ** 2 for i, name in enumerate(names) if name.startswith("tf") and name.endswith("_z"))
        return float(1.0 / np.sqrt(precision))


def direction_label(vector: np.ndarray, names: tuple[str, ...], share: float = 0.25) -> str:
    """``"l - dt_z"``: the components whose squared share of the unit vector is at least ``share``
    (the largest alone when none), in the names' order, signed relative to the first."""
    v = np.asarray(vector, dtype=float)
    v = v / np.linalg.norm(v)
    lead = int(np.argmax(np.abs(v)))
    chosen = sorted([i for i in np.argsort(-np.abs(v)) if v[i] ** 2 >= share] or [lead])
    v = v * np.sign(v[chosen[0]])  # a direction's sign is free: the first named component positive
    parts = []
    for i in chosen:
        sign = "-" if v[i] < 0 else "+"
        parts.append(f"{sign} {names[i]}" if parts else (f"-{names[i]}" if v[i] < 0 else names[i]))
    return " ".join(parts)


def _directions(covariance: np.ndarray, prior: np.ndarray, names: tuple[str, ...], count: int) -> list[Direction]:
    scale = np.asarray(prior, dtype=float)
    scaled = covariance / np.outer(scale, scale)
    mu, w = np.linalg.eigh(0.5 * (scaled + scaled.T))
    out = []
    for j in np.argsort(-mu)[:count]:
        v = w[:, j] / scale  # back to metres, then to a unit vector
        v = v / np.linalg.norm(v)
        out.append(Direction(direction_label(v, names), v, float(np.sqrt(max(v @ covariance @ v, 0.0))),
                             float(np.sqrt(v @ np.diag(scale**2) @ v))))
    return out


def _parameter_columns(graph: FlightGraph, layout, k: int) -> np.ndarray:
    columns = []
    for key in graph.keys.parameters_of(k):
        columns.extend(layout.band_offset[key] + np.arange(layout.dims[key]))
    return np.array(columns, dtype=np.int64)


def _block_covariance(factor: np.ndarray, columns: np.ndarray, size: int) -> np.ndarray:
    """The covariance block of ``columns`` of ``H^-1`` from H's banded Cholesky factor (a few solves)."""
    E = np.zeros((size, len(columns)))
    E[columns, np.arange(len(columns))] = 1.0
    X = cho_solve_banded((factor, False), E, check_finite=False)
    block = X[columns]
    return 0.5 * (block + block.T)


def information_at(graph: FlightGraph, values: gtsam.Values) -> Information:
    """The graph's information at ``values`` (robust kernels as the graph's options say: off for a
    bound): marginal sigmas over time and the parameters' joint covariance at the last keyframe.
    Raises EstimationError when the information is singular."""
    from fgloc.estimation.smoothing.output import values_to_trajectory
    from fgloc.estimation.smoothing.sparse_lm import band_blocks, banded_cholesky, selected_inverse, whitened_jacobian

    try:
        with threadpool_limits(limits=1, user_api="blas"):
            A, layout = whitened_jacobian(graph, values)
            factor = banded_cholesky((A.T @ A).tocsr())
            band = selected_inverse(factor)
            joint = _block_covariance(factor, _parameter_columns(graph, layout, len(graph) - 1), layout.size)
    except LinAlgError as error:
        raise EstimationError(f"the flight's information matrix is singular: {error}") from error
    covariances = band_blocks(band, layout)
    bound = values_to_trajectory(np.array([kf.t for kf in graph.keyframes]), list(range(len(graph))), values, graph.keys, covariances)
    return Information(bound, block_parameter_names(graph), joint, prior_sigmas(graph))


def _row_spans(A: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """First and last column each row of a CSR matrix touches."""
    row_of = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    first = np.full(A.shape[0], A.shape[1], dtype=np.int64)
    last = np.full(A.shape[0], -1, dtype=np.int64)
    np.minimum.at(first, row_of, A.indices)
    np.maximum.at(last, row_of, A.indices)
    return first, last


def _upper_block(factor: np.ndarray, c0: int, c1: int) -> np.ndarray:
    """The dense block ``U[c0:c1, c0:c1]`` of a banded upper factor (LAPACK layout)."""
    u = factor.shape[0] - 1
    if c1 - c0 > u + 1:
        raise EstimationError("internal: a keyframe's block is wider than the information's band")
    n = c1 - c0
    r, c = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    block = np.where(c >= r, factor[np.clip(u + r - c, 0, u), c0 + c], 0.0)
    return block


def forward_parameter_covariances(graph: FlightGraph, values: gtsam.Values, times: np.ndarray) -> np.ndarray:
    """The parameter block's joint covariance ``(len(times), n, n)`` of the flight flown up to each
    of ``times`` (s; the batch bound had the flight ended there: priors and every measurement up to
    the keyframe at or before each time). One banded Cholesky ``H = U^T U`` of the whole flight
    gives them all: the Schur complement of a leading block onto its last keyframe is
    ``U_bb^T U_bb``, from which the factors that reach past that keyframe (its IMU, walks and
    Gauss-Markov links to the next) are subtracted."""
    from fgloc.estimation.smoothing.sparse_lm import banded_cholesky, whitened_jacobian

    kf_times = np.array([kf.t for kf in graph.keyframes])
    with threadpool_limits(limits=1, user_api="blas"):
        A, layout = whitened_jacobian(graph, values)
        A = A.tocsr()
        first, last = _row_spans(A)
        try:
            factor = banded_cholesky((A.T @ A).tocsr())
        except LinAlgError as error:
            raise EstimationError(f"the flight's information matrix is singular: {error}") from error
        out = []
        for t in np.atleast_1d(times):
            k = int(np.clip(np.searchsorted(kf_times, t + 1e-9) - 1, 0, len(kf_times) - 1))
            keys = graph.keys.of_keyframe(k)
            c0 = min(layout.band_offset[key] for key in keys)
            c1 = max(layout.band_offset[key] + layout.dims[key] for key in keys)
            U = _upper_block(factor, c0, c1)
            S = U.T @ U
            straddle = np.flatnonzero((first < c1) & (last >= c1))
            if len(straddle):
                if first[straddle].min() < c0:
                    raise EstimationError("internal: a factor links non-neighbouring keyframes")
                D = A[straddle][:, c0:c1].toarray()
                S = S - D.T @ D
            columns = _parameter_columns(graph, layout, k) - c0
            covariance = np.linalg.inv(S)[np.ix_(columns, columns)]
            out.append(0.5 * (covariance + covariance.T))
    return np.array(out)


def window_information(graph: FlightGraph, values: gtsam.Values, window: float, step: float | None = None) -> list[WindowInformation]:
    """The information on the parameters of each ``window`` s of measurements alone (no priors),
    every ``step`` s (default: ``window``), at ``values``; see :class:`WindowInformation`. The rows
    of the flight's whitened Jacobian whose variables all lie in the window are its information
    (the first keyframe's priors are left out with it); the states are eliminated by a banded
    Cholesky and the parameter block's covariance at the window's last keyframe inverted."""
    from fgloc.estimation.smoothing.sparse_lm import banded_cholesky, whitened_jacobian

    step = window if step is None else step
    times = np.array([kf.t for kf in graph.keyframes])
    names = block_parameter_names(graph)
    metre = np.array([i for i, n in enumerate(names) if n != "t_F"])
    prior = prior_sigmas(graph)[metre]
    out = []
    with threadpool_limits(limits=1, user_api="blas"):
        A, layout = whitened_jacobian(graph, values)
        A = A.tocsr()
        first, last = _row_spans(A)
        start = times[0]
        while start + window <= times[-1] + 1e-9:
            k0 = max(int(np.searchsorted(times, start - 1e-9)), 1)  # keyframe 0 holds the priors
            k1 = int(np.searchsorted(times, start + window + 1e-9))  # exclusive
            if k1 - k0 < 2:
                break
            c0 = layout.band_offset[graph.keys.of_keyframe(k0)[0]]
            last_keys = graph.keys.of_keyframe(k1 - 1)
            c1 = max(layout.band_offset[key] + layout.dims[key] for key in last_keys)
            rows = np.flatnonzero((first >= c0) & (last < c1))
            sub = A[rows][:, c0:c1]
            H = (sub.T @ sub).tocsr() + WINDOW_REGULARIZATION * sp.identity(c1 - c0, format="csr")
            factor = banded_cholesky(H)
            columns = _parameter_columns(graph, layout, k1 - 1) - c0
            covariance = _block_covariance(factor, columns, c1 - c0)[np.ix_(metre, metre)]
            information = np.linalg.inv(covariance)
            scaled = information * np.outer(prior, prior)
            mu, w = np.linalg.eigh(0.5 * (scaled + scaled.T))
            order = np.argsort(-mu)
            mu, w = mu[order], w[:, order]
            floor = max(mu[0], 0.0) * NUMERICAL_RANK_TOLERANCE
            weakest = w[:, -1] / prior
            out.append(WindowInformation(
                float(times[k0]), float(times[k1 - 1]), mu, int(np.sum(mu > floor)), int(np.sum(mu >= 1.0)),
                float(mu[0] / max(mu[-1], 1e-300)), direction_label(weakest, tuple(names[i] for i in metre))))
            start += step
    return out


def rope_direction_spread(flight: Flight, trajectory: Trajectory, t_start: float | None = None, t_end: float | None = None) -> float:
    """The excitation that separates the rope length from dt_z: the RMS angle (deg) of the rope's
    direction in the camera frame about its mean, over the trajectory's samples in ``[t_start,
    t_end]`` (the whole trajectory by default). The UAV's pose is its GNSS/INS solution."""
    t = trajectory.t
    keep = np.ones(len(t), dtype=bool)
    if t_start is not None:
        keep &= t >= t_start
    if t_end is not None:
        keep &= t <= t_end
    keep &= (t >= flight.master.t[0]) & (t <= flight.master.t[-1])
    if keep.sum() < 2:
        raise EstimationError("no trajectory samples inside the UAV's solution for the rope-direction spread")
    R_GB, p_B = flight.master.interpolate(t[keep])
    R_CG, _ = camera_pose(flight.config, R_GB)
    rope = trajectory.position[keep] - attach_point(flight.config, R_GB, p_B)
    u = np.einsum("nij,nj->ni", R_CG, rope)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    mean = u.mean(axis=0)
    mean /= np.linalg.norm(mean)
    angles = np.arccos(np.clip(u @ mean, -1.0, 1.0))
    return float(np.degrees(np.sqrt(np.mean(angles**2))))
