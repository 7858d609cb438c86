"""A KPI's symbolic formulas: their Pareto front, and where one stays within budget."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import plotly.graph_objects as go

from . import look
from .look import BUDGET, FORECAST, MEASURED


def pareto_front(complexity, loss, *, kpi: str, chosen: int | None = None) -> go.Figure:
    """Loss against complexity of a KPI's formulas; chosen: index of the formula in use."""
    complexity = np.asarray(complexity, dtype=float)
    loss = np.asarray(loss, dtype=float)
    order = np.argsort(complexity)
    fig = look.base(f"{kpi}: Pareto front of formulas")
    fig.add_scatter(
        x=complexity[order],
        y=loss[order],
        mode="lines+markers",
        line={"shape": "hv", "color": MEASURED},
        name="formulas",
        hovertemplate="complexity %{x}<br>loss %{y:.3g}<extra></extra>",
    )
    if chosen is not None:
        fig.add_scatter(
            x=[complexity[chosen]],
            y=[loss[chosen]],
            mode="markers",
            marker={"size": 14, "color": FORECAST, "symbol": "star"},
            name="chosen",
        )
    positive = loss[np.isfinite(loss)]
    fig.update_yaxes(
        title_text="loss (MSE)", type="log" if positive.size and positive.min() > 0 else "linear"
    )
    fig.update_xaxes(title_text="complexity (tree nodes)")
    return fig


def operating_region(
    axes: Mapping[str, Sequence[float]], kpi_values, within, *, kpi: str, budget: float
) -> go.Figure:
    """Where a KPI formula stays within budget over one or two features (others held).

    axes: feature -> grid (1-d); kpi_values, within: (len(a0),) or (len(a0), len(a1)),
    the first feature along axis 0.
    """
    names = list(axes)
    kpi_values = np.asarray(kpi_values, dtype=float)
    within = np.asarray(within, dtype=bool)
    fig = look.base(f"{kpi} within budget {budget:.4g}", height=420)
    if len(names) == 1:
        x = np.asarray(axes[names[0]], dtype=float)
        fig.add_scatter(x=x, y=kpi_values, mode="lines", line={"color": MEASURED}, name=kpi)
        fig.add_scatter(
            x=x[within],
            y=kpi_values[within],
            mode="markers",
            marker={"color": "#2e8b57", "size": 5},
            name="within budget",
        )
        look.rule(fig, y=budget, line={"color": BUDGET, "dash": "dash"})
        fig.update_xaxes(title_text=look.short(names[0]))
        fig.update_yaxes(title_text=kpi)
        return fig
    x = np.asarray(axes[names[0]], dtype=float)
    y = np.asarray(axes[names[1]], dtype=float)
    # heatmap z is (rows = y, columns = x): transpose the (x, y) grid
    fig.add_heatmap(
        x=x,
        y=y,
        z=kpi_values.T,
        colorscale="Viridis",
        colorbar=look.colorbar(kpi, len=1.0),
        name=kpi,
    )
    fig.add_contour(
        x=x,
        y=y,
        z=within.T.astype(float),
        contours={"start": 0.5, "end": 0.5, "size": 1, "coloring": "none"},
        line={"color": "white", "width": 3},
        showscale=False,
        name="budget boundary",
    )
    fig.update_xaxes(title_text=look.short(names[0]))
    fig.update_yaxes(title_text=look.short(names[1]))
    return fig
