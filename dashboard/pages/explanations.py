"""Explanations: SHAP beeswarm and dependence plots per output, two models side by side.

Any two forests: for example the cost monitors of the same scenarios under two
tunings, to see how the tuning moved the controller's priorities. The values
are the global summaries the API stored at training (test instances).
"""

from __future__ import annotations

import dash
import numpy as np
from dash import Input, Output, callback, dcc, html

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
    options = [{"label": model_label(m), "value": m["id"]} for m in models]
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
                                        dcc.Dropdown(id=f"ex-{side}-output", clearable=False),
                                    ),
                                    field(
                                        "dependence on",
                                        dcc.Dropdown(id=f"ex-{side}-feature", clearable=False),
                                    ),
                                ],
                                className="row card",
                            ),
                            html.Div(id=f"ex-{side}-note"),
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


def _register(side: str) -> None:
    @callback(
        Output(f"ex-{side}-output", "options"),
        Output(f"ex-{side}-output", "value"),
        Input(f"ex-{side}-model", "value"),
    )
    def choose_model(model_id):
        try:
            outputs = api().model(model_id)["params"].get("output_names", [])
        except ApiError:
            return [], None
        kpis = [o for o in outputs if not o.startswith("coef_")]
        return outputs, (kpis or outputs or [None])[0]

    @callback(
        Output(f"ex-{side}-beeswarm", "figure"),
        Output(f"ex-{side}-feature", "options"),
        Output(f"ex-{side}-feature", "value"),
        Output(f"ex-{side}-note", "children"),
        Input(f"ex-{side}-output", "value"),
        Input(f"ex-{side}-model", "value"),
    )
    def show_beeswarm(output, model_id):
        if output is None:
            return figures.message_figure("Choose an output."), [], None, None
        try:
            summary = api().explain_global(model_id, output, beeswarm=True)[0]
        except ApiError as exc:
            return (
                figures.message_figure(f"No explanation: {exc.message}"),
                [],
                None,
                failure(exc, "read the explanation"),
            )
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
        return fig, names, top["feature"], note

    @callback(
        Output(f"ex-{side}-dependence", "figure"),
        Input(f"ex-{side}-feature", "value"),
        Input(f"ex-{side}-output", "value"),
        Input(f"ex-{side}-model", "value"),
    )
    def show_dependence(feature, output, model_id):
        if feature is None or output is None:
            return figures.message_figure("Choose a feature.")
        try:
            summary = api().explain_global(model_id, output, beeswarm=True)[0]
        except ApiError as exc:
            return figures.message_figure(f"No explanation: {exc.message}")
        names = summary["feature_names"]
        shap_values = np.array(summary["beeswarm"]["shap"])
        values = np.array(summary["beeswarm"]["feature"])
        j = names.index(feature)
        # color by the most important other feature: the likeliest interaction
        other = next((i["feature"] for i in summary["importance"] if i["feature"] != feature), None)
        color = values[:, names.index(other)] if other else None
        return figures.shap_dependence(
            feature,
            values[:, j],
            shap_values[:, j],
            output=output,
            color=color,
            color_name=other or "",
        )


for _side in SIDES:
    _register(_side)
