"""The live monitor's figure: a KPI of one run against its monitor's forecasts."""

from __future__ import annotations

import numpy as np
import plotly.graph_objects as go

from . import look
from .look import BUDGET, FORECAST, MEASURED, OUT_OF_DOMAIN


def predicted_peaks(values, budget: float | None) -> np.ndarray:
    """Where forecasts exceed the budget (bool mask); nothing is a peak without a budget."""
    values = np.asarray(values, dtype=float)
    if budget is None:
        return np.zeros(values.shape, dtype=bool)
    return values > budget


def _mark(fig: go.Figure, t, y, mask, marker: dict, name: str, ids=None) -> None:
    """Markers at the masked points of a series (peaks, out-of-domain forecasts), if any."""
    mask = np.asarray(mask, dtype=bool)
    if mask.any():
        fig.add_scatter(
            x=np.asarray(t)[mask],
            y=np.asarray(y)[mask],
            mode="markers",
            marker=marker,
            name=name,
            customdata=None if ids is None else np.asarray(ids)[mask],
        )


def kpi_timeseries(
    t,
    measured,
    forecast=None,
    *,
    kpi: str,
    unit: str = "",
    scale: float = 1.0,
    budget: float | None = None,
    in_domain=None,
    lookahead_t=None,
    lookahead=None,
    instance_ids=None,
) -> go.Figure:
    """A KPI of one run against its monitor's forecasts.

    t: (n,) s; measured, forecast: (n,) KPI values, each forecast made from the
    features before that solve. scale: display factor (1000 shows s as ms).
    budget: a budget line in the KPI's units; forecasts and lookahead points above
    it are flagged as predicted peaks. in_domain: (n,) bool, False marks a
    forecast outside the training domain. lookahead_t, lookahead: forecasts of
    the coming seconds (absolute times, s). instance_ids: (n,) ids carried as
    customdata so a click names the instance.
    """
    t = np.asarray(t, dtype=float)
    measured = np.asarray(measured, dtype=float) * scale
    ids = None if instance_ids is None else np.asarray(instance_ids)
    label = f"{kpi} ({unit})" if unit else kpi
    fig = look.base(label)
    fig.add_scatter(
        x=t,
        y=measured,
        mode="lines+markers",
        marker={"size": 4},
        line={"color": MEASURED, "width": 1.5},
        name="measured",
        customdata=ids,
        hovertemplate="t=%{x:.2f} s<br>measured %{y:.4g}<extra></extra>",
    )
    budget_shown = None if budget is None else budget * scale
    if forecast is not None:
        forecast = np.asarray(forecast, dtype=float)
        fig.add_scatter(
            x=t,
            y=forecast * scale,
            mode="lines",
            line={"color": FORECAST, "width": 1.5, "dash": "dash"},
            name="forecast (before the solve)",
            customdata=ids,
            hovertemplate="t=%{x:.2f} s<br>forecast %{y:.4g}<extra></extra>",
        )
        peak = {"symbol": "triangle-up", "size": 10, "color": BUDGET}
        _mark(
            fig, t, forecast * scale, predicted_peaks(forecast, budget), peak, "predicted peak", ids
        )
        if in_domain is not None:
            outside = ~np.asarray(in_domain, dtype=bool)
            cross = {"symbol": "x", "size": 8, "color": OUT_OF_DOMAIN}
            _mark(fig, t, forecast * scale, outside, cross, "outside training domain", ids)
    if lookahead is not None and lookahead_t is not None and len(lookahead):
        ahead_t = np.asarray(lookahead_t, dtype=float)
        ahead = np.asarray(lookahead, dtype=float)
        fig.add_scatter(
            x=ahead_t,
            y=ahead * scale,
            mode="lines+markers",
            marker={"size": 5},
            line={"color": FORECAST, "dash": "dot"},
            name="lookahead forecast",
        )
        peak = {"symbol": "triangle-up", "size": 12, "color": BUDGET}
        _mark(fig, ahead_t, ahead * scale, predicted_peaks(ahead, budget), peak, "peak ahead")
    if budget_shown is not None:
        look.rule(
            fig,
            y=budget_shown,
            line={"color": BUDGET, "dash": "dash", "width": 1},
            label=f"budget {budget_shown:.4g} {unit}",
        )
    fig.update_xaxes(title_text="t (s)")
    fig.update_yaxes(title_text=label)
    fig.update_layout(clickmode="event", hovermode="closest")
    return fig
