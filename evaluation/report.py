"""The filter-versus-smoother report: Markdown with PNG figures beside it, and one self-contained
HTML page (figures embedded as base64 PNG, inline CSS, no external resource).

:func:`write_report` renders a :class:`evaluation.comparison.Comparison` into a folder:
``report.md`` + ``paths.png``, ``errors.png``, ``convergence.png``, ``runtime.png``,
``efficiency.png`` (when there is a bound), and ``report.html``. The tables come from
:func:`accuracy_rows`, :func:`summary_rows` and :func:`parameter_rows`, so the Markdown, the HTML
and the CLI's printed table show the same numbers.
"""

from __future__ import annotations

import html
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from evaluation import report_plots
from evaluation.comparison import Comparison
from evaluation.page import Figure, Rows, html_figure, html_head, html_table, markdown_table
from fgloc.base.atomic import atomic_write_bytes, atomic_write_text

REPORT_MD = "report.md"
REPORT_HTML = "report.html"


@dataclass(frozen=True)
class ReportPaths:
    """Where :func:`write_report` wrote the report."""

    markdown: Path
    html: Path
    figures: tuple[Path, ...]


def _cm(value: float) -> str:
    return f"{100.0 * value:.2f}" if np.isfinite(value) else "-"


def accuracy_rows(comparison: Comparison) -> tuple[list[str], Rows]:
    """The paper's table per method (ME and SD per axis, cm), with RMSE and, when the bound is
    known, RMSE / sqrt(CRB) as further rows. Returns (header, rows)."""
    header = ["Method", "Result", "East", "North", "Up"]
    rows: Rows = []
    for name, evaluation in comparison.evaluations.items():
        rows.append([name, "ME (cm)", *(_cm(v) for v in evaluation.me)])
        rows.append(["", "SD (cm)", *(_cm(v) for v in evaluation.sd)])
        rows.append(["", "RMSE (cm)", *(_cm(v) for v in evaluation.rmse)])
        if evaluation.efficiency is not None:
            rows.append(["", "RMSE/√CRB", *(f"{v:.2f}" for v in evaluation.efficiency)])
    return header, rows


def _nees_text(evaluation) -> tuple[str, str]:
    """Mean NEES with its verdict ("in"/"OUT" of the band), and the band."""
    if evaluation.nees_band is None or not np.isfinite(evaluation.nees_mean):
        return "-", "-"
    low, high = evaluation.nees_band
    verdict = {True: "in", False: "OUT", None: ""}[evaluation.nees_consistent]
    return f"{evaluation.nees_mean:.2f} {verdict}", f"{low:.2f}-{high:.2f}"


def summary_rows(comparison: Comparison) -> tuple[list[str], Rows]:
    """Per method: status, 3D RMSE and maximum (cm), mean attitude error (deg), mean position NEES with its 95 % band (3 dof),
    runtime and real-time factor. Returns (header, rows)."""
    header = ["Method", "Status", "3D RMSE (cm)", "3D max (cm)", "Att. (deg)", "NEES", "NEES 95% band", "Runtime (s)", "CPU (s)",
              "x real time"]
    rows: Rows = []
    for run in comparison.runs:
        evaluation = comparison.evaluations.get(run.name)
        status = "ok" if run.ok else "failed"
        factor = comparison.real_time_factor(run)
        row = [run.name, status]
        if evaluation is not None:
            attitude = f"{evaluation.rotation_deg:.2f}" if np.isfinite(evaluation.rotation_deg) else "-"
            row += [_cm(evaluation.rmse_3d), _cm(evaluation.max_3d), attitude, *_nees_text(evaluation)]
        else:
            row += ["-", "-", "-", "-", "-"]
        row += [f"{run.runtime:.1f}", "-" if run.cpu_time is None else f"{run.cpu_time:.1f}", f"{factor:.1f}" if run.ok else "-"]
        rows.append(row)
    return header, rows


def failure_lines(comparison: Comparison) -> list[str]:
    """One line per failed method (and the missing bound): what went wrong."""
    lines = [f"{run.name} failed after {run.runtime:.1f} s: {run.error}" for run in comparison.runs if not run.ok]
    if comparison.bound is None and comparison.bound_error:
        lines.append(f"Cramer-Rao bound not available: {comparison.bound_error}")
    return lines


def _parameter_label(name: str) -> str:
    if name == "rope_length":
        return "l"
    head, axis = name.rsplit("_", 1)
    return f"dt {axis}" if head == "dt" else f"t_F{head[2:]} {axis}"


def parameter_rows(comparison: Comparison) -> tuple[list[str], Rows]:
    """Final value of l, dt and t_F per method against the truth (mm for dt and t_F errors, m for
    values). Returns (header, rows)."""
    header = ["Method", "Parameter", "Estimate (m)", "Truth (m)", "Error (mm)", "1σ (mm)"]
    rows: Rows = []
    for name, evaluation in comparison.evaluations.items():
        for k, p in enumerate(evaluation.parameters):
            sigma = f"{1e3 * p.sigma:.1f}" if np.isfinite(p.sigma) else "-"
            rows.append([name if k == 0 else "", _parameter_label(p.name), f"{p.estimate:.4f}", f"{p.truth:.4f}", f"{1e3 * p.error:+.1f}", sigma])
    return header, rows


def bound_rows(comparison: Comparison) -> tuple[list[str], Rows]:
    """Root mean Cramer-Rao sigma per axis over each method's evaluated span (cm)."""
    header = ["Method", "√CRB East (cm)", "√CRB North (cm)", "√CRB Up (cm)"]
    rows = [[name, *(_cm(v) for v in e.bound_rms)] for name, e in comparison.evaluations.items() if e.bound_rms is not None]
    return header, rows


# --------------------------------------------------------------------------------------------
# Figures


def make_figures(comparison: Comparison) -> list[Figure]:
    """The report's figures as PNG bytes (efficiency only with a bound and evaluations)."""
    plots: list[tuple[str, str, Callable]] = [
        ("paths.png", "Paths (top view): UAV GNSS/INS, bird truth and each method's bird estimate.", report_plots.plot_paths),
    ]
    if comparison.evaluations:
        plots.append(("errors.png", "Position error over time per axis; red spans: no vision measurement; grey band: Cramer-Rao bound ±1σ.", report_plots.plot_errors))
    plots.append(("convergence.png", "Rope length l, camera offset dt and marker centres t_F against the truth over time. The filter's curves are its running estimates (convergence); a smoother's are its smoothed values, each using the whole flight (fixed lag: up to the lag).", report_plots.plot_convergence))
    plots.append(("runtime.png", "Runtime per method and real-time factor (flight duration / runtime).", report_plots.plot_runtime))
    if any(e.efficiency is not None for e in comparison.evaluations.values()):
        plots.append(("efficiency.png", "Efficiency: RMSE / sqrt(Cramer-Rao bound) per axis.", report_plots.plot_efficiency))
    return [Figure(name, caption, report_plots.figure_png(draw(comparison))) for name, caption, draw in plots]


# --------------------------------------------------------------------------------------------
# Markdown and HTML


def _intro(comparison: Comparison) -> list[tuple[str, str]]:
    items = [
        ("Flight", comparison.flight),
        ("Duration", f"{comparison.duration:.1f} s"),
        ("Conics", comparison.conics_source),
        ("Smoother vision factor", comparison.measurement),
        ("Vision outages", f"{len(comparison.outages)} ({sum(b - a for a, b in comparison.outages):.1f} s in total)"),
    ]
    if comparison.vision:
        v = comparison.vision
        items.append(("Vision pipeline", f"{v.get('frames', 0)} frames in {v.get('seconds', 0.0):.1f} s ({v.get('fps', 0.0):.1f} frames/s)"))
    if comparison.bound is not None:
        items.append(("Cramer-Rao bound", f"batch graph linearized at the truth, {len(comparison.bound)} keyframes"
                      + (f", {comparison.bound_runtime:.1f} s" if comparison.bound_runtime is not None else "")))
    elif comparison.bound_error:
        items.append(("Cramer-Rao bound", f"not available: {comparison.bound_error}"))
    if comparison.evaluations:
        items.append(("NEES covariance", ", ".join(f"{n}: {e.nees_source}" for n, e in comparison.evaluations.items())))
    if comparison.created:
        items.append(("Created", comparison.created))
    return items


_EXPLANATION = (
    "ME: mean absolute error, SD: standard deviation of the error, per East/North/Up axis (the paper's table); "
    "RMSE per axis and 3D; Att.: mean attitude error. Errors are estimate minus truth over each method's whole output. NEES: mean 3-dof position "
    "NEES with the two-sided 95 % chi-square band for the NEES series' effective number of independent samples "
    "(1 per sample would be far too narrow: neighbouring errors are correlated). RMSE/√CRB: RMSE over the root mean "
    "Cramer-Rao variance of the smoothing problem as modelled on the same span; 1 is the bound. The filter is causal "
    "and the bound is the smoothing bound, so the filter cannot reach 1; effects the estimators do not model "
    "(e.g. the simulator's hidden camera time offset) push every method above it, while one realization of slow errors "
    "can land a run below it, and so can noise that the model states larger than the simulator draws it (the bound is "
    "that of the model as the smoother states it). The bound's position sigmas include the UAV's GNSS/INS error when "
    "the smoother counts it (its default): no method can remove that error, so when it dominates, all ratios move "
    "towards 1. Runtimes: wall clock of one run on a shared machine, noisy; CPU: process CPU time of the run (all "
    "threads); x real time = flight duration / wall-clock runtime."
)


def render_markdown(comparison: Comparison, figures: list[Figure]) -> str:
    """report.md: intro, tables, figures as relative image links."""
    parts = ["# Filter vs smoother: bird localization report", ""]
    parts += [f"- **{k}**: {v}" for k, v in _intro(comparison)]
    parts += ["", "## Accuracy (paper format)", ""]
    if comparison.evaluations:
        parts += [markdown_table(*accuracy_rows(comparison)), ""]
    else:
        parts += ["No truth.csv in the flight: no accuracy figures.", ""]
    parts += ["## Summary", "", markdown_table(*summary_rows(comparison)), ""]
    failures = failure_lines(comparison)
    if failures:
        parts += ["**Failures**", ""] + [f"- {line}" for line in failures] + [""]
    header, rows = parameter_rows(comparison)
    if rows:
        parts += ["## Final parameters against the truth", "", markdown_table(header, rows), ""]
    header, rows = bound_rows(comparison)
    if rows:
        parts += ["## Cramer-Rao bound", "", markdown_table(header, rows, text_columns=1), ""]
    parts += [_EXPLANATION, ""]
    for note in comparison.notes:
        parts.append(f"> {note}")
    if comparison.notes:
        parts.append("")
    parts += ["## Figures", ""]
    for figure in figures:
        parts += [f"![{figure.caption}]({figure.name})", "", f"*{figure.caption}*", ""]
    return "\n".join(parts)


def render_html(comparison: Comparison, figures: list[Figure]) -> str:
    """report.html: the same content as the Markdown with the figures embedded (data: URIs)."""
    parts = [
        *html_head("Filter vs smoother report"),
        "<h1>Filter vs smoother: bird localization report</h1>",
        "<ul>" + "".join(f"<li><b>{html.escape(k)}</b>: {html.escape(v)}</li>" for k, v in _intro(comparison)) + "</ul>",
        "<h2>Accuracy (paper format)</h2>",
        html_table(*accuracy_rows(comparison)) if comparison.evaluations else "<p>No truth.csv in the flight: no accuracy figures.</p>",
        "<h2>Summary</h2>",
        html_table(*summary_rows(comparison)),
    ]
    failures = failure_lines(comparison)
    if failures:
        parts.append('<p><b>Failures</b></p><ul class="failed">' + "".join(f"<li>{html.escape(line)}</li>" for line in failures) + "</ul>")
    header, rows = parameter_rows(comparison)
    if rows:
        parts += ["<h2>Final parameters against the truth</h2>", html_table(header, rows)]
    header, rows = bound_rows(comparison)
    if rows:
        parts += ["<h2>Cramer-Rao bound</h2>", html_table(header, rows)]
    parts.append(f'<p class="explain">{html.escape(_EXPLANATION)}</p>')
    parts += [f'<p class="note">{html.escape(note)}</p>' for note in comparison.notes]
    parts.append("<h2>Figures</h2>")
    parts += [html_figure(figure) for figure in figures]
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(comparison: Comparison, directory: Path | str) -> ReportPaths:
    """Render the report into an existing folder: the PNG figures, report.md and report.html, each
    written atomically. Returns the paths."""
    directory = Path(directory)
    figures = make_figures(comparison)
    paths = []
    for figure in figures:
        atomic_write_bytes(directory / figure.name, figure.png)
        paths.append(directory / figure.name)
    atomic_write_text(directory / REPORT_MD, render_markdown(comparison, figures))
    atomic_write_text(directory / REPORT_HTML, render_html(comparison, figures))
    return ReportPaths(directory / REPORT_MD, directory / REPORT_HTML, tuple(paths))
