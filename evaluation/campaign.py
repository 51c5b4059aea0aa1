"""Statistics over a campaign's table (one row per run; :mod:`fgloc.app.campaign`): the estimators
compared in expectation rather than on one realization.

Plain functions of a pandas DataFrame with the columns the campaign writes (``scenario, seed,
duration, method, status``, ``rmse_<axis>``, ``z_<parameter>``, the bound's ``crb_<axis>``, ...):

- :func:`method_means`: mean and standard error over seeds per scenario and method;
- :func:`paired_differences`: the paired difference of two methods on the same flights, with its
  standard error and the number of flights on which it holds (``holds``: difference <= 0);
- :func:`efficiency`: RMSE / sqrt(CRB) per flight, averaged over seeds;
- :func:`z_calibration`: the z-scores of the final parameters against N(0, 1);

and :func:`write_summary`, which writes summary.md and a self-contained summary.html with figures
(error distributions, z-score histograms). Units: metres for errors, the parameters' own for z.
"""

from __future__ import annotations

import html
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from evaluation.page import Figure, html_figure, html_head, html_table, markdown_table  # noqa: E402
from evaluation.report_plots import figure_png, method_color  # noqa: E402
from fgloc.base.atomic import atomic_write_bytes, atomic_write_text  # noqa: E402

AXES = ("east", "north", "up")
PARAMETERS = ("rope_length", "dt_x", "dt_y", "dt_z")
FLIGHT_COLUMNS = ["scenario", "seed", "duration"]
BOUND = "bound"
SUMMARY_MD = "summary.md"
SUMMARY_HTML = "summary.html"
ALL = "all"  # the scenario label of statistics over every flight of the campaign


@dataclass(frozen=True)
class Paired:
    """``later`` minus ``earlier`` over the flights both ran: per axis the mean and its standard
    error (m), ``holds`` the flights where the difference is <= 0, ``cases`` how many flights."""

    scenario: str
    later: str
    earlier: str
    mean: np.ndarray
    standard_error: np.ndarray
    holds: np.ndarray
    cases: int

    def below_zero(self, sigmas: float = 2.0) -> np.ndarray:
        """Per axis: the difference is below zero by more than ``sigmas`` standard errors."""
        return self.mean + sigmas * self.standard_error < 0.0

    def not_above_zero(self, sigmas: float = 2.0) -> np.ndarray:
        """Per axis: the difference is not above zero by more than ``sigmas`` standard errors."""
        return self.mean - sigmas * self.standard_error <= 0.0


def ok_runs(table: pd.DataFrame) -> pd.DataFrame:
    """The estimator runs that finished (no bound rows, no failed runs)."""
    if table.empty:
        return table
    return table[(table["status"] == "ok") & (table["method"] != BOUND)]


def _flight_key(table: pd.DataFrame) -> pd.Series:
    duration = table["duration"].astype(float).fillna(-1.0)
    return table["scenario"].astype(str) + "|" + table["seed"].astype(str) + "|" + duration.astype(str)


def _se(values: np.ndarray) -> np.ndarray:
    n = len(values)
    return values.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.full(values.shape[1:], np.nan)


def method_means(table: pd.DataFrame) -> pd.DataFrame:
    """Per scenario (and over all, scenario ``all``) and method: runs, failed runs, mean and standard
    error of each axis' RMSE (m), mean NEES and CPU seconds."""
    records = []
    estimators = table[table["method"] != BOUND] if not table.empty else table
    for scenario, group in [(ALL, estimators), *estimators.groupby("scenario", sort=False)]:
        for method, runs in group.groupby("method", sort=False):
            ok = runs[runs["status"] == "ok"]
            record = {"scenario": scenario, "method": method, "runs": len(ok), "failed": len(runs) - len(ok)}
            for axis in AXES:
                values = ok[f"rmse_{axis}"].to_numpy(float) if f"rmse_{axis}" in ok else np.array([])
                record[f"rmse_{axis}"] = float(values.mean()) if len(values) else np.nan
                record[f"se_{axis}"] = float(_se(values[:, None])[0]) if len(values) else np.nan
            record["nees"] = float(ok["nees"].mean()) if "nees" in ok and len(ok) else np.nan
            record["cpu_s"] = float(ok["cpu_s"].mean()) if len(ok) else np.nan
            records.append(record)
    return pd.DataFrame(records)


def paired_differences(table: pd.DataFrame, methods: list[str]) -> list[Paired]:
    """Every pair of ``methods`` (later minus earlier in the order given), per scenario and over all
    flights, on the flights where both finished."""
    runs = ok_runs(table)
    if runs.empty:
        return []
    runs = runs.assign(_flight=_flight_key(runs))
    out = []
    columns = [f"rmse_{axis}" for axis in AXES]
    for scenario, group in [(ALL, runs), *runs.groupby("scenario", sort=False)]:
        wide = {m: g.set_index("_flight")[columns] for m, g in group.groupby("method", sort=False)}
        for j, later in enumerate(methods):
            for earlier in methods[:j]:
                if later not in wide or earlier not in wide:
                    continue
                common = wide[later].index.intersection(wide[earlier].index)
                if len(common) == 0:
                    continue
                difference = wide[later].loc[common].to_numpy(float) - wide[earlier].loc[common].to_numpy(float)
                out.append(Paired(scenario, later, earlier, difference.mean(axis=0), _se(difference),
                                  (difference <= 0.0).sum(axis=0), len(common)))
    return out


def efficiency(table: pd.DataFrame) -> pd.DataFrame:
    """Per scenario and method: RMSE / sqrt(CRB) per axis, per flight then averaged over the seeds
    (the bound rows give the root-mean CRB variance of each flight)."""
    if table.empty or BOUND not in set(table["method"]):
        return pd.DataFrame()
    bound = table[(table["method"] == BOUND) & (table["status"] == "ok")]
    bound = bound.assign(_flight=_flight_key(bound)).set_index("_flight")
    runs = ok_runs(table)
    runs = runs.assign(_flight=_flight_key(runs))
    records = []
    for (scenario, method), group in runs.groupby(["scenario", "method"], sort=False):
        group = group[group["_flight"].isin(bound.index)]
        if group.empty:
            continue
        ratio = np.column_stack([group[f"rmse_{a}"].to_numpy(float) / bound.loc[group["_flight"], f"crb_{a}"].to_numpy(float)
                                 for a in AXES])
        record = {"scenario": scenario, "method": method, "flights": len(group)}
        record.update({f"ratio_{a}": float(v) for a, v in zip(AXES, ratio.mean(axis=0))})
        record.update({f"se_{a}": float(v) for a, v in zip(AXES, _se(ratio))})
        records.append(record)
    return pd.DataFrame(records)


def z_calibration(table: pd.DataFrame) -> pd.DataFrame:
    """Per method and parameter: the number of z-scores, their mean, their RMS (1 for a calibrated
    sigma) and the share within 2 (0.954 for N(0, 1))."""
    runs = ok_runs(table)
    records = []
    for method, group in runs.groupby("method", sort=False):
        for name in PARAMETERS:
            column = f"z_{name}"
            if column not in group:
                continue
            z = group[column].to_numpy(float)
            z = z[np.isfinite(z)]
            if len(z) == 0:
                continue
            records.append({"method": method, "parameter": name, "n": len(z), "mean_z": float(z.mean()),
                            "rms_z": float(np.sqrt(np.mean(z**2))), "within_2": float(np.mean(np.abs(z) <= 2.0))})
    return pd.DataFrame(records)


# --------------------------------------------------------------------------------------------
# Figures and pages


def _rmse_figure(table: pd.DataFrame, methods: list[str]) -> Figure | None:
    runs = ok_runs(table)
    present = [m for m in methods if m in set(runs["method"])] if not runs.empty else []
    if not present:
        return None
    figure, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
    for ax, axis in zip(axes, AXES):
        data = [100.0 * runs.loc[runs["method"] == m, f"rmse_{axis}"].to_numpy(float) for m in present]
        parts = ax.boxplot(data, tick_labels=present, patch_artist=True, widths=0.6)
        for patch, method in zip(parts["boxes"], present):
            patch.set_facecolor(method_color(method))
            patch.set_alpha(0.5)
        ax.set_title(f"RMSE {axis}")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("cm")
    figure.suptitle("Per-run RMSE over every flight of the campaign")
    figure.tight_layout()
    return Figure("rmse.png", "Distribution of each run's RMSE per axis and method (box: quartiles; whiskers 1.5 IQR).",
                  figure_png(figure))


def _z_figure(table: pd.DataFrame, methods: list[str]) -> Figure | None:
    runs = ok_runs(table)
    names = [p for p in PARAMETERS if f"z_{p}" in runs]
    present = [m for m in methods if m in set(runs["method"])] if not runs.empty else []
    if not names or not present:
        return None
    figure, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.2), sharey=True, squeeze=False)
    grid = np.linspace(-4.0, 4.0, 200)
    bins = np.linspace(-4.0, 4.0, 17)
    for ax, name in zip(axes[0], names):
        for method in present:
            z = runs.loc[runs["method"] == method, f"z_{name}"].to_numpy(float)
            z = np.clip(z[np.isfinite(z)], -3.99, 3.99)
            if len(z):
                ax.hist(z, bins=bins, density=True, histtype="step", lw=1.5, color=method_color(method), label=method)
        ax.plot(grid, np.exp(-0.5 * grid**2) / np.sqrt(2 * np.pi), "k--", lw=1, label="N(0, 1)")
        ax.set_title(f"z of {name}")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    figure.tight_layout()
    return Figure("z_scores.png", "Final parameter error / reported sigma against N(0, 1) (values beyond 4 in the last bins).",
                  figure_png(figure))


def _mm(value: float) -> str:
    return f"{1000.0 * value:.1f}" if np.isfinite(value) else "-"


def _sections(table: pd.DataFrame, methods: list[str]) -> list[tuple[str, str, list[str], list[list[str]]]]:
    """(title, explanation, header, rows) of each table of the summary."""
    sections = []
    means = method_means(table)
    if not means.empty:
        rows = [[r.scenario, r.method, str(r.runs), str(r.failed)]
                + [f"{_mm(r[f'rmse_{a}'])} +- {_mm(r[f'se_{a}'])}" for a in AXES]
                + [f"{r.nees:.2f}" if np.isfinite(r.nees) else "-", f"{r.cpu_s:.1f}"] for _, r in means.iterrows()]
        sections.append(("Mean RMSE per method", "Mean over the flights of each run's RMSE, +- its standard error (mm); "
                         "NEES: mean position NEES (3 for a consistent 3-D covariance); CPU: seconds per run.",
                         ["scenario", "method", "runs", "failed", "east", "north", "up", "NEES", "CPU s"], rows))
    pairs = paired_differences(table, methods)
    if pairs:
        rows = [[p.scenario, f"{p.later} - {p.earlier}", str(p.cases)]
                + [f"{_mm(m)} +- {_mm(s)} ({h}/{p.cases})" for m, s, h in zip(p.mean, p.standard_error, p.holds)] for p in pairs]
        sections.append(("Paired differences", "RMSE of the later method minus the earlier one on the same flights (mm), "
                         "+- the standard error of the mean difference; in brackets the flights on which it is <= 0.",
                         ["scenario", "difference", "flights", "east", "north", "up"], rows))
    ratio = efficiency(table)
    if not ratio.empty:
        rows = [[r.scenario, r.method, str(r.flights)] + [f"{r[f'ratio_{a}']:.2f} +- {r[f'se_{a}']:.2f}" for a in AXES]
                for _, r in ratio.iterrows()]
        sections.append(("Efficiency", "RMSE / sqrt(CRB) per flight, averaged over seeds (1: at the Cramer-Rao bound "
                         "of the batch graph linearized at the truth).", ["scenario", "method", "flights", "east", "north", "up"], rows))
    z = z_calibration(table)
    if not z.empty:
        rows = [[r.method, r.parameter, str(r.n), f"{r.mean_z:+.2f}", f"{r.rms_z:.2f}", f"{r.within_2:.2f}"] for _, r in z.iterrows()]
        sections.append(("Parameter z-scores", "Final error / reported sigma of each parameter: a calibrated sigma has RMS z "
                         "near 1 and 95 % within 2.", ["method", "parameter", "n", "mean z", "RMS z", "share within 2"], rows))
    return sections


def _failures(table: pd.DataFrame) -> list[str]:
    if table.empty or "error" not in table:
        return []
    failed = table[table["status"] != "ok"]
    return [f"{r.scenario} seed {r.seed} {r.method}: {r.error}" for r in failed.itertuples()]


def write_summary(table: pd.DataFrame, out: Path | str, methods: list[str], title: str = "campaign") -> list[Path]:
    """summary.md (+ its PNG figures) and a self-contained summary.html in ``out``, each written
    atomically. Returns the paths written."""
    out = Path(out)
    figures = [f for f in (_rmse_figure(table, methods), _z_figure(table, methods)) if f is not None] if not table.empty else []
    sections = _sections(table, methods) if not table.empty else []
    failures = _failures(table)
    heading = f"Campaign {title}: {len(table)} runs"
    md = [f"# {heading}", ""]
    page = [*html_head(f"Campaign {title}"), f"<h1>{html.escape(heading)}</h1>"]
    codes = sorted(table["code"].dropna().unique()) if "code" in table else []
    if codes:
        note = f"Code: {', '.join(codes)}" + (" (rows made by different code versions: compare with care)" if len(codes) > 1 else "") + "."
        md += [note, ""]
        page.append(f'<p class="{"note" if len(codes) > 1 else "explain"}">{html.escape(note)}</p>')
    for name, explanation, header, rows in sections:
        text_columns = 2 if header[1] in ("method", "difference", "parameter") else 1
        md += [f"## {name}", "", explanation, "", markdown_table(header, rows, text_columns), ""]
        page += [f"<h2>{html.escape(name)}</h2>", f'<p class="explain">{html.escape(explanation)}</p>', html_table(header, rows, text_columns)]
    if failures:
        md += ["## Failed runs", ""] + [f"- {line}" for line in failures] + [""]
        page += ["<h2>Failed runs</h2>", '<ul class="failed">' + "".join(f"<li>{html.escape(x)}</li>" for x in failures) + "</ul>"]
    md += ["## Figures", ""]
    page.append("<h2>Figures</h2>")
    written = []
    for figure in figures:
        atomic_write_bytes(out / figure.name, figure.png)
        written.append(out / figure.name)
        md += [f"![{figure.caption}]({figure.name})", "", f"*{figure.caption}*", ""]
        page.append(html_figure(figure))
    page.append("</body></html>")
    atomic_write_text(out / SUMMARY_MD, "\n".join(md))
    atomic_write_text(out / SUMMARY_HTML, "\n".join(page) + "\n")
    return written + [out / SUMMARY_MD, out / SUMMARY_HTML]
