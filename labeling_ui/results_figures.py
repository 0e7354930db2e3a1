"""The Results tab's plots: Figure 5 (return) and Figure 6 (cumulative catastrophes) of a project's runs,
one line per algorithm and variant (the seeds' mean) in a 95% bootstrap band
(``core.evaluation.run_compare.GroupCurves``), a dotted line where a run took up a new Blocker."""

from __future__ import annotations

import numpy as np
import plotly.graph_objects as go
from plotly.colors import qualitative

from core.evaluation.run_compare import GroupCurves
from core.evaluation.run_tables import curve_title


def _rgba(colour: str, alpha: float) -> str:
    """A ``#rrggbb`` colour as ``rgba(...)`` with opacity ``alpha``."""
    r, g, b = (int(colour[i:i + 2], 16) for i in (1, 3, 5))
    return f"rgba({r}, {g}, {b}, {alpha})"


def _finite(values: np.ndarray) -> list[float | None]:
    """Values for plotly's JSON: NaN (no seed has finished an episode by then) as a gap."""
    return [float(v) if np.isfinite(v) else None for v in values]


def curves_figure(groups: list[GroupCurves], key: str, window: int) -> go.Figure:
    """One curve of ``core.evaluation.run_compare.CURVE_KEYS`` for every group against env steps: the
    band as a filled area between its low and high edges, the mean as a line, named with its seeds."""
    fig = go.Figure()
    palette = qualitative.Plotly
    for index, group in enumerate(groups):
        colour = palette[index % len(palette)]
        mean, low, high = group.bands[key]
        x = group.grid.tolist()
        band_style = {"mode": "lines", "line": {"width": 0}, "hoverinfo": "skip", "showlegend": False,
                      "legendgroup": group.label}
        fig.add_trace(go.Scatter(x=x, y=_finite(high), **band_style))
        fig.add_trace(go.Scatter(x=x, y=_finite(low), fill="tonexty", fillcolor=_rgba(colour, 0.2), **band_style))
        seeds = len(group.seeds)
        fig.add_trace(go.Scatter(
            x=x, y=_finite(mean), mode="lines", line={"color": colour, "width": 2}, legendgroup=group.label,
            name=f"{group.label} ({seeds} seed{'s' if seeds != 1 else ''})",
        ))
        for step, label in group.blocker_changes:  # a run took up a new Blocker while it trained
            fig.add_vline(x=step, line={"dash": "dot", "color": colour, "width": 1}, annotation_text=label)
    fig.update_layout(
        margin={"l": 45, "r": 10, "t": 30, "b": 35},
        title={"text": curve_title(key, window), "font": {"size": 12}}, xaxis={"title": "env steps"},
        legend={"orientation": "h", "y": -0.25, "font": {"size": 10}},
    )
    return fig
