"""Pure figure functions: plain data in, a `plotly.graph_objects.Figure` out.

No I/O and no Dash here, so every figure is unit-tested without a browser.
Times are in s, solve times in s (shown in ms where said), positions in m.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import plotly.colors as pc
import plotly.graph_objects as go
import plotly.io as pio

MEASURED = "#1f4e79"
FORECAST = "#e07b00"
BUDGET = "#c0392b"
OUT_OF_DOMAIN = "#7f7f7f"
PLAN_COLORS = ("#1f4e79", "#e07b00", "#2e8b57", "#8e44ad")
# a feature's value, low (blue) to high (red); as stops, since plotly.js knows no "RdBu_r"
# (plotly's validation resolved the name, and the figures skip it: see _figure)
LOW_HIGH = pc.get_colorscale("RdBu_r")
# The look of every figure, as plotly's default: a template set on each figure is validated
# and deep-copied there (about 15 ms a figure); the default is applied once, when serialized.
# plotly_white less two browser costs: automargin measures every tick label and lays the
# figure out again (half of a beeswarm's draw: 104 -> 55 ms), and tick labels that "hide
# past div" are measured once more (a third of the rest). Each figure sets its margins.
_LOOK = go.layout.Template(pio.templates["plotly_white"])
for _axis in (_LOOK.layout.xaxis, _LOOK.layout.yaxis):
    _axis.update(automargin=False, ticklabeloverflow="allow")
pio.templates["exampc"] = _LOOK
pio.templates.default = "exampc"


def _figure(data: list | None = None, layout: dict | None = None) -> go.Figure:
    """A figure whose properties plotly does not validate as they are set: validation took
    ~10 ms a figure, on every page load and every tick (a page draws two to four). The
    figure tests build every figure validated (test_dashboard_figures.validated)."""
    return go.Figure(data=data, layout=layout, _validate=False)


def _base(
    title: str, height: int = 360, data: list | None = None, subtitle: str = "", **layout
) -> go.Figure:
    """A figure of the dashboard's look; layout: more of it, or in place of the defaults."""
    defaults = {
        "title": {
            "text": title,
            "x": 0.01,
            **({"subtitle": {"text": subtitle}} if subtitle else {}),
        },
        "height": height,
        "margin": {"l": 60, "r": 20, "t": 50, "b": 45},
        "legend": {"orientation": "h", "y": -0.18},
    }
    return _figure(data, {**defaults, **layout})


def _line(*, x=None, y=None, line: dict) -> dict:
    """A vertical (x) or horizontal (y) line across the plot, as a layout shape."""
    if x is not None:
        span = {"x0": x, "x1": x, "xref": "x", "y0": 0, "y1": 1, "yref": "paper"}
    else:
        span = {"x0": 0, "x1": 1, "xref": "paper", "y0": y, "y1": y, "yref": "y"}
    return {"type": "line", "line": line, **span}


def _rule(fig: go.Figure, *, x=None, y=None, line: dict, label: str | None = None) -> None:
    """A vertical (x) or horizontal (y) line across the plot, with an optional label:
    add_vline / add_hline draw the same for ~3 ms each, a shape costs a third of it."""
    if x is not None:
        at = {"x": x, "xref": "x", "y": 1, "yref": "paper", "xanchor": "left"}
    else:
        at = {"x": 0, "xref": "paper", "y": y, "yref": "y", "xanchor": "left"}
    fig.add_shape(_line(x=x, y=y, line=line))
    if label:
        fig.add_annotation(text=label, showarrow=False, yanchor="bottom", **at)


def _colorbar(title: str, **extra) -> dict:
    """A colorbar whose tick labels are not measured against the figure's edge (see _LOOK)."""
    return {"title": {"text": title}, "len": 0.6, "ticklabeloverflow": "allow", **extra}


def message_figure(text: str, title: str = "") -> go.Figure:
    """A figure that says why there is nothing to draw (instead of a blank graph)."""
    fig = _base(title, height=260)
    fig.add_annotation(
        text=text, x=0.5, y=0.5, xref="paper", yref="paper", showarrow=False, font={"size": 15}
    )
    fig.update_xaxes(visible=False)
    fig.update_yaxes(visible=False)
    return fig


# -- live monitor ------------------------------------------------------------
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
    fig = _base(label)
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
        _rule(
            fig,
            y=budget_shown,
            line={"color": BUDGET, "dash": "dash", "width": 1},
            label=f"budget {budget_shown:.4g} {unit}",
        )
    fig.update_xaxes(title_text="t (s)")
    fig.update_yaxes(title_text=label)
    fig.update_layout(clickmode="event", hovermode="closest")
    return fig


# -- approximate NMPC --------------------------------------------------------
def _hull_band(region_t: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[list, list]:
    """Closed rectangles, one per hull region, separated by None (for fill='toself')."""
    xs: list = []
    ys: list = []
    for (t0, t1), a, b in zip(region_t.reshape(-1, 2), lo.ravel(), hi.ravel(), strict=True):
        xs += [t0, t1, t1, t0, t0, None]
        ys += [a, a, b, b, a, None]
    return xs, ys


def _panel_grid(
    titles: Sequence[str],
    columns: int,
    v_gap: float,
    h_gap: float = 0.08,
    x_title: str | None = "t (s)",
    x_type: str = "linear",
):
    """Layout of a grid of panels (axes and titles) and each panel's (xaxis, yaxis) names;
    x_title under the bottom panels, x_type of every x axis (the y axes are linear).

    What make_subplots does, without its cost of ~25 ms a figure: the figures are
    built for every page load and every slider step.
    """
    rows = -(-len(titles) // columns)
    width = (1.0 - h_gap * (columns - 1)) / columns
    height = (1.0 - v_gap * (rows - 1)) / rows
    layout: dict = {"annotations": []}
    refs = []
    for i, title in enumerate(titles):
        r, c = divmod(i, columns)
        x0 = c * (width + h_gap)
        y1 = 1.0 - r * (height + v_gap)
        n = "" if i == 0 else str(i + 1)
        # the axis types said, not guessed by the browser from the data of every trace
        layout[f"xaxis{n}"] = {"domain": [x0, x0 + width], "anchor": f"y{n}", "type": x_type}
        layout[f"yaxis{n}"] = {"domain": [y1 - height, y1], "anchor": f"x{n}", "type": "linear"}
        if x_title and (r == rows - 1 or i + columns >= len(titles)):
            layout[f"xaxis{n}"]["title"] = {"text": x_title}
        layout["annotations"].append(
            {
                "text": title,
                "x": x0 + width / 2,
                "y": y1,
                "xref": "paper",
                "yref": "paper",
                "xanchor": "center",
                "yanchor": "bottom",
                "showarrow": False,
                "font": {"size": 14},
            }
        )
        refs.append((f"x{n}", f"y{n}"))
    return layout, refs, rows


def ol_trajectories(
    t,
    variables: Sequence[str],
    plans: Mapping[str, np.ndarray],
    *,
    region_t=None,
    envelopes: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    columns: int = 2,
) -> go.Figure:
    """Decoded open-loop plans of several sources (NMPC, approximations), a panel per variable.

    t: (L,) horizon times (s). plans: source -> (V, L) decoded trajectories.
    region_t: (S, K, 2) start and end (s) of each hull region. envelopes:
    source -> (lower, upper), each (V, S, K), shaded per region. bounds:
    variable -> (lower, upper), drawn where finite.
    """
    t = np.asarray(t, dtype=float)
    rows = -(-len(variables) // columns)
    layout, refs, rows = _panel_grid(list(variables), columns, v_gap=0.35 / rows)
    envelopes = envelopes or {}
    bounds = bounds or {}
    traces: list[dict] = []
    for k, (source, values) in enumerate(plans.items()):
        color = PLAN_COLORS[k % len(PLAN_COLORS)]
        values = np.asarray(values, dtype=float)
        env = envelopes.get(source)
        for v in range(len(variables)):
            axes = {"xaxis": refs[v][0], "yaxis": refs[v][1]}
            if env is not None and region_t is not None:
                xs, ys = _hull_band(np.asarray(region_t), env[0][v], env[1][v])
                traces.append(
                    {
                        "type": "scatter",
                        "x": xs,
                        "y": ys,
                        "fill": "toself",
                        "mode": "lines",
                        "line": {"width": 0},
                        "fillcolor": color,
                        "opacity": 0.18,
                        "name": f"{source} hull",
                        "legendgroup": f"{source} hull",
                        "showlegend": v == 0,
                        "hoverinfo": "skip",
                        **axes,
                    }
                )
            traces.append(
                {
                    "type": "scatter",
                    "x": t,
                    "y": values[v],
                    "mode": "lines",
                    "line": {"color": color, "width": 2, "dash": "solid" if k == 0 else "dash"},
                    "name": source,
                    "legendgroup": source,
                    "showlegend": v == 0,
                    **axes,
                }
            )
    first_bound = True
    for v, name in enumerate(variables):
        edges = [float(e) for e in bounds.get(name, ()) if e is not None and np.isfinite(e)]
        if edges:  # a panel's bounds as one trace, lines apart (a trace each costs its draw)
            traces.append(
                {
                    "type": "scatter",
                    "x": [x for _ in edges for x in (t[0], t[-1], None)][:-1],
                    "y": [y for e in edges for y in (e, e, None)][:-1],
                    "mode": "lines",
                    "line": {"color": BUDGET, "dash": "dot", "width": 1},
                    "name": "bound",
                    "legendgroup": "bound",
                    "showlegend": first_bound,
                    "xaxis": refs[v][0],
                    "yaxis": refs[v][1],
                }
            )
            first_bound = False
    layout.update(
        height=max(320, 250 * rows),
        margin={"l": 50, "r": 20, "t": 60, "b": 40},
        legend={"orientation": "h", "y": 0.995, "yanchor": "top", "yref": "container"},
    )
    return _figure(traces, layout)


def approximation_comparison(metrics: Mapping[str, Mapping[str, float]]) -> go.Figure:
    """MSE vs RESAFE (or any approximations): violating instances, coefficient error, skill.

    metrics: model label -> {"violating": count, "instances": count, "coef_mse": float,
    "skill": float or None}. Skill is 1 - MSE / MSE of the training mean: a model at or
    below 0 is no better than that constant and its bar says so in red.
    """
    names = list(metrics)
    layout, refs, _ = _panel_grid(
        ("instances leaving a bound (continuous time)", "coefficient MSE",
         "skill (1 exact, 0 the mean)"),
        columns=3,
        v_gap=0.0,
        x_title=None,
        x_type="category",
    )  # fmt: skip
    violating = [float(metrics[n].get("violating", np.nan)) for n in names]
    total = [metrics[n].get("instances") for n in names]
    mse = [float(metrics[n].get("coef_mse", np.nan)) for n in names]
    skill = [_number(metrics[n].get("skill")) for n in names]
    texts = (
        [
            f"{int(v)} of {int(n)}" if n and np.isfinite(v) else f"{v:g}"
            for v, n in zip(violating, total, strict=True)
        ],
        [f"{m:.3g}" for m in mse],
        [skill_text(k) for k in skill],
    )
    colors = [PLAN_COLORS[(i + 1) % len(PLAN_COLORS)] for i in range(len(names))]
    skill_colors = [NO_SKILL_COLOR if not k > 0 else c for k, c in zip(skill, colors, strict=True)]
    bars = [
        {
            "type": "bar",
            "x": names,
            "y": values,
            "text": text,
            # outside the bars, so that a count of 0 still reads "0 of n"
            "textposition": "outside",
            "cliponaxis": False,
            "marker": {"color": marker},
            "showlegend": False,
            "xaxis": x,
            "yaxis": y,
        }
        for values, text, marker, (x, y) in zip(
            (violating, mse, skill), texts, (colors, colors, skill_colors), refs, strict=True
        )
    ]
    layout["yaxis"]["range"] = [0, max(1.0, 1.15 * np.nanmax([0.0, *violating]))]
    layout["yaxis2"]["rangemode"] = "tozero"
    layout["yaxis3"]["range"] = [min(0.0, np.nanmin([0.0, *skill]) * 1.15), 1.15]
    layout.update(height=330, margin={"l": 50, "r": 20, "t": 50, "b": 40})
    return _figure(bars, layout)


NO_SKILL_COLOR = "#d62728"  # a model no better than predicting the mean


def _number(value) -> float:
    return np.nan if value is None else float(value)


def skill_text(skill: float | None) -> str:
    """A skill figure as the dashboard writes it: the value, and a mark at or below 0."""
    if skill is None or not np.isfinite(skill):
        return "skill n/a"
    return f"{skill:.3g}" + (" (no better than the mean)" if skill <= 0 else "")


# -- SHAP --------------------------------------------------------------------
def _short(name: str) -> str:
    return name.removeprefix("input_")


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
    labels = [f"{_short(feature_names[i])} = {feature_values[i]:.3g}" for i in shown]
    deltas = list(shap_values[shown])
    if len(rest):
        labels.append(f"{len(rest)} other features")
        deltas.append(float(shap_values[rest].sum()))
    prediction = base_value + float(shap_values.sum())
    # Bars start at the base value, as in SHAP's own waterfall; they accumulate in the order
    # given, largest effect first, drawn top-down on a reversed axis.
    fig = _base(f"{output}: why this forecast", height=max(300, 34 * (len(labels) + 2)))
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
    _rule(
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
    return _base(
        title,
        height=max(300, 34 * len(order) + 110),
        data=[points],
        subtitle="colour: the feature's value, blue low, red high",
        shapes=[_line(x=0, line={"color": "#999999", "width": 1})],
        xaxis={"title": {"text": f"SHAP value (effect on {output})"}, "type": "linear"},
        yaxis={
            "tickvals": list(range(len(order))),
            "ticktext": [_short(feature_names[j]) for j in rows],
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
    title = f"{output}: dependence on {_short(feature)}"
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
            key = f"colour: {_short(color_name)}, blue {low:.3g} to red {high:.3g}"
    points = {
        "type": "scatter",
        "x": x[pick].astype(np.float32),
        "y": y[pick].astype(np.float32),
        "mode": "markers",
        "marker": marker,
        "showlegend": False,
    }
    return _base(
        title,
        data=[points],
        subtitle=key,
        shapes=[_line(y=0, line={"color": "#999999", "width": 1})],
        xaxis={"title": {"text": _short(feature)}, "type": "linear"},
        yaxis={"title": {"text": f"SHAP value for {output}"}, "type": "linear"},
        margin={"l": 60, "r": 20, "t": 64, "b": 45},
    )


# -- formulas ----------------------------------------------------------------
def pareto_front(complexity, loss, *, kpi: str, chosen: int | None = None) -> go.Figure:
    """Loss against complexity of a KPI's formulas; chosen: index of the formula in use."""
    complexity = np.asarray(complexity, dtype=float)
    loss = np.asarray(loss, dtype=float)
    order = np.argsort(complexity)
    fig = _base(f"{kpi}: Pareto front of formulas")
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
    fig = _base(f"{kpi} within budget {budget:.4g}", height=420)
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
        _rule(fig, y=budget, line={"color": BUDGET, "dash": "dash"})
        fig.update_xaxes(title_text=_short(names[0]))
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
        colorbar=_colorbar(kpi, len=1.0),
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
    fig.update_xaxes(title_text=_short(names[0]))
    fig.update_yaxes(title_text=_short(names[1]))
    return fig


# -- vehicle -----------------------------------------------------------------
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
    fig = _base(title, height=420)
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
