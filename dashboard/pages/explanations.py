"""Explanations: SHAP beeswarm and dependence plots per output, two models side by side.

Any two forests: for example the cost monitors of the same scenarios under two
tunings, to see how the tuning moved the controller's priorities. The values
are the global summaries the API stored at training (test instances).
"""

from __future__ import annotations

import dash
import numpy as np
from dash import Input, Output, State, callback, dcc, html
from dash.exceptions import PreventUpdate

from dashboard import figures
from dashboard.app import api
from dashboard.client import ApiError
from dashboard.components import failure, field, graph, message, model_label

dash.register_page(__name__, path="/explanations", name="Explanations", order=3)

SIDES = ("left", "right")
FORESTS = ("monitor_forest", "approx_forest")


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
                                            options=_outputs(by_id[defaults[k]])[0],
                                            value=_outputs(by_id[defaults[k]])[1],
                                            clearable=False,
                                        ),
                                    ),
                                    field(
                                        "dependence on",
                                        dcc.Dropdown(id=f"ex-{side}-feature", clearable=False),
                                    ),
                                ],
                                className="row card",
                            ),
                            html.Div(id=f"ex-{side}-note"),
                            dcc.Store(id=f"ex-{side}-drawn"),
                            html.Div([graph(f"ex-{side}-beeswarm")], className="card"),
                            html.Div([graph(f"ex-{side}-dependence")], className="card"),
                        ]
                    )
                    for k, side in enumerate(SIDES)
                ],
                className="cols",
            ),
        ]
    )


def _outputs(model: dict) -> tuple[list[str], str | None]:
    """A model's outputs and the one shown first (a KPI where there is one)."""
    outputs = model["params"].get("output_names", [])
    kpis = [o for o in outputs if not o.startswith("coef_")]
    return outputs, (kpis or outputs or [None])[0]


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
    )
    def show_output(output, model_id):
        """The beeswarm of an output and the dependence on its most important feature."""
        if output is None:
            empty = figures.message_figure("Choose an output.")
            return empty, empty, [], None, None, None
        try:
            summary = api().explain_global(model_id, output, beeswarm=True)[0]
        except ApiError as exc:
            empty = figures.message_figure(f"No explanation: {exc.message}")
            return empty, empty, [], None, failure(exc, "read the explanation"), None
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
        return fig, dependence, names, top["feature"], note, top["feature"]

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
