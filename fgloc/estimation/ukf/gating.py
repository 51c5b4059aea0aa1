"""Chi-square gating per measurement stream and the tallies of used, gated and forced
measurements, kept the same way by every filter the run loop drives."""

from __future__ import annotations

from typing import Iterable


from fgloc.estimation.measurements.arrays import chi_square_quantile
from fgloc.estimation.measurements.kinds import MeasurementKind
from fgloc.estimation.ukf.options import FilterOptions


class Gate:
    """Chi-square gate per measurement stream, with the forced-acceptance recovery rule."""

    def __init__(self, options: FilterOptions):
        self.options = options
        self.run: dict[str, int] = {}
        self.thresholds: dict[int, float] = {}

    def threshold(self, stream: str, dof: int) -> float | None:
        if self.options.gate_probability is None:
            return None
        if self.run.get(stream, 0) >= self.options.max_consecutive_gated:
            return None
        if dof not in self.thresholds:
            self.thresholds[dof] = chi_square_quantile(self.options.gate_probability, dof)
        return self.thresholds[dof]

    def record(self, stream: str, gated: bool) -> bool:
        """Returns True when this acceptance was forced."""
        forced = not gated and self.run.get(stream, 0) >= self.options.max_consecutive_gated
        self.run[stream] = self.run.get(stream, 0) + 1 if gated else 0
        return forced


class Tally:
    """Counts of used, gated and forced measurements per kind, and the per-update records, kept
    the same way by the manifold filter and the vector-space baseline."""

    def __init__(self, gate: Gate, kinds: Iterable[MeasurementKind]):
        self.gate = gate
        kinds = list(kinds)
        self.used = {k.value: 0 for k in kinds}
        self.gated = {k.value: 0 for k in kinds}
        self.forced = {k.value: 0 for k in kinds}
        self.updates: list[tuple[float, str, float, bool, int]] = []

    def record(self, t: float, stream: str, kind: MeasurementKind, nis: float, rejected: bool, accepted: bool, dof: int = 0) -> None:
        """One measurement block's outcome: gated (rejected), used (part of an accepted update);
        ``dof`` the block's dimension (the NIS's chi-square degrees of freedom)."""
        kind = kind.value
        if self.gate.record(stream, rejected):
            self.forced[kind] += 1
        if rejected:
            self.gated[kind] += 1
        elif accepted:
            self.used[kind] += 1
        self.updates.append((t, kind, nis, accepted and not rejected, dof))
