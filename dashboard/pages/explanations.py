"""Explanations: SHAP beeswarm and dependence plots per output, two models side by side.

Any two forests: for example the cost monitors of the same scenarios under two
tunings, to see how the tuning moved the controller's priorities. The values
are the global summaries the API stored at training (test instances).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import dash
import numpy as np
import plotly.graph_objects as go
from dash import Input, Output, State, callback, dcc, html
from dash.exceptions import PreventUpdate
from exampc.dashboard import figures
from exampc.dashboard.app import api
from exampc.dashboard.client import ApiError
from exampc.dashboard.components import failure, field, graph, message, model_label

dash.register_page(__name__, path="/explanations", name="Explanations", order=3, graphs=True)

SIDES = ("left", "right")
FORESTS = ("monitor_forest", "approx_forest")


class Outputs(NamedTuple):
    """A model's outputs, and the one shown first."""

    names: list[str]
    shown: str | None


class Side(NamedTuple):
    """What one side shows for an output, in the order of show_output's outputs."""

    beeswarm: go.Figure
    dependence: go.Figure
    features: list[str]  # the options of "dependence on"
    feature: str | None  # the one chosen
    note: Any  # a message, or None
    drawn: str | None  # the feature whose dependence is drawn (for show_dependence)


def layout(**_):
    try:
        models = [m for m in api().models() if m["kind"] in FORESTS]
        names = {d["id"]: d["name"] for d in api().datasets()}
    except ApiError as exc:
        return html.Div([html.H2("Explanations"), failure(exc, "read the models")])
    if not models:
        return html.Div(
            [
                html.H2("Explanations"),
                message("No forest trained yet: train a forest to explain it.", "info"),
            ]
        )
    monitors = [m["id"] for m in models if m["kind"] == "monitor_forest"] or [
        m["id"] for m in models
    ]
    defaults = (monitors[0], monitors[1] if len(monitors) > 1 else monitors[0])
    by_id = {m["id"]: m for m in models}
    options = [{"label": model_label(m, names), "value": m["id"]} for m in models]
    # each side drawn with the page, not by a callback after it arrives: a round trip less
    first = [_outputs(by_id[model_id]) for model_id in defaults]
    drawn = [_drawn(out.shown, model_id) for out, model_id in zip(first, defaults, strict=True)]
    return html.Div(
        [
            html.H2("Explanations"),
            html.Div(
                [
                    html.Div(
                        [
                            html.Div(
                                [
                                    field(
                                        f"{side} model",
                                        dcc.Dropdown(
                                            id=f"ex-{side}-model",
                                            options=options,
                                            value=defaults[k],
                                            clearable=False,
                                        ),
                                    ),
                                    field(
                                        "output",
                                        dcc.Dropdown(
                                            id=f"ex-{side}-output",
                                            options=first[k].names,
                                            value=first[k].shown,
                                            clearable=False,
                                        ),
                                    ),
                                    field(
                                        "dependence on",
                                        dcc.Dropdown(
                                            id=f"ex-{side}-feature",
                                            options=drawn[k].features,
                                            value=drawn[k].feature,
                                            clearable=False,
                                        ),
                                    ),
                                ],
                                className="row card",
                            ),
                            html.Div(drawn[k].note, id=f"ex-{side}-note"),
                            dcc.Store(id=f"ex-{side}-drawn", data=drawn[k].drawn),
                            html.Div(
                                [graph(f"ex-{side}-beeswarm", figure=drawn[k].beeswarm)],
                                className="card",
                            ),
                            html.Div(
                                [graph(f"ex-{side}-dependence", figure=drawn[k].dependence)],
                                className="card",
                            ),
                        ]
                    )
                    for k, side in enumerate(SIDES)
                ],
                className="cols",
            ),
        ]
    )


def _outputs(model: dict) -> Outputs:
    """A model's outputs and the one shown first (a KPI where there is one)."""
    outputs = model["params"].get("output_names", [])
    kpis = [o for o in outputs if not o.startswith("coef_")]
    return Outputs(outputs, (kpis or outputs or [None])[0])


def _dependence(summary: dict, feature: str, output: str):
    names = summary["feature_names"]
    shap_values = np.array(summary["beeswarm"]["shap"])
    values = np.array(summary["beeswarm"]["feature"])
    j = names.index(feature)
    # color by the most important other feature: the likeliest interaction
    other = next((i["feature"] for i in summary["importance"] if i["feature"] != feature), None)
    color = values[:, names.index(other)] if other else None
    return figures.shap_dependence(
        feature, values[:, j], shap_values[:, j], output=output, color=color, color_name=other or ""
    )


def _drawn(output, model_id) -> Side:
    """One side for an output: its beeswarm and the dependence on its most important feature."""
    if output is None:
        empty = figures.message_figure("Choose an output.")
        return Side(empty, empty, [], None, None, None)
    try:
        summary = api().explain_global(model_id, output, beeswarm=True)[0]
    except ApiError as exc:
        empty = figures.message_figure(f"No explanation: {exc.message}")
        return Side(empty, empty, [], None, failure(exc, "read the explanation"), None)
    names = summary["feature_names"]
    swarm = summary["beeswarm"]
    fig = figures.shap_beeswarm(names, swarm["shap"], swarm["feature"], output=output)
    top = summary["importance"][0]
    note = message(
        f"{output}: most of it is explained by {top['feature']} "
        f"({100 * top['share']:.0f} % of the mean |SHAP|), "
        f"over {summary['instances']} test instances.",
        "info",
    )
    dependence = _dependence(summary, top["feature"], output)
    return Side(fig, dependence, names, top["feature"], note, top["feature"])


def _register(side: str) -> None:
    @callback(
        Output(f"ex-{side}-output", "options"),
        Output(f"ex-{side}-output", "value"),
        Input(f"ex-{side}-model", "value"),
        prevent_initial_call=True,  # the layout fills the first model's outputs
    )
    def choose_model(model_id):
        try:
            return _outputs(api().model(model_id))
        except ApiError:
            return [], None

    @callback(
        Output(f"ex-{side}-beeswarm", "figure"),
        Output(f"ex-{side}-dependence", "figure"),
        Output(f"ex-{side}-feature", "options"),
        Output(f"ex-{side}-feature", "value"),
        Output(f"ex-{side}-note", "children"),
        Output(f"ex-{side}-drawn", "data"),
        Input(f"ex-{side}-output", "value"),
        State(f"ex-{side}-model", "value"),
        prevent_initial_call=True,  # the layout draws the first output
    )
    def show_output(output, model_id):
        return _drawn(output, model_id)

    @callback(
        Output(f"ex-{side}-dependence", "figure", allow_duplicate=True),
        Output(f"ex-{side}-drawn", "data", allow_duplicate=True),
        Input(f"ex-{side}-feature", "value"),
        State(f"ex-{side}-output", "value"),
        State(f"ex-{side}-model", "value"),
        State(f"ex-{side}-drawn", "data"),
        prevent_initial_call=True,
    )
    def show_dependence(feature, output, model_id, drawn):
        if feature == drawn:
            raise PreventUpdate  # show_output has just drawn this one
        if feature is None or output is None:
            return figures.message_figure("Choose a feature."), None
        try:
            summary = api().explain_global(model_id, output, beeswarm=True)[0]
        except ApiError as exc:
            return figures.message_figure(f"No explanation: {exc.message}"), None
        return _dependence(summary, feature, output), feature


for _side in SIDES:
    _register(_side)
