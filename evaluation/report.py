"""The bird localization report: Markdown with PNG figures beside it, and one self-contained HTML
page (figures embedded as base64 PNG, the interactive map with plotly.js inline, no external
resource: it opens offline).

The report needs no truth: on a real flight it says whether the run went well (measurement
consistency, gating, marker visibility, uncertainty, the estimators against each other, the
bird's swing, the slow parameters, processing times, the map coloured by sigma). With a truth
(a simulated flight) the accuracy sections are added and the map is coloured by the error; without
one, no section or caption speaks of it. :func:`write_report` renders a
:class:`evaluation.comparison.Comparison` into a folder; the tables come from the ``*_rows``
functions, so the Markdown, the HTML and the CLI's printed table show the same numbers.
"""

from __future__ import annotations

import html
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from evaluation import report_plots
from evaluation.comparison import AXES, Comparison
from evaluation.health import Verdict, innovation_rows
from evaluation.page import Figure, Rows, html_figure, html_head, html_table, markdown_table
from fgloc.base.atomic import atomic_write_bytes, atomic_write_text

REPORT_MD = "report.md"
REPORT_HTML = "report.html"

@dataclass(frozen=True)
class Section:
    """One section of the report: an anchor ``id``, its title, a paragraph, tables (header, rows),
    figures and, in the HTML only, a fragment (the interactive map)."""

    id: str
    title: str
    text: str = ""
    tables: tuple[tuple[list[str], Rows], ...] = ()
    figures: tuple[Figure, ...] = ()
    html: str = ""
    markdown_note: str = ""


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
    runtime and real-time factor; without a truth, the samples and the median one-sigma per axis
    instead of the errors. Returns (header, rows)."""
    timing = ["Runtime (s)", "CPU (s)", "x real time"]
    if comparison.has_truth:
        header = ["Method", "Status", "3D RMSE (cm)", "3D max (cm)", "Att. (deg)", "NEES", "NEES 95% band", *timing]
    else:
        header = ["Method", "Status", "Samples", "median σ East (cm)", "median σ North (cm)", "median σ Up (cm)", *timing]
    rows: Rows = []
    for run in comparison.runs:
        evaluation = comparison.evaluations.get(run.name)
        status = "ok" if run.ok else "failed"
        factor = comparison.real_time_factor(run)
        row = [run.name, status]
        if comparison.has_truth and evaluation is not None:
            attitude = f"{evaluation.rotation_deg:.2f}" if np.isfinite(evaluation.rotation_deg) else "-"
            row += [_cm(evaluation.rmse_3d), _cm(evaluation.max_3d), attitude, *_nees_text(evaluation)]
        elif comparison.has_truth or not run.ok:
            row += ["-"] * (5 if comparison.has_truth else 4)
        else:
            std = run.estimate.std
            row += [str(len(run.estimate))] + [_cm(float(np.median(std[a]))) if a in std else "-" for a in AXES]
        row += [f"{run.runtime:.1f}", "-" if run.cpu_time is None else f"{run.cpu_time:.1f}", f"{factor:.1f}" if run.ok else "-"]
        rows.append(row)
    return header, rows


def failure_lines(comparison: Comparison) -> list[str]:
    """One line per failed method (and, on a flight with a truth, the missing bound): what went wrong."""
    lines = [f"{run.name} failed after {run.runtime:.1f} s: {run.error}" for run in comparison.runs if not run.ok]
    if comparison.has_truth and comparison.bound is None and comparison.bound_error:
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


def innovation_table(comparison: Comparison) -> tuple[list[str], Rows]:
    """The measurement consistency table (:func:`evaluation.health.innovation_rows`)."""
    residuals = {run.name: run.diagnostics["normalized_residuals"] for run in comparison.runs
                 if run.ok and isinstance(run.diagnostics.get("normalized_residuals"), dict)}
    innovations = {run.name: run.innovations for run in comparison.runs if run.innovations is not None}
    header = ["Estimator", "Measurement", "Statistic", "Count", "dof", "median / χ² median", "mean / dof", "> χ² 95 %", "Gated", "Verdict"]
    rows = []
    for row in innovation_rows(innovations, residuals, comparison.fix_consistency):
        verdict = row.verdict.value if row.verdict is Verdict.CONSISTENT else row.verdict.value.upper()
        rows.append([row.method, row.kind, row.statistic.value, str(row.count), str(row.dof), f"{row.median_ratio:.2f}", f"{row.mean_ratio:.2f}",
                     f"{100 * row.above_95:.1f} %", str(row.gated), verdict])
    return header, rows


def visibility_rows(comparison: Comparison) -> tuple[list[str], Rows]:
    """Share of camera frames with each marker's ring, and the vision outages."""
    header = ["Marker ring", "Frames with a conic", "Share"]
    table = comparison.visibility or {}
    rows = [[name.replace("m", "marker ", 1).replace("_", " "), f"{int(np.sum(v))} of {len(v)}", f"{100 * np.mean(v):.1f} %"]
            for name, v in table.items() if name != "t" and len(v)]
    return header, rows


def visibility_per_minute(comparison: Comparison) -> tuple[list[str], Rows]:
    """Per minute of flight: frames, and the share of them with each marker's two rings."""
    table = comparison.visibility or {}
    t = np.asarray(table.get("t", []), float)
    markers = sorted({name.split("_")[0] for name in table if name != "t"}, key=lambda m: (len(m), m))
    header = ["Minute", "Frames", *(f"marker {m[1:]} (both rings)" for m in markers)]
    if len(t) == 0:
        return header, []
    minute = np.floor((t - t[0]) / 60.0).astype(int)
    rows = []
    for k in np.unique(minute):
        inside = minute == k
        shares = [np.mean(np.asarray(table[f"{m}_outer"], bool)[inside] & np.asarray(table[f"{m}_inner"], bool)[inside]) for m in markers]
        rows.append([str(k + 1), str(int(inside.sum())), *(f"{100 * v:.1f} %" for v in shares)])
    return header, rows


def difference_rows(comparison: Comparison, reference: str = "batch") -> tuple[list[str], Rows]:
    """RMS and largest difference of each estimator from the batch per axis (cm)."""
    from evaluation.health import difference

    header = ["Difference", "RMS East (cm)", "RMS North (cm)", "RMS Up (cm)", "max 3D (cm)"]
    runs = {run.name: run for run in comparison.runs if run.ok}
    if reference not in runs:
        return header, []
    rows = []
    for name, run in runs.items():
        if name == reference:
            continue
        _, d = difference(run.estimate, runs[reference].estimate)
        if len(d):
            rms = np.sqrt(np.mean(d**2, axis=0))
            rows.append([f"{name} - {reference}", *(_cm(v) for v in rms), _cm(float(np.max(np.linalg.norm(d, axis=1))))])
    return header, rows


# --------------------------------------------------------------------------------------------
# Sections and figures


def _figure(name: str, caption: str, draw: Callable, comparison: Comparison) -> Figure:
    return Figure(name, caption, report_plots.figure_png(draw(comparison)))


INNOVATION_TEXT = (
    "Each measurement type against the sigmas the estimators gave it (no reference trajectory needed). UKF: the normalized innovation squared of "
    "each update (chi-square with the block's dimension if the filter's model holds; it also carries the UAV's pose error and "
    "the prediction, which dominate a fix's, so its fiducial row reads far below 1 whatever the fix sigmas; its fix_difference row, the two "
    "markers' fix innovations differenced in each frame, cancels the UAV's pose error and is the check of the fix covariance: it does "
    "not see an error both markers share). Fixes: the disagreement of a marker's two rings under the fixes' own "
    "covariances (chi-square(3); the edge noise is calibrated on it unless fixed by hand, so a large value means the fix "
    "sigmas in use are too small). Smoothers: the whitened post-fit residuals (somewhat below chi-square, as the solution "
    "absorbs part of the noise; mean for median). Verdict: OVERCONFIDENT when the median is more than "
    "twice the chi-square median (sigmas too small: the estimate is more certain than its data), CONSERVATIVE below half."
)


def build_sections(comparison: Comparison) -> list[Section]:
    """The report's sections in order (the accuracy ones only with a truth)."""
    P = report_plots
    sections: list[Section] = []
    truth = comparison.has_truth
    failures = failure_lines(comparison)
    summary_text = " ".join(f"Failed: {line}." for line in failures)
    sections.append(Section("summary", "Summary", summary_text, (summary_rows(comparison),)))
    if truth:
        tables = [accuracy_rows(comparison)] if comparison.evaluations else []
        for rows in (parameter_rows(comparison), bound_rows(comparison)):
            if rows[1]:
                tables.append(rows)
        figures = [_figure("paths.png", "Paths (top view): UAV GNSS/INS, bird truth and each method's bird estimate.", P.plot_paths, comparison)]
        if comparison.evaluations:
            figures.append(_figure("errors.png", "Position error over time per axis; red spans: no vision measurement; grey band: Cramer-Rao bound ±1σ.", P.plot_errors, comparison))
        if any(e.efficiency is not None for e in comparison.evaluations.values()):
            figures.append(_figure("efficiency.png", "Efficiency: RMSE / sqrt(Cramer-Rao bound) per axis.", P.plot_efficiency, comparison))
        sections.append(Section("accuracy", "Accuracy against the truth (paper format)", _EXPLANATION, tuple(tables), tuple(figures)))
    else:
        sections.append(Section("paths", "Paths", "", (), (_figure("paths.png", "Paths (top view): UAV GNSS/INS and each method's bird estimate.", P.plot_paths, comparison),)))
    sections.append(Section("innovations", "Measurement consistency (normalized innovations)", INNOVATION_TEXT, (innovation_table(comparison),),
                            (_figure("innovations.png", "Normalized innovations per measurement type over time, with the 95 % line and the filter's gate; red spans: no vision.", P.plot_innovations, comparison),)))
    sections.append(Section("gating", "Gated and rejected measurements", "Updates the filter's chi-square gate rejected, per 10 s and measurement type, against those it used.",
                            (), (_figure("gating.png", "Gated measurements per 10 s (bars) and used ones (line) per filter.", P.plot_gating, comparison),)))
    visibility_figures = [_figure("visibility.png", "Frames with a conic per marker and ring; red spans: vision outages.", P.plot_visibility, comparison)]
    visibility_text = f"{len(comparison.outages)} vision outages, {sum(b - a for a, b in comparison.outages):.1f} s in total."
    if comparison.contact_sheet is not None:
        visibility_figures.append(Figure("vision_contact_sheet.jpg", "What the vision stage saw (fgloc vision --overlay): regions, fitted rings, marker ids and scores.",
                                         comparison.contact_sheet))
    if comparison.overlay_video:
        visibility_text += f" Overlay video: {comparison.overlay_video}."
    sections.append(Section("visibility", "Marker visibility", visibility_text, (visibility_rows(comparison), visibility_per_minute(comparison)),
                            tuple(visibility_figures)))
    sections.append(Section("uncertainty", "Uncertainty over time", "Each estimator's one-sigma position uncertainty per axis, as written in its estimate.csv.",
                            (), (_figure("sigma.png", "One-sigma position uncertainty per axis and estimator (log scale); red spans: no vision.", P.plot_sigma, comparison),)))
    header, rows = difference_rows(comparison)
    if rows:
        sections.append(Section("differences", "Estimators against the batch", "The filter and the fixed-lag smoother minus the batch (the estimate with the most information), per axis.",
                                ((header, rows),), (_figure("differences.png", "UKF - batch and fixed-lag - batch per axis; shaded: the batch's ±1σ.", P.plot_differences, comparison),)))
    sections.append(Section("swing", "Swing and height", "The rope's angle from the vertical under the attach point, and the heights of the bird and the UAV above the local frame's origin.",
                            (), (_figure("swing.png", "Swing angle per estimator and height profile.", P.plot_swing, comparison),)))
    convergence = ("Rope length l, camera offset dt and marker centres t_F against the truth over time. " if truth else
                   "Rope length l, camera offset dt and marker centres t_F over time, with their ±1σ. ")
    convergence += "The filter's curves are its running estimates (convergence); a smoother's are its smoothed values, each using the whole flight (fixed lag: up to the lag)."
    sections.append(Section("parameters", "Slow parameters (l, dt, t_F)", "", (), (_figure("convergence.png", convergence, P.plot_convergence, comparison),)))
    sections.append(Section("runtime", "Processing times", "", (), (_figure("runtime.png", "Runtime per method and real-time factor (flight duration / runtime).", P.plot_runtime, comparison),)))
    from evaluation.report_map import map_html

    colour = "the 3D error against the truth" if comparison.evaluations else "the horizontal one-sigma"
    sections.append(Section("map", "Map", f"The bird's path per estimator over the UAV's (local East/North, metres), coloured by {colour}; "
                            "zoom with the mouse, hover for time and values.", html=map_html(comparison),
                            markdown_note="The interactive map is in report.html; paths.png is its static view."))
    return sections


def make_figures(comparison: Comparison) -> list[Figure]:
    """Every PNG figure of the report, in section order."""
    return [figure for section in build_sections(comparison) for figure in section.figures]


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
    if comparison.has_truth:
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


def render_markdown(comparison: Comparison, sections: list[Section]) -> str:
    """report.md: intro, then each section's text, tables and figures (relative image links)."""
    parts = [f"# {TITLE}", ""]
    parts += [f"- **{k}**: {v}" for k, v in _intro(comparison)]
    parts.append("")
    for note in comparison.notes:
        parts += [f"> {note}", ""]
    for section in sections:
        parts += [f"## {section.title}", ""]
        if section.text:
            parts += [section.text, ""]
        for header, rows in section.tables:
            parts += [markdown_table(header, rows), ""]
        for figure in section.figures:
            parts += [f"![{figure.caption}]({figure.name})", "", f"*{figure.caption}*", ""]
        if section.markdown_note:
            parts += [section.markdown_note, ""]
    return "\n".join(parts)


TITLE = "Bird localization report"


def _verdict_class(cell: str) -> str:
    """The stylesheet class of a consistency verdict's cell (red overconfident, amber conservative)."""
    return {Verdict.OVERCONFIDENT.value.upper(): "flag", Verdict.CONSERVATIVE.value.upper(): "warn"}.get(cell, "")


def render_html(comparison: Comparison, sections: list[Section]) -> str:
    """report.html: the same content as the Markdown, figures embedded (data: URIs), the map with
    plotly.js inline, one ``<section>`` per section (its anchor is the section's id)."""
    from evaluation.report_map import plotly_javascript

    parts = [
        *html_head(TITLE, script=plotly_javascript()),
        f"<h1>{TITLE}</h1>",
        "<ul>" + "".join(f"<li><b>{html.escape(k)}</b>: {html.escape(v)}</li>" for k, v in _intro(comparison)) + "</ul>",
        "<nav>" + "".join(f'<a href="#{s.id}">{html.escape(s.title)}</a>' for s in sections) + "</nav>",
    ]
    parts += [f'<p class="note">{html.escape(note)}</p>' for note in comparison.notes]
    for section in sections:
        parts.append(f'<section id="{section.id}"><h2>{html.escape(section.title)}</h2>')
        if section.text:
            parts.append(f'<p class="explain">{html.escape(section.text)}</p>')
        for header, rows in section.tables:
            parts.append(html_table(header, rows, highlight=_verdict_class))
        parts += [html_figure(figure) for figure in section.figures]
        if section.html:
            parts.append(section.html)
        parts.append("</section>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(comparison: Comparison, directory: Path | str) -> ReportPaths:
    """Render the report into an existing folder: the PNG figures, report.md and report.html, each
    written atomically. Returns the paths."""
    directory = Path(directory)
    sections = build_sections(comparison)
    paths = []
    for figure in (f for section in sections for f in section.figures):
        atomic_write_bytes(directory / figure.name, figure.png)
        paths.append(directory / figure.name)
    atomic_write_text(directory / REPORT_MD, render_markdown(comparison, sections))
    atomic_write_text(directory / REPORT_HTML, render_html(comparison, sections))
    return ReportPaths(directory / REPORT_MD, directory / REPORT_HTML, tuple(paths))
