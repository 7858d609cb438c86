"""SHAP plots in Plotly: the waterfall of one forecast, the beeswarm and dependence of many."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import plotly.graph_objects as go

from . import look
from .look import BUDGET, LOW_HIGH, MEASURED


def shap_waterfall(
    feature_names: Sequence[str],
    shap_values,
    base_value: float,
    feature_values,
    *,
    output: str,
    max_display: int = 10,
) -> go.Figure:
    """How each feature moved one instance's prediction from the base value (SHAP waterfall).

    shap_values, feature_values: (F,). The largest |SHAP| are shown, the rest
    summed as one bar; the last bar is the prediction = base + sum of SHAP.
    """
    shap_values = np.asarray(shap_values, dtype=float)
    feature_values = np.asarray(feature_values, dtype=float)
    order = np.argsort(-np.abs(shap_values))
    shown, rest = order[:max_display], order[max_display:]
    labels = [f"{look.short(feature_names[i])} = {feature_values[i]:.3g}" for i in shown]
    deltas = list(shap_values[shown])
    if len(rest):
        labels.append(f"{len(rest)} other features")
        deltas.append(float(shap_values[rest].sum()))
    prediction = base_value + float(shap_values.sum())
    # Bars start at the base value, as in SHAP's own waterfall; they accumulate in the order
    # given, largest effect first, drawn top-down on a reversed axis.
    fig = look.base(f"{output}: why this forecast", height=max(300, 34 * (len(labels) + 2)))
    fig.add_trace(
        go.Waterfall(
            orientation="h",
            y=[*labels, "prediction"],
            x=[*deltas, prediction - base_value],
            measure=[*["relative"] * len(deltas), "total"],
            base=base_value,
            text=[*[f"{d:+.3g}" for d in deltas], f"{prediction:.4g}"],
            textposition="outside",
            increasing={"marker": {"color": BUDGET}},
            decreasing={"marker": {"color": "#2471a3"}},
            totals={"marker": {"color": MEASURED}},
            connector={"line": {"color": "#bbbbbb"}},
        )
    )
    fig.update_yaxes(autorange="reversed")
    # room either side of the bars for the values written beside them: without it a value
    # beside a bar at the plot's edge lands on the feature labels
    ends = base_value + np.cumsum([0.0, *deltas])
    low, high = float(min(ends.min(), prediction)), float(max(ends.max(), prediction))
    pad = 0.25 * (high - low or abs(high) or 1.0)
    fig.update_xaxes(range=[low - pad, high + pad])
    look.rule(
        fig,
        x=base_value,
        line={"color": "#999999", "dash": "dot", "width": 1},
        label=f"base value {base_value:.4g}",
    )
    fig.update_layout(showlegend=False, margin={"l": 170, "r": 40, "t": 50, "b": 40})
    fig.update_xaxes(title_text=output)
    return fig


def _jitter(values: np.ndarray, width: float = 0.35, bins: int = 40) -> np.ndarray:
    """Vertical offsets that spread points where they are dense (a beeswarm's swarm)."""
    if len(values) < 2 or np.ptp(values) == 0:
        return np.zeros(len(values))
    edges = np.linspace(values.min(), values.max(), bins + 1)
    cell = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, bins - 1)
    offsets = np.zeros(len(values))
    for c in np.unique(cell):
        idx = np.flatnonzero(cell == c)
        # alternate above and below the axis, growing outwards: 0, +1, -1, +2, -2, ...
        rank = np.arange(len(idx))
        side = np.where(rank % 2 == 0, 1.0, -1.0) * ((rank + 1) // 2)
        offsets[idx] = side / max(1, len(idx)) * width
    return offsets


def _evenly(n: int, most: int) -> np.ndarray | None:
    """Indices of at most `most` evenly spaced of n instances; None when all are kept."""
    return None if n <= most else np.linspace(0, n - 1, most).round().astype(int)


def shap_beeswarm(
    feature_names: Sequence[str],
    shap_values,
    feature_values,
    *,
    output: str,
    max_display: int = 10,
    max_points: int = 400,
) -> go.Figure:
    """SHAP summary of one output: a row per feature (most important on top), colored by value.

    shap_values, feature_values: (n, F). Colors run from low (blue) to high (red)
    feature value, scaled per feature (said under the title, a colorbar's draw spared);
    hovering a point shows its value. The ranking uses every instance; at most
    max_points points are drawn (evenly spaced instances, said in the title): each point
    is an SVG element the browser paints, and the page must load fast (in the page, two
    beeswarms of 600 points took ~100 ms longer than of 300).
    """
    shap_values = np.asarray(shap_values, dtype=float)
    feature_values = np.asarray(feature_values, dtype=float)
    importance = np.abs(shap_values).mean(axis=0)
    order = np.argsort(-importance)[:max_display]
    n = len(shap_values)
    shown = max(1, max_points // max(len(order), 1))
    title = f"{output}: SHAP summary"
    keep = _evenly(n, shown)
    if keep is not None:
        shap_values, feature_values = shap_values[keep], feature_values[keep]
        title += f" ({shown} of {n} instances drawn)"
    rows = order[::-1]  # the most important on top
    col = feature_values[:, rows]
    low, span = col.min(axis=0), np.ptp(col, axis=0)
    scaled = np.where(span > 0, (col - low) / np.where(span > 0, span, 1.0), 0.5)
    jitter = np.column_stack([_jitter(shap_values[:, j]) for j in rows]) if len(rows) else col
    # one trace, feature after feature; float32 halves what the page sends and is still
    # finer than the points' pixels
    points = {
        "type": "scatter",
        "x": shap_values[:, rows].T.ravel().astype(np.float32),
        "y": (np.arange(len(rows)) + jitter).T.ravel().astype(np.float32),
        "mode": "markers",
        "marker": {
            "size": 5,
            "color": scaled.T.ravel().astype(np.float32),
            "colorscale": LOW_HIGH,
            "cmin": 0,
            "cmax": 1,
        },
        "customdata": col.T.ravel().astype(np.float32),
        "hovertemplate": "value %{customdata:.3g}<br>SHAP %{x:.3g}<extra></extra>",
        "showlegend": False,
    }
    return look.base(
        title,
        height=max(300, 34 * len(order) + 110),
        data=[points],
        subtitle="colour: the feature's value, blue low, red high",
        shapes=[look.rule_shape(x=0, line={"color": "#999999", "width": 1})],
        xaxis={"title": {"text": f"SHAP value (effect on {output})"}, "type": "linear"},
        yaxis={
            "tickvals": list(range(len(order))),
            "ticktext": [look.short(feature_names[j]) for j in rows],
            "zeroline": False,
            "type": "linear",
        },
        margin={"l": 140, "r": 20, "t": 64, "b": 45},
    )


def shap_dependence(
    feature: str,
    feature_values,
    shap_values,
    *,
    output: str,
    color=None,
    color_name: str = "",
    max_points: int = 600,
) -> go.Figure:
    """SHAP value of one feature against its value (n,), optionally colored by another
    feature (its range said under the title: a colorbar took the browser ~10 ms to draw);
    at most max_points evenly spaced instances drawn (said in the title)."""
    x = np.asarray(feature_values, dtype=float)
    y = np.asarray(shap_values, dtype=float)
    title = f"{output}: dependence on {look.short(feature)}"
    keep = _evenly(len(x), max_points)
    if keep is not None:
        title += f" ({len(keep)} of {len(x)} instances drawn)"
    pick = slice(None) if keep is None else keep
    marker: dict = {"size": 5, "color": MEASURED}
    key = ""
    if color is not None:
        shade = np.asarray(color, dtype=np.float32)[pick]
        marker = {"size": 5, "color": shade, "colorscale": LOW_HIGH}
        if len(shade):
            low, high = float(np.nanmin(shade)), float(np.nanmax(shade))
            key = f"colour: {look.short(color_name)}, blue {low:.3g} to red {high:.3g}"
    points = {
        "type": "scatter",
        "x": x[pick].astype(np.float32),
        "y": y[pick].astype(np.float32),
        "mode": "markers",
        "marker": marker,
        "showlegend": False,
    }
    return look.base(
        title,
        data=[points],
        subtitle=key,
        shapes=[look.rule_shape(y=0, line={"color": "#999999", "width": 1})],
        xaxis={"title": {"text": look.short(feature)}, "type": "linear"},
        yaxis={"title": {"text": f"SHAP value for {output}"}, "type": "linear"},
        margin={"l": 60, "r": 20, "t": 64, "b": 45},
    )
