"""Figures of the filter-versus-smoother report (matplotlib, Agg; each function returns a Figure).

Each function takes a :class:`evaluation.comparison.Comparison` and draws one figure; the report
saves them as PNG (:func:`figure_png`). Colours are fixed per method so that every figure of a
report reads the same; vision outages are shaded grey wherever time is the x axis.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from evaluation.comparison import AXES, Comparison  # noqa: E402

METHOD_COLORS = {"ukf": "tab:blue", "fixed-lag": "tab:orange", "batch": "tab:green", "ukf-vector": "tab:purple", "ukf-bias": "tab:cyan"}
COMPONENT_COLORS = ("tab:red", "tab:green", "tab:blue")  # x/E, y/N, z/U
OUTAGE_COLOR = "#f6d5d5"  # light red: distinct from the grey Cramer-Rao band
DPI = 110


def method_color(name: str) -> str:
    """The fixed colour of a method (grey for unknown names)."""
    return METHOD_COLORS.get(name, "0.4")


def figure_png(figure: Figure) -> bytes:
    """PNG bytes of a figure (no software metadata, so the bytes depend only on the content), and
    close it."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=DPI, metadata={"Software": None})
    plt.close(figure)
    return buffer.getvalue()


def shade_outages(ax, outages: list[tuple[float, float]], label: bool = True) -> None:
    """Grey spans over the vision outages (s) on a time axis."""
    for k, (start, end) in enumerate(outages):
        ax.axvspan(start, end, color=OUTAGE_COLOR, lw=0, zorder=0, label="no vision" if label and k == 0 else None)


def _ok_runs(comparison: Comparison) -> list:
    return [run for run in comparison.runs if run.ok]


def plot_paths(comparison: Comparison) -> Figure:
    """Top view (East/North) per method: the UAV's GNSS/INS path, the bird's true path and the
    method's estimate, on equal axes shared by all panels."""
    runs = _ok_runs(comparison)
    count = max(1, len(runs))
    fig, axes = plt.subplots(1, count, figsize=(4.6 * count + 0.6, 4.8), sharex=True, sharey=True, squeeze=False)
    for ax, run in zip(axes[0], runs or [None]):
        ax.plot(comparison.uav_position[:, 0], comparison.uav_position[:, 1], color="0.6", lw=1.0, label="UAV (GNSS/INS)")
        if comparison.truth is not None:
            ax.plot(comparison.truth.position[:, 0], comparison.truth.position[:, 1], color="black", lw=1.2, label="bird truth")
        if run is not None:
            p = run.estimate.position
            ax.plot(p[:, 0], p[:, 1], color=method_color(run.name), lw=1.0, ls="--", label=f"bird {run.name}")
            ax.set_title(run.name)
        ax.plot(*comparison.uav_position[0, :2], "o", color="0.6", ms=4)
        ax.set_xlabel("East (m)")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0][0].set_ylabel("North (m)")
    fig.suptitle("Paths, top view (dot: UAV start)")
    fig.tight_layout()
    return fig


def _error_limit(values: list[np.ndarray]) -> tuple[float, bool]:
    """A y limit that shows the bulk of the errors: 1.3 x the largest 99th percentile of |error|;
    and whether some samples (typically the start-up transient) fall outside it."""
    stacked = np.concatenate([np.abs(v[np.isfinite(v)]) for v in values]) if values else np.zeros(1)
    if stacked.size == 0:
        return 1.0, False
    limit = 1.3 * max(float(np.percentile(np.abs(v[np.isfinite(v)]), 99)) for v in values if np.isfinite(v).any())
    limit = max(limit, 1e-3)
    return limit, bool(np.max(stacked) > limit)


def plot_errors(comparison: Comparison) -> Figure:
    """Position error (estimate - truth) over time per axis (E, N, U) for every evaluated method,
    with the Cramer-Rao bound's +/- 1 sigma as a grey band and vision outages shaded."""
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
    evaluations = [e for e in comparison.evaluations.values() if e.errors is not None]
    bound = comparison.bound
    for k, (ax, axis) in enumerate(zip(axes, AXES)):
        shade_outages(ax, comparison.outages, label=k == 0)
        if bound is not None:
            sigma = bound.std[axis]
            ax.fill_between(bound.t, -sigma, sigma, color="tab:gray", alpha=0.35, lw=0, label="CRB ±1σ" if k == 0 else None)
        for evaluation in evaluations:
            ax.plot(evaluation.errors.t, evaluation.errors.position[:, k], color=method_color(evaluation.name), lw=0.9,
                    label=f"{evaluation.name} (RMSE {100 * evaluation.rmse[k]:.1f} cm)")
        ax.axhline(0.0, color="black", lw=0.5)
        values = [e.errors.position[:, k] for e in evaluations]
        if values:
            limit, clipped = _error_limit(values)
            ax.set_ylim(-limit, limit)
            if clipped:
                ax.text(0.995, 0.97, "some samples beyond the axis", transform=ax.transAxes, ha="right", va="top", fontsize=7, color="0.3")
        ax.set_ylabel(f"{axis} error (m)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, ncol=5)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("Bird position error against the truth (red spans: no vision; grey band: Cramer-Rao bound ±1σ)")
    fig.tight_layout()
    return fig


def _parameter_groups(comparison: Comparison) -> list[tuple[str, list[str]]]:
    """Rows of the convergence figure: rope length, dt, then each marker centre."""
    names: set[str] = set()
    for run in _ok_runs(comparison):
        names.update(run.estimate.columns)
    groups = []
    if "rope_length" in names:
        groups.append(("l", ["rope_length"]))
    if {"dt_x", "dt_y", "dt_z"} <= names:
        groups.append(("dt", ["dt_x", "dt_y", "dt_z"]))
    markers = sorted({n.split("_")[0] for n in names if n.startswith("tf") and n.endswith("_x")}, key=lambda s: (len(s), s))
    for marker in markers:
        groups.append((f"t_F{marker[2:]}", [f"{marker}_x", f"{marker}_y", f"{marker}_z"]))
    return groups


def plot_convergence(comparison: Comparison) -> Figure:
    """Slow parameters over time, one column per method: rope length l (estimate and truth, m) and
    the errors (estimate - truth, mm) of the camera offset dt and the marker centres t_F per
    component, with the estimate's +/- 1 sigma shaded; without truth the estimates themselves."""
    runs = _ok_runs(comparison)
    groups = _parameter_groups(comparison)
    truth = comparison.truth
    rows, cols = max(1, len(groups)), max(1, len(runs))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols + 0.8, 2.3 * rows + 0.8), sharex=True, squeeze=False)
    for c, run in enumerate(runs):
        estimate = run.estimate
        for r, (label, names) in enumerate(groups):
            ax = axes[r][c]
            shade_outages(ax, comparison.outages, label=False)
            for k, name in enumerate(names):
                if name not in estimate.columns:
                    continue
                value = estimate.columns[name]
                sigma = estimate.std.get(name)
                has_truth = truth is not None and name in truth.columns
                reference = np.interp(estimate.t, truth.t, truth.columns[name]) if has_truth else None
                color = COMPONENT_COLORS[k % 3] if len(names) > 1 else method_color(run.name)
                component = name.split("_")[-1] if len(names) > 1 else name
                if name == "rope_length" or reference is None:
                    ax.plot(estimate.t, value, color=color, lw=1.0, label="estimate" if name == "rope_length" else component)
                    if sigma is not None:
                        ax.fill_between(estimate.t, value - sigma, value + sigma, color=color, alpha=0.2, lw=0)
                    if reference is not None:
                        ax.plot(estimate.t, reference, color="black", lw=0.8, ls="--", label="truth")
                    ax.set_ylabel(f"{label} (m)")
                else:
                    error = 1e3 * (value - reference)
                    ax.plot(estimate.t, error, color=color, lw=1.0, label=f"{component}")
                    if sigma is not None:
                        ax.fill_between(estimate.t, error - 1e3 * sigma, error + 1e3 * sigma, color=color, alpha=0.15, lw=0)
                    ax.axhline(0.0, color="black", lw=0.5)
                    ax.set_ylabel(f"{label} error (mm)")
            if names == ["rope_length"] and "rope_length" in estimate.columns and len(estimate.t) > 10:
                # The prior's spread hides the converged part; show the last 90 % of the run.
                value = estimate.columns["rope_length"]
                spread = [value[len(value) // 10:]]
                if truth is not None and "rope_length" in truth.columns:
                    spread.append(np.interp(estimate.t, truth.t, truth.columns["rope_length"])[len(value) // 10:])
                low, high = min(float(np.min(s)) for s in spread), max(float(np.max(s)) for s in spread)
                pad = max(0.02, 0.3 * (high - low))
                ax.set_ylim(low - pad, high + pad)
            elif len(names) > 1 and truth is not None:
                tails = [1e3 * (estimate.columns[n] - np.interp(estimate.t, truth.t, truth.columns[n]))[len(estimate.t) // 10:]
                         for n in names if n in estimate.columns and n in truth.columns]
                if tails:
                    limit = 1.3 * max(float(np.max(np.abs(t))) for t in tails) + 1.0
                    ax.set_ylim(-limit, limit)
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(run.name)
            if c == 0 or r == 0:
                ax.legend(loc="best", fontsize=7, ncol=3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("Convergence of rope length l, camera offset dt and marker centres t_F (shaded: ±1σ; y axes fit the last 90 %)")
    fig.tight_layout()
    return fig


def plot_runtime(comparison: Comparison) -> Figure:
    """Wall-clock runtime per method (and of the vision stage and the bound when they ran), each
    annotated with its real-time factor (flight duration / runtime)."""
    labels, seconds, colors, failed, cpu = [], [], [], [], []
    if comparison.vision is not None and comparison.vision.get("seconds"):
        labels.append("vision (video -> conics)")
        seconds.append(float(comparison.vision["seconds"]))
        colors.append("0.5")
        failed.append(False)
        cpu.append(None)
    for run in comparison.runs:
        labels.append(run.name if run.ok else f"{run.name} (failed)")
        seconds.append(run.runtime)
        colors.append(method_color(run.name))
        failed.append(not run.ok)
        cpu.append(run.cpu_time)
    if comparison.bound_runtime is not None:
        labels.append("Cramer-Rao bound")
        seconds.append(comparison.bound_runtime)
        colors.append("0.7")
        failed.append(comparison.bound is None)
        cpu.append(None)
    fig, ax = plt.subplots(figsize=(9, 0.6 * len(labels) + 1.4))
    y = np.arange(len(labels))[::-1]
    bars = ax.barh(y, seconds, color=colors)
    for bar, yi, s, bad, c in zip(bars, y, seconds, failed, cpu):
        if bad:
            bar.set_hatch("//")
            bar.set_alpha(0.4)
            text = f"  failed after {s:.1f} s"
        else:
            factor = comparison.duration / s if s > 0 else float("inf")
            speed = f"{factor:.1f}x faster than real time" if factor >= 1 else f"{1 / factor:.1f}x slower than real time"
            text = f"  {s:.1f} s  ({speed})" + (f", CPU {c:.1f} s" if c is not None else "")
        ax.text(s, yi, text, va="center", fontsize=8)
    ax.set_yticks(y, labels)
    ax.set_xlim(0, 1.75 * max(seconds + [1e-3]))
    ax.set_xlabel(f"wall-clock time (s) for {comparison.duration:.1f} s of flight")
    ax.set_title("Runtime (one run on a shared machine: noisy)")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_efficiency(comparison: Comparison) -> Figure:
    """RMSE over the root of the Cramer-Rao bound per method and axis (1: the bound; the bound is
    the smoothing bound of the modelled problem, so a causal filter stays above 1)."""
    evaluations = [e for e in comparison.evaluations.values() if e.efficiency is not None]
    fig, ax = plt.subplots(figsize=(9, 4))
    width = 0.8 / max(1, len(evaluations))
    x = np.arange(3)
    for k, evaluation in enumerate(evaluations):
        bars = ax.bar(x + (k - (len(evaluations) - 1) / 2) * width, evaluation.efficiency, width, color=method_color(evaluation.name), label=evaluation.name)
        for bar, value in zip(bars, evaluation.efficiency):
            ax.text(bar.get_x() + bar.get_width() / 2, bar.get_height(), f"{value:.2f}", ha="center", va="bottom", fontsize=8)
    ax.axhline(1.0, color="black", lw=1.0, ls="--", label="bound")
    ax.set_xticks(x, ["East", "North", "Up"])
    ax.set_ylabel("RMSE / sqrt(CRB)")
    top = max([1.0] + [float(np.nanmax(e.efficiency)) for e in evaluations if np.isfinite(e.efficiency).any()])
    ax.set_ylim(0, 1.15 * top)
    ax.set_title("Efficiency against the Cramer-Rao bound (lower is better, 1 is the bound)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------------------------
# Figures that need no truth (evaluation.health)

KIND_COLORS = {"fiducial": "tab:blue", "rope": "tab:brown", "ahrs": "tab:olive", "conic": "tab:pink"}


def plot_innovations(comparison: Comparison) -> Figure:
    """Each filter's NIS over dof over time per measurement kind (log scale) with its gate and the
    chi-square 95 % line, and the fixes' ring disagreement over 3; gated updates in red."""
    from scipy.stats import chi2

    panels = [(run.name, kind) for run in comparison.runs if run.innovations is not None for kind in run.innovations.kinds()]
    fixes = comparison.fix_consistency
    rows = len(panels) + (1 if fixes is not None else 0)
    fig, axes = plt.subplots(max(rows, 1), 1, figsize=(11, 2.1 * max(rows, 1) + 0.8), sharex=True, squeeze=False)
    for ax, (name, kind) in zip(axes[:, 0], panels):
        series = comparison.run(name).innovations
        mask = series.kind == kind
        dof = int(series.dof[mask][0])
        shade_outages(ax, comparison.outages, label=False)
        ok = mask & series.accepted
        ax.plot(series.t[ok], series.nis[ok] / dof, ".", ms=2, color=KIND_COLORS.get(kind, "0.3"), label=f"{kind} NIS / {dof}")
        bad = mask & ~series.accepted
        if bad.any():
            ax.plot(series.t[bad], series.nis[bad] / dof, "x", ms=4, color="tab:red", label=f"gated ({int(bad.sum())})")
        ax.axhline(1.0, color="black", lw=0.6, label="expected mean")
        ax.axhline(chi2.ppf(0.95, dof) / dof, color="0.4", lw=0.8, ls="--", label="95 %")
        gate = comparison.run(name).diagnostics.get("gate_probability")
        if gate is not None:
            ax.axhline(chi2.ppf(gate, dof) / dof, color="tab:red", lw=0.8, ls=":", label="gate")
        ax.set_yscale("log")
        ax.set_ylabel(f"{name}: {kind}")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=5)
    if fixes is not None:
        ax = axes[len(panels), 0]
        shade_outages(ax, comparison.outages, label=False)
        for marker in np.unique(fixes.marker):
            m = (fixes.marker == marker) & np.isfinite(fixes.agreement)
            ax.plot(fixes.t[m], fixes.agreement[m] / 3.0, ".", ms=2, label=f"marker {marker}")
        ax.axhline(1.0, color="black", lw=0.6)
        ax.axhline(chi2.ppf(0.95, 3) / 3.0, color="0.4", lw=0.8, ls="--", label="95 %")
        ax.set_yscale("log")
        ax.set_ylabel("fix rings / 3")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=4)
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle("Normalized innovations over their degrees of freedom (1 expected; dashed: 95 %; dotted red: the filter's gate)")
    fig.tight_layout()
    return fig


def plot_gating(comparison: Comparison) -> Figure:
    """Gated (rejected) updates per kind in 10 s bins for each filter, and the used ones as a line."""
    from evaluation.health import gated_counts

    runs = [run for run in comparison.runs if run.innovations is not None]
    fig, axes = plt.subplots(max(len(runs), 1), 1, figsize=(11, 2.6 * max(len(runs), 1) + 0.6), squeeze=False)
    start, end = 0.0, comparison.duration
    if comparison.uav_t is not None and len(comparison.uav_t):
        start, end = float(comparison.uav_t[0]), float(comparison.uav_t[-1])
    for ax, run in zip(axes[:, 0], runs):
        edges, counts = gated_counts(run.innovations, 10.0, start, end)
        centres, width = 0.5 * (edges[1:] + edges[:-1]), edges[1] - edges[0]
        bottom = np.zeros(len(centres))
        for kind, values in counts.items():
            ax.bar(centres, values, width * 0.9, bottom=bottom, color=KIND_COLORS.get(kind, "0.4"), label=f"{kind} gated ({int(values.sum())})")
            bottom += values
        used = np.histogram(run.innovations.t[run.innovations.accepted], edges)[0]
        twin = ax.twinx()
        twin.plot(centres, used, color="0.3", lw=1.0, marker=".", label="used")
        twin.set_ylabel("used per 10 s")
        shade_outages(ax, comparison.outages, label=False)
        ax.set_ylabel(f"{run.name}: gated per 10 s")
        ax.set_ylim(0, max(1.0, float(bottom.max()) * 1.3))
        ax.legend(loc="upper left", fontsize=7)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle("Gated and used measurements over time (red spans: no vision)")
    fig.tight_layout()
    return fig


def plot_visibility(comparison: Comparison) -> Figure:
    """One row per marker and ring: the camera frames in which it has a conic."""
    table = comparison.visibility or {"t": np.zeros(0)}
    names = [name for name in table if name != "t"]
    fig, ax = plt.subplots(figsize=(11, 0.45 * max(len(names), 1) + 1.4))
    t = np.asarray(table["t"], float)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.033
    for row, name in enumerate(names):
        seen = np.asarray(table[name], bool)
        # Runs of consecutive frames as bars: a timeline that reads at any flight length.
        change = np.flatnonzero(np.diff(np.concatenate([[0], seen.astype(int), [0]])))
        spans = [(t[a], t[b - 1] - t[a] + period) for a, b in zip(change[::2], change[1::2])]
        ax.broken_barh(spans, (row - 0.35, 0.7), color=COMPONENT_COLORS[row % 3] if "outer" in name else "0.45")
        ax.text(t[-1] if len(t) else 0.0, row, f"  {100 * seen.mean():.0f} %" if len(seen) else "", va="center", fontsize=8)
    ax.set_yticks(range(len(names)), [n.replace("m", "marker ", 1).replace("_", " ") for n in names])
    shade_outages(ax, comparison.outages)
    ax.set_xlabel("t (s)")
    ax.set_title("Marker visibility: frames with a conic per marker and ring (share of frames at the right)")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_sigma(comparison: Comparison) -> Figure:
    """Each estimator's one-sigma position uncertainty over time per axis (log scale)."""
    fig, axes = plt.subplots(3, 1, figsize=(11, 7), sharex=True)
    for k, (ax, axis) in enumerate(zip(axes, AXES)):
        shade_outages(ax, comparison.outages, label=k == 0)
        for run in _ok_runs(comparison):
            if axis in run.estimate.std:
                ax.plot(run.estimate.t, 100 * run.estimate.std[axis], color=method_color(run.name), lw=1.0, label=run.name)
        ax.set_yscale("log")
        ax.set_ylabel(f"σ {axis} (cm)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="upper right", fontsize=7, ncol=5)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("Position uncertainty (one sigma) of each estimator over time")
    fig.tight_layout()
    return fig


def plot_differences(comparison: Comparison, reference: str = "batch") -> Figure:
    """Each other estimator minus the reference (batch) in position per axis over time (cm)."""
    from evaluation.health import difference

    fig, axes = plt.subplots(3, 1, figsize=(11, 7), sharex=True)
    base = next((run for run in _ok_runs(comparison) if run.name == reference), None)
    for k, (ax, axis) in enumerate(zip(axes, AXES)):
        shade_outages(ax, comparison.outages, label=k == 0)
        if base is not None:
            for run in _ok_runs(comparison):
                if run.name == reference:
                    continue
                t, d = difference(run.estimate, base.estimate)
                rms = 100 * float(np.sqrt(np.mean(d[:, k] ** 2))) if len(d) else float("nan")
                ax.plot(t, 100 * d[:, k], color=method_color(run.name), lw=0.9, label=f"{run.name} - {reference} (RMS {rms:.1f} cm)")
                if axis in base.estimate.std:
                    sigma = 100 * np.interp(t, base.estimate.t, base.estimate.std[axis])
                    ax.fill_between(t, -sigma, sigma, color=method_color(reference), alpha=0.15, lw=0)
        ax.axhline(0.0, color="black", lw=0.5)
        ax.set_ylabel(f"{axis} (cm)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"Estimators against the {reference} (shaded: the {reference}'s ±1σ)")
    fig.tight_layout()
    return fig


def plot_swing(comparison: Comparison) -> Figure:
    """Swing angle of the rope from the vertical per estimator, and the heights of the bird and the
    UAV above the origin of the local frame (flight.yaml)."""
    from evaluation.health import swing_angle

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    shade_outages(top, comparison.outages)
    shade_outages(bottom, comparison.outages, label=False)
    for run in _ok_runs(comparison):
        if comparison.attach_position is not None:
            top.plot(run.estimate.t, np.degrees(swing_angle(run.estimate, comparison.uav_t, comparison.attach_position)),
                     color=method_color(run.name), lw=0.9, label=run.name)
        bottom.plot(run.estimate.t, run.estimate.position[:, 2], color=method_color(run.name), lw=0.9, label=f"bird ({run.name})")
    bottom.plot(comparison.uav_t, comparison.uav_position[:, 2], color="0.5", lw=1.0, label="UAV (GNSS/INS)")
    top.set_ylabel("swing angle (deg)")
    bottom.set_ylabel("height above origin (m)")
    bottom.set_xlabel("t (s)")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=5)
    fig.suptitle("Swing of the bird from the vertical under the attach point, and height profile")
    fig.tight_layout()
    return fig
