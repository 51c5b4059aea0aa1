"""The one run loop of the filters over a schedule, and the interface a filter implements for it.

The loop walks the schedule's epochs: propagate with the IMU increments since the previous epoch,
then the epoch's actions in order (frame and AHRS updates, output samples of the posterior), with
one gate and one tally for every filter. A filter (:class:`FilterDriver`) only says how it
propagates, how it applies an :class:`~fgloc.estimation.ukf.updates.Update`, and how its state
reads out in the manifold layout.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from fgloc.base.flight import Flight
from fgloc.estimation.measurements import FiducialFix
from fgloc.estimation.measurements.kinds import MeasurementKind
from fgloc.estimation.ukf.core import Diagnostics
from fgloc.estimation.ukf.fix_check import FIX_DIFFERENCE, fix_difference_nis
from fgloc.estimation.ukf.gating import Gate, Tally
from fgloc.estimation.ukf.noise import consider_covariance
from fgloc.estimation.ukf.options import FilterMethod, FilterOptions, FilterResult
from fgloc.estimation.ukf.output import trajectory_from_samples
from fgloc.estimation.ukf.schedule import Schedule, Step, prepare
from fgloc.estimation.ukf.slung_load import StateLayout
from fgloc.estimation.ukf.updates import UKF_KINDS, UPDATES, Update


@dataclass
class UpdateOutcome:
    """What an update did per block: its NIS, whether its gate rejected it, and whether any block
    was applied."""

    nis: list[float]
    rejected: list[bool]
    accepted: bool
    # The whole innovation and its covariance when no block was gated (None otherwise or when the
    # filter does not report them): the fix-difference check (:mod:`.fix_check`) reads them.
    innovation: np.ndarray | None = None
    innovation_covariance: np.ndarray | None = None


class FilterDriver(Protocol):
    """One filter under the run loop."""

    diagnostics: Diagnostics
    layout: StateLayout  # the manifold layout the driver reads out in

    def propagate(self, T: float, dR: np.ndarray, dv: np.ndarray, dp: np.ndarray, bridged: bool = False) -> None:
        """Carry the state over an interval of ``T`` s with the IMU increments ``dR, dv, dp``;
        ``bridged``: the interval lies in an IMU gap (propagate with the gap noise)."""

    def vector(self) -> np.ndarray:
        """The current estimate's vector part in the manifold layout (p, v, l, dt, tf...)."""

    def update(self, update: Update) -> UpdateOutcome:
        """Apply one measurement update with its gates."""

    def read_out(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The current estimate as (R_GL (3,3), vector part, tangent covariance)."""

    def check(self, t: float) -> None:
        """Raise :class:`fgloc.base.errors.EstimationError` when the state is no longer usable."""


def run_loop(flight: Flight, options: FilterOptions, method: FilterMethod, make_driver: Callable[[Schedule], FilterDriver],
             progress: Callable[[float], None] | None = None, fixes: list[FiducialFix] | None = None) -> FilterResult:
    """Prepare the schedule, run the filter ``make_driver(schedule)`` over it, and collect the result
    (``fixes``: the flight's fixes when already made, :func:`~fgloc.estimation.ukf.schedule.filter_fixes`)."""
    started = time.perf_counter()
    fixes, schedule = prepare(flight, options, fixes)
    driver = make_driver(schedule)
    gate = Gate(options)
    tally = Tally(gate, UKF_KINDS)
    n_out = len(schedule.output_t)
    out_R = np.zeros((n_out, 3, 3))
    out_x = np.zeros((n_out, driver.layout.space.n_vec))
    # The outputs keep what the estimate reports: each state's variance and the position block
    # (the whole tangent covariance per sample was 20x20 doubles, 58 MB on a 30-minute flight).
    out_var = np.zeros((n_out, driver.layout.dim))
    out_P_pos = np.zeros((n_out, 3, 3))
    pre = schedule.preintegrated
    n_epochs = len(schedule.epochs)
    report_every = max(1, n_epochs // 200)
    for e in range(n_epochs):
        if e > 0:
            driver.propagate(float(pre.T[e - 1]), pre.dR[e - 1], pre.dv[e - 1], pre.dp[e - 1], bool(pre.bridged[e - 1]))
        t = float(schedule.epochs[e])
        for action in schedule.actions[e]:
            if action.step is Step.OUTPUT:
                out_R[action.index], out_x[action.index], P = driver.read_out()
                out_var[action.index], out_P_pos[action.index] = np.diagonal(P), P[3:6, 3:6]
                continue
            update = UPDATES[action.step](flight, schedule, action.index, driver.vector(), options, gate, driver.layout)
            outcome = driver.update(update)
            dofs = [len(block) for block in update.blocks] if update.blocks is not None else [len(update.y)]
            for stream, kind, nis, rejected, dof in zip(update.streams, update.kinds, outcome.nis, outcome.rejected, dofs):
                tally.record(t, stream, kind, nis, rejected, outcome.accepted, dof)
            if outcome.innovation is not None and update.blocks is not None:
                fix_blocks = [block for block, kind in zip(update.blocks, update.kinds) if kind is MeasurementKind.FIDUCIAL]
                for first, second in zip(fix_blocks[:-1], fix_blocks[1:]):
                    tally.updates.append((t, FIX_DIFFERENCE, fix_difference_nis(outcome.innovation, outcome.innovation_covariance, first, second),
                                          True, len(first)))
        driver.check(t)
        if progress is not None and (e % report_every == 0 or e == n_epochs - 1):
            progress((e + 1) / n_epochs)
    consider = consider_covariance(flight, schedule.output_t, out_x[:, 0:3]) if options.master_consider else None
    trajectory, P_pos = trajectory_from_samples(flight, schedule.output_t, out_R, out_x, out_var, out_P_pos, consider,
                                               driver.layout.clock, driver.layout.scales)
    return FilterResult(
        trajectory=trajectory, method=method, used=tally.used, gated=tally.gated, forced=tally.forced,
        runtime=time.perf_counter() - started, position_covariance=P_pos, diagnostics=driver.diagnostics,
        edge_noise_px=fixes[0].edge_noise_px, vision_floor=schedule.vision_floor, updates=tally.updates,
        imu_gaps=flight.imu.gaps(options.max_imu_gap), fixes=fixes,
    )
