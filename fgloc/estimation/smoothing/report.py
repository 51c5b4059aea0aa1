"""The record of a batch optimization, written by every batch solver."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class BatchReport:
    """How the optimization went: iterations, initial and final graph error, converged or not."""

    iterations: int = 0
    initial_error: float = float("nan")
    final_error: float = float("nan")
    converged: bool = False
    solver: str = ""
    seconds: float = 0.0
    errors: list[float] = field(default_factory=list)
