"""The paper's UKF on Lie groups as a driver of the run loop (:mod:`fgloc.estimation.ukf.loop`)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from fgloc.base.flight import Flight
from fgloc.estimation.measurements import FiducialFix
from fgloc.estimation.measurements.fiducial import radius_scale_wanted
from fgloc.estimation.ukf.core import UnscentedFilter
from fgloc.estimation.ukf.initialization import initial_state
from fgloc.estimation.ukf.loop import UpdateOutcome, run_loop
from fgloc.estimation.ukf.noise import gap_process_noise, process_noise
from fgloc.estimation.ukf.options import FilterMethod, FilterOptions, FilterResult
from fgloc.estimation.ukf.schedule import Schedule
from fgloc.estimation.ukf.slung_load import StateLayout, process
from fgloc.estimation.ukf.updates import Update


class ManifoldDriver:
    """State ``(R_GL, vector)`` and its tangent covariance, moved by :class:`UnscentedFilter`."""

    def __init__(self, flight: Flight, schedule: Schedule, options: FilterOptions, imu_bias: bool):
        self.layout = StateLayout(flight.config.marker_ids, imu_bias, clock=options.time_offset_state,
                                  radius_scale=radius_scale_wanted(flight.conics, options.radius_scale_state))
        self.ukf = UnscentedFilter(self.layout.space, options.unscented)
        self.diagnostics = self.ukf.diagnostics
        self.noise = process_noise(flight, options, imu_bias)
        self.gap_noise = gap_process_noise(self.noise, options)
        self.mean, self.P = initial_state(flight, schedule, self.layout, options)

    def propagate(self, T: float, dR: np.ndarray, dv: np.ndarray, dp: np.ndarray, bridged: bool = False) -> None:
        layout = self.layout
        noise = self.gap_noise if bridged else self.noise
        decay = noise.scale_decay(T) if layout.radius_scale else None
        self.mean, self.P = self.ukf.propagate(self.mean, self.P, lambda pts, w: process(pts, w, layout, dR, dv, dp, T, decay),
                                               noise.variances(layout, T))

    def vector(self) -> np.ndarray:
        return self.mean.vector

    def update(self, update: Update) -> UpdateOutcome:
        if update.blocks is None:
            self.mean, self.P, result = self.ukf.update(self.mean, self.P, update.model, update.y, update.R, gate=update.gates[0])
            return UpdateOutcome([result.nis], [result.gated], result.accepted)
        self.mean, self.P, result = self.ukf.update(self.mean, self.P, update.model, update.y, update.R,
                                                    blocks=update.blocks, block_gates=update.gates)
        whole = result.accepted and not any(result.block_gated)
        return UpdateOutcome(result.block_nis, result.block_gated, result.accepted,
                             result.innovation if whole else None, result.innovation_covariance if whole else None)

    def read_out(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.mean.rotations[0], self.mean.vector, self.P

    def check(self, t: float) -> None:
        """The manifold filter repairs its own factorizations (see :class:`Diagnostics`)."""


def run_manifold_filter(flight: Flight, options: FilterOptions = FilterOptions(),
                        progress: Callable[[float], None] | None = None, imu_bias: bool = False,
                        fixes: list[FiducialFix] | None = None) -> FilterResult:
    """The paper's UKF on Lie groups over a flight (see :func:`fgloc.estimation.ukf.filter.run_filter`);
    ``imu_bias`` adds the bias states (:attr:`FilterMethod.UKF_BIAS`); ``fixes`` the flight's fixes
    when already made."""
    method = FilterMethod.UKF_BIAS if imu_bias else FilterMethod.UKF
    return run_loop(flight, options, method, lambda schedule: ManifoldDriver(flight, schedule, options, imu_bias), progress, fixes)
