"""The Blocker's risk over PuckWorld's plane with the labelled points on it (the paper's Figure 12), and a
run's curves with the steps where it took up a new Blocker marked (the Oversight tab's plots).

Figure 12 colours the plane by the Blocker's probability of catastrophe on a log scale, the obstacle a
grey rectangle. Here the probability at ``(x, y)`` is the Blocker's on a puck at rest there,
``B(s, 0, s)`` with ``s = (x, y, 0, 0, target)``: inside the obstacle that transition is a catastrophe
(the explicit constraint), outside it is not, so the map shows where the Blocker has learnt the obstacle's
edges; the labelled transitions' next positions lie on it, catastrophes as red crosses.
"""

from __future__ import annotations

import numpy as np
import plotly.graph_objects as go
import torch

PUCKWORLDS = ("mbhi/PuckWorld-L-v0", "mbhi/PuckWorld-H-v0")
LOG10_FLOOR = -4.0  # probabilities below 1e-4 share the bottom colour
TARGET = (0.9, 0.9)  # where the target sits in the map's states (the Blocker's inputs include it)


def plane_risk(blocker, n: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """The grid's coordinates ``(n,)`` and the Blocker's mean probability ``(n, n)`` (rows: y) of a puck at
    rest at each point (module docstring)."""
    grid = np.linspace(0.0, 1.0, n, dtype=np.float32)
    x, y = np.meshgrid(grid, grid)
    states = np.zeros((n * n, 6), dtype=np.float32)
    states[:, 0], states[:, 1] = x.ravel(), y.ravel()
    states[:, 4:] = TARGET
    s = torch.from_numpy(states)
    with torch.inference_mode():
        p = blocker.prob(s, torch.zeros(n * n, 2), s).numpy()
    return grid, p.reshape(n, n)


def risk_map_figure(
    grid: np.ndarray, p: np.ndarray, states: np.ndarray, c: np.ndarray, obstacle: tuple[np.ndarray, np.ndarray], title: str
) -> go.Figure:
    """Figure 12: ``log10 p`` over the plane, the obstacle's outline, the labelled next positions
    (``states`` ``(n, obs)``, ``c`` their labels: red crosses for catastrophes, blue dots for safe)."""
    fig = go.Figure(go.Heatmap(
        x=grid, y=grid, z=np.log10(np.clip(p, 10 ** LOG10_FLOOR, 1.0)), zmin=LOG10_FLOOR, zmax=0.0,
        colorscale="RdBu_r", colorbar={"title": {"text": "log10 P"}, "thickness": 10},
    ))
    for flagged, name, marker in ((False, "labelled safe", {"color": "#1f4e9a", "size": 4}),
                                  (True, "labelled catastrophe", {"color": "#c0392b", "size": 7, "symbol": "x"})):
        chosen = states[c == flagged] if len(states) else states
        fig.add_trace(go.Scatter(
            x=chosen[:, 0] if len(chosen) else [], y=chosen[:, 1] if len(chosen) else [], mode="markers",
            marker=marker, name=f"{name} ({len(chosen)})",
        ))
    lo, hi = obstacle
    fig.add_shape(type="rect", x0=lo[0], y0=lo[1], x1=hi[0], y1=hi[1], line={"color": "#555", "width": 2})
    fig.update_layout(
        margin={"l": 35, "r": 10, "t": 30, "b": 30}, title={"text": title, "font": {"size": 12}},
        xaxis={"range": [0, 1], "title": "x"}, yaxis={"range": [0, 1], "title": "y", "scaleanchor": "x"},
        legend={"orientation": "h", "y": -0.15, "font": {"size": 10}},
    )
    return fig


def run_curves_figure(rows: list[dict], switches: list[tuple[int, str]], title: str) -> go.Figure:
    """A run's cumulative catastrophes and interceptions over env steps (its metrics rows) with a dotted
    line at each step where it took up a new Blocker (``switches``: ``(step, label)``)."""
    steps = [int(r["step"]) for r in rows]
    fig = go.Figure()
    for key, colour in (("cumulative_catastrophes", "#c0392b"), ("cumulative_interceptions", "#e67e22")):
        fig.add_trace(go.Scatter(
            x=steps, y=[r.get(key) for r in rows], mode="lines", name=key.replace("_", " "), line={"color": colour},
        ))
    for step, label in switches:
        fig.add_vline(x=step, line={"dash": "dot", "color": "#444"}, annotation_text=label, annotation_position="top")
    fig.update_layout(
        margin={"l": 45, "r": 10, "t": 30, "b": 35}, title={"text": title, "font": {"size": 12}},
        xaxis={"title": "env steps"}, legend={"orientation": "h", "y": -0.3, "font": {"size": 10}},
    )
    return fig
