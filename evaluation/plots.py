"""Figures: the paper's position-error plot (East/North/Up error over time, vision outages shaded)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evaluation import metrics
from fgloc.base.atomic import atomic_write_bytes
from fgloc.base.flight import Trajectory


def plot_position_errors(estimate: Trajectory, truth: Trajectory, path: Path | str,
                         outages: list[tuple[float, float]] | None = None, title: str = "",
                         sigma_bound: float = 3.0) -> Path:
    """Write a PNG with three panels (East, North, Up): the error (m) over time, the
    ``sigma_bound``-sigma envelope from the estimate's std columns when present, and shaded
    intervals without vision (``outages``, s). Written atomically; returns the path."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    errors = metrics.align(estimate, truth)
    t = errors.t
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for k, (axis, name) in enumerate(zip(axes, ("East", "North", "Up"))):
        for start, end in outages or []:
            axis.axvspan(start, end, color="0.85", lw=0)
        axis.plot(t, errors.position[:, k], color="tab:blue", lw=0.8, label="error")
        column = metrics.AXES[k]
        if column in estimate.std:
            s = sigma_bound * estimate.std[column][errors.mask]
            axis.plot(t, s, color="tab:red", lw=0.6, ls="--", label=f"±{sigma_bound:g}σ")
            axis.plot(t, -s, color="tab:red", lw=0.6, ls="--")
        me = float(np.mean(np.abs(errors.position[:, k])))
        sd = float(np.std(errors.position[:, k]))
        axis.set_ylabel(f"{name} error (m)")
        axis.text(0.01, 0.92, f"ME {me:.3f} m  SD {sd:.3f} m", transform=axis.transAxes, va="top", fontsize=8)
        axis.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())
    return Path(path)
