"""The report's interactive map: the bird's path per estimator over the UAV's, in the local ENU
frame, coloured by the horizontal one-sigma (or, with a truth, by the 3D error), zoomable in the
browser. plotly renders it; its JavaScript is embedded once in the report (no network: the page
works offline, and no map tiles are fetched)."""

from __future__ import annotations

import numpy as np
from matplotlib.colors import to_hex

from evaluation.comparison import Comparison
from evaluation.report_plots import method_color

MAX_POINTS = 4000  # per estimator: enough to zoom into a swing, small enough for the page
MAP_DIV = "fgloc-map"


def _thin(n: int) -> np.ndarray:
    return np.arange(0, n, max(1, int(np.ceil(n / MAX_POINTS))))


def map_figure(comparison: Comparison):
    """The plotly Figure of the map (see the module docstring)."""
    import plotly.graph_objects as go

    figure = go.Figure()
    figure.add_trace(go.Scattergl(x=comparison.uav_position[:, 0], y=comparison.uav_position[:, 1], mode="lines", name="UAV (GNSS/INS)",
                                  line={"color": "#999999", "width": 1}, hoverinfo="skip"))
    by_error = bool(comparison.evaluations)
    shown: list[np.ndarray] = []
    label = "3D error (cm)" if by_error else "horizontal σ (cm)"
    for run in comparison.runs:
        if not run.ok:
            continue
        estimate = run.estimate
        if by_error and run.name in comparison.evaluations and comparison.evaluations[run.name].errors is not None:
            errors = comparison.evaluations[run.name].errors
            t, value = errors.t, 100 * np.linalg.norm(errors.position, axis=1)
            position = estimate.at(t).position
        elif "east" in estimate.std and "north" in estimate.std:
            t, position = estimate.t, estimate.position
            value = 100 * np.hypot(estimate.std["east"], estimate.std["north"])
        else:
            t, position, value = estimate.t, estimate.position, np.full(len(estimate), np.nan)
        keep = _thin(len(t))
        shown.append(value[keep])
        figure.add_trace(go.Scattergl(
            x=position[keep, 0], y=position[keep, 1], mode="markers+lines", name=run.name,
            line={"color": to_hex(method_color(run.name)), "width": 0.6},
            marker={"size": 4, "color": value[keep], "coloraxis": "coloraxis"},
            customdata=np.column_stack([t[keep], value[keep], position[keep, 2]]),
            hovertemplate=f"{run.name}<br>t %{{customdata[0]:.2f}} s<br>E %{{x:.3f}} m, N %{{y:.3f}} m, U %{{customdata[2]:.3f}} m"
                          f"<br>{label} %{{customdata[1]:.2f}}<extra></extra>",
        ))
    figure.update_layout(
        title=f"Bird path, top view, coloured by {label} (drag to zoom, double-click to reset; legend toggles estimators)",
        xaxis={"title": "East (m)", "scaleanchor": "y", "scaleratio": 1}, yaxis={"title": "North (m)"},
        coloraxis={"colorscale": "Viridis", "colorbar": {"title": label}, **_colour_range(shown)}, height=650, margin={"l": 60, "r": 20, "t": 60, "b": 50},
        legend={"x": 0.0, "y": 1.0, "bgcolor": "rgba(255,255,255,0.7)"},
    )
    return figure


def _colour_range(values: list[np.ndarray]) -> dict:
    """The 2nd to 98th percentile: the start-up transient would take the whole colour scale."""
    finite = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.zeros(0)
    if len(finite) < 2:
        return {}
    low, high = np.percentile(finite, [2, 98])
    return {"cmin": float(low), "cmax": float(max(high, low + 1e-6))}


def map_html(comparison: Comparison) -> str:
    """The map as an HTML fragment (a div and its script) for a page that loads plotly.js once."""
    import plotly.io as pio

    return pio.to_html(map_figure(comparison), include_plotlyjs=False, full_html=False, div_id=MAP_DIV,
                       config={"displaylogo": False, "responsive": True, "scrollZoom": True})


def plotly_javascript() -> str:
    """plotly.js itself, to inline in the page (offline)."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()
