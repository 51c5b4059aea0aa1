"""Factor-graph smoothing of a flight (GTSAM): graph construction, initialization, full batch and
fixed-lag runners, marginal covariances and the Cramer-Rao bound.

Public API: :func:`run_smoother` ``(flight, method, options) -> SmootherResult(.trajectory, .runtime,
.diagnostics, .head)``, :class:`SmootherMethod`, :class:`SmootherOptions`, :class:`VisionFactor`,
:func:`cramer_rao_bound` ``(flight, options) -> Trajectory`` (std columns = the bound's sigmas).
"""

from factors.common import RobustKernel
from fgloc.estimation.smoothing.api import build_graph, cramer_rao_bound, initial_values, run_smoother
from fgloc.estimation.smoothing.options import BatchSolver, FixedLagSolver, SmootherMethod, SmootherOptions, SmootherResult, VisionFactor

__all__ = [
    "BatchSolver",
    "FixedLagSolver",
    "RobustKernel",
    "SmootherMethod",
    "SmootherOptions",
    "SmootherResult",
    "VisionFactor",
    "build_graph",
    "cramer_rao_bound",
    "initial_values",
    "run_smoother",
]
