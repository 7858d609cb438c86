"""Formulas: the Pareto front of a KPI's formulas, the chosen one in LaTeX, its operating region.

The region is where the formula keeps the KPI within a budget the user sets
with a slider, over one or two features; the other features are held at their
median over the model's dataset.
"""

from __future__ import annotations

import re

import dash
import numpy as np
from dash import Input, Output, State, callback, dcc, html
from exampc.dashboard import figures
from exampc.dashboard.app import api
from exampc.dashboard.client import ApiError
from exampc.dashboard.components import failure, field, graph, message, model_label

dash.register_page(__name__, path="/formulas", name="Formulas", order=4, graphs=True)

REGION_POINTS = 61


def layout(**_):
    try:
        models = api().models(kind="monitor_symbolic")
    except ApiError as exc:
        return html.Div([html.H2("Formulas"), failure(exc, "read the models")])
    if not models:
        return html.Div(
            [
                html.H2("Formulas"),
                message("No formulas yet: train 'symbolic' on a dataset's KPIs.", "info"),
            ]
        )
    # the first model and its region drawn with the page: no callback chain before the draw
    (pareto, latex, context, names, shown, low, high, mid, step, marks) = _model_view(
        models[0]["id"]
    )
    region, region_note = _region(shown, mid, context)
    return html.Div(
        [
            html.H2("Formulas"),
            html.Div(
                [
                    field(
                        "formula model",
                        dcc.Dropdown(
                            id="fo-model",
                            options=[{"label": model_label(m), "value": m["id"]} for m in models],
                            value=models[0]["id"],
                            clearable=False,
                        ),
                    )
                ],
                className="row card",
            ),
            dcc.Store(id="fo-context", data=context),
            html.Div(
                [
                    html.Div([graph("fo-pareto", figure=pareto)], className="card"),
                    html.Div(
                        [
                            html.H3("Chosen formula"),
                            html.Div(latex, id="fo-latex", className="formula"),
                        ],
                        className="card",
                    ),
                ],
                className="cols",
            ),
            html.Div(
                [
                    html.H3("Operating region"),
                    html.Div(
                        [
                            field(
                                "features (one or two)",
                                dcc.Dropdown(
                                    id="fo-features", options=names, value=shown, multi=True
                                ),
                            ),
                            html.Div(
                                field(
                                    "budget (in the KPI's units: s for solve time)",
                                    dcc.Slider(
                                        id="fo-budget",
                                        min=low,
                                        max=high,
                                        value=mid,
                                        step=step,
                                        marks=marks,
                                        tooltip={"always_visible": False},
                                    ),
                                ),
                                style={"flex": "1"},
                            ),
                        ],
                        className="row",
                    ),
                    html.Div(region_note, id="fo-region-note"),
                    graph("fo-region", figure=region),
                ],
                className="card",
            ),
        ]
    )


def budget_slider(kpi: str, percentiles: list[float], control_period: float | None):
    """The budget slider's (low, first value, high) in the KPI's units: a solve time starts
    at the log's control period (s; the range widened to hold it), any other KPI at its
    median; the range is the KPI's 1st to 99th percentile."""
    low, mid, high = percentiles
    if kpi == "solve_time" and control_period:
        return min(low, control_period), control_period, max(high, control_period)
    return low, mid, high


def _spread(model: dict) -> dict:
    """Feature ranges and medians, and KPI percentiles, over the model's dataset."""
    kpi = model["params"]["output_names"][0].removeprefix("kpi_")
    stats = api().statistics(model["dataset_id"])
    names = model["params"]["feature_names"]
    features = stats["features"]
    spread = stats["kpis"][kpi]
    period = (api().dataset(model["dataset_id"]).get("meta") or {}).get("control_period")
    return {
        "kpi": kpi,
        "control_period": period,
        "names": names,
        "low": {n: features[n]["min"] for n in names},
        "high": {n: features[n]["max"] for n in names},
        "median": {n: features[n]["median"] for n in names},
        "kpi_percentiles": [spread["p1"], spread["median"], spread["p99"]],
    }


@callback(
    Output("fo-pareto", "figure"),
    Output("fo-latex", "children"),
    Output("fo-context", "data"),
    Output("fo-features", "options"),
    Output("fo-features", "value"),
    Output("fo-budget", "min"),
    Output("fo-budget", "max"),
    Output("fo-budget", "value"),
    Output("fo-budget", "step"),
    Output("fo-budget", "marks"),
    Input("fo-model", "value"),
    prevent_initial_call=True,  # the layout shows the first model
)
def choose_model(model_id):
    return _model_view(model_id)


def _model_view(model_id):
    """Pareto front, chosen formula, context for the region, feature options and the two
    shown, and the budget slider (min, max, value, step, marks) of a formula model."""
    try:
        model = api().model(model_id)
        front = api().formulas(model_id=model_id)
        spread = _spread(model)
    except ApiError as exc:
        shown = figures.message_figure(f"No formulas: {exc.message}")
        return shown, failure(exc, "read the formulas"), None, [], [], 0, 1, 0.5, None, None
    if not front:
        shown = figures.message_figure("This model has no formulas stored.")
        return shown, None, None, [], [], 0, 1, 0.5, None, None
    chosen = next((k for k, f in enumerate(front) if f["chosen"]), len(front) - 1)
    formula = front[chosen]
    pareto = figures.pareto_front(
        [f["complexity"] or 0 for f in front],
        [np.nan if f["loss"] is None else f["loss"] for f in front],
        kpi=spread["kpi"],
        chosen=chosen,
    )
    rmse = f"; test RMSE {formula['test_rmse']:.3g}" if formula.get("test_rmse") is not None else ""
    name = spread["kpi"].replace("_", r"\_")
    latex = dcc.Markdown(
        f"$$\\mathrm{{{name}}} = {formula['latex']}$$\n\n"
        f"complexity {formula['complexity']}, training loss {formula['loss']:.3g}{rmse}",
        mathjax=True,
    )
    used = [n for n in spread["names"] if re.search(rf"\b{re.escape(n)}\b", formula["expression"])]
    low, mid, high = budget_slider(
        spread["kpi"], spread["kpi_percentiles"], spread["control_period"]
    )
    context = {**spread, "formula_id": formula["id"]}
    return (
        pareto,
        latex,
        context,
        spread["names"],
        (used or spread["names"])[:2],
        low,
        high,
        mid,
        (high - low) / 100 or None,
        {float(v): f"{v:.3g}" for v in np.linspace(low, high, 5)},
    )


@callback(
    Output("fo-region", "figure"),
    Output("fo-region-note", "children"),
    Input("fo-features", "value"),
    Input("fo-budget", "value"),
    State("fo-context", "data"),
    prevent_initial_call=True,  # the layout draws the first region
)
def show_region(features, budget, context):
    return _region(features, budget, context)


def _region(features, budget, context):
    """The operating region figure and its note."""
    if not context:
        return figures.message_figure("Choose a formula model."), None
    if not features or len(features) > 2:
        return figures.message_figure("Choose one or two features."), None
    ranges = {}
    for f in features:
        lo, hi = context["low"][f], context["high"][f]
        ranges[f] = [lo, hi] if hi > lo else [lo - 1.0, hi + 1.0]
    held = {f: v for f, v in context["median"].items() if f not in ranges}
    request = {"budget": budget, "ranges": ranges, "held": held, "points": REGION_POINTS}
    try:
        region = api().operating_region(context["formula_id"], request)
    except ApiError as exc:
        return figures.message_figure(f"No region: {exc.message}"), failure(
            exc, "compute the operating region"
        )
    kpi_values = np.array(
        [np.nan if v is None else v for v in np.ravel(region["kpi_values"])], dtype=float
    )
    kpi_values = kpi_values.reshape(np.shape(region["within"]))
    fig = figures.operating_region(
        region["axes"], kpi_values, region["within"], kpi=region["kpi"], budget=region["budget"]
    )
    note = message(
        f"{100 * region['fraction_within']:.0f} % of this grid keeps {region['kpi']} "
        f"within {budget:.4g}; "
        "other features held at their dataset median.",
        "info",
    )
    return fig, note
