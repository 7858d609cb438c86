"""The scene: the vehicle on its reference path or race track, with obstacles."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import plotly.graph_objects as go

from . import look
from .look import BUDGET, FORECAST, MEASURED


def _car_outline(x: float, y: float, psi: float, length: float, width: float):
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1], [1, 1]]) * [length / 2, width / 2]
    c, s = np.cos(psi), np.sin(psi)
    rotated = corners @ np.array([[c, s], [-s, c]])
    return rotated[:, 0] + x, rotated[:, 1] + y


def vehicle_on_path(
    path: Mapping[str, Sequence[float]] | None,
    pose: tuple[float, float, float],
    *,
    trace_x=None,
    trace_y=None,
    obstacles: Sequence[Mapping[str, float]] = (),
    length: float = 4.5,
    width: float = 1.9,
    title: str = "vehicle at this instant",
) -> go.Figure:
    """The vehicle (x, y in m, heading psi in rad) on its reference path or race track.

    path: {"x", "y"} centerline, plus "left_x/left_y/right_x/right_y" edges for a
    track. trace_x/trace_y: the path driven so far. obstacles: {"x", "y", "r"} (m).
    """
    fig = look.base(title, height=420)
    if path:
        for edge in ("left", "right"):
            if f"{edge}_x" in path:
                fig.add_scatter(
                    x=path[f"{edge}_x"],
                    y=path[f"{edge}_y"],
                    mode="lines",
                    line={"color": "#555555", "width": 1},
                    name="track edge",
                    legendgroup="edge",
                    showlegend=edge == "left",
                )
        fig.add_scatter(
            x=path["x"],
            y=path["y"],
            mode="lines",
            line={"color": "#999999", "dash": "dash", "width": 1},
            name="reference path",
        )
    if trace_x is not None and len(trace_x):
        fig.add_scatter(
            x=trace_x, y=trace_y, mode="lines", line={"color": FORECAST, "width": 2}, name="driven"
        )
    for ob in obstacles:
        r = float(ob.get("r", 0.5))
        fig.add_shape(
            type="circle",
            x0=ob["x"] - r,
            x1=ob["x"] + r,
            y0=ob["y"] - r,
            y1=ob["y"] + r,
            line={"color": BUDGET},
            fillcolor="rgba(192,57,43,0.25)",
        )
    x, y, psi = (float(v) for v in pose)
    cx, cy = _car_outline(x, y, psi, length, width)
    fig.add_scatter(
        x=cx, y=cy, fill="toself", mode="lines", line={"color": MEASURED}, name="vehicle"
    )
    fig.update_yaxes(scaleanchor="x", scaleratio=1, title_text="y (m)")
    fig.update_xaxes(title_text="x (m)")
    return fig
