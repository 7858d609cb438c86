"""Upload: drop an operational log; see it accepted (and open the new dataset) or why not.

The file goes to the API's upload endpoint as it is; the API validates the
whole file before storing anything and names the row and column at fault.
"""

from __future__ import annotations

import dash
from dash import Input, Output, State, callback, dcc, html
from exampc.dashboard.app import api
from exampc.dashboard.client import ApiError
from exampc.dashboard.components import field, message, uploaded_bytes

dash.register_page(__name__, path="/upload", name="Upload", order=5)


def layout(**_):
    return html.Div(
        [
            html.H2("Upload an operational log"),
            html.Div(
                [
                    html.P(
                        "CSV, Parquet or JSON lines: one row per control step with run, t (s), "
                        "input_* features, kpi_cost and kpi_solve_time (s), and the OL plan as "
                        "coef_<var>_<section>_<order> or sampled ol_<var>_<k> columns."
                    ),
                    dcc.Upload(
                        id="up-file",
                        children=html.Div(
                            ["Drag and drop a log file here, or ", html.A("choose one")]
                        ),
                        className="upload-zone",
                        multiple=False,
                    ),
                    html.Div(
                        [
                            field("dataset name (optional)", dcc.Input(id="up-name", type="text")),
                            field(
                                "OL sample step (s, sampled plans)",
                                dcc.Input(id="up-ol-step", type="number", min=0),
                            ),
                            field("horizon (s)", dcc.Input(id="up-horizon", type="number", min=0)),
                        ],
                        className="row",
                    ),
                ],
                className="card",
            ),
            dcc.Loading(html.Div(id="up-result"), type="dot"),
        ]
    )


@callback(
    Output("up-result", "children"),
    Input("up-file", "contents"),
    State("up-file", "filename"),
    State("up-name", "value"),
    State("up-ol-step", "value"),
    State("up-horizon", "value"),
    prevent_initial_call=True,
)
def upload(contents, filename, name, ol_step, horizon):
    if not contents:
        return message("The file is empty.")
    try:
        data = uploaded_bytes(contents)
    except ValueError:
        return message(f"{filename} could not be read by the browser.")
    fields = {
        k: str(v)
        for k, v in (("name", name), ("ol_step", ol_step), ("horizon", horizon))
        if v not in (None, "")
    }
    try:
        dataset = api().upload(filename, data, fields)
    except ApiError as exc:
        return html.Div(
            [
                message(f"{filename} was refused: {exc.message}"),
                html.P("Nothing was stored; fix the file and drop it again."),
            ],
            id="up-refused",
        )
    return html.Div(
        [
            message(
                f"{filename} is valid: stored as dataset #{dataset['id']} '{dataset['name']}' with "
                f"{dataset['n_runs']} runs and {dataset['n_instances']} instances, "
                f"{len(dataset['feature_names'])} features, "
                f"KPIs {', '.join(dataset['kpi_names'])}.",
                "ok",
            ),
            *_plan_notes(dataset),
            dcc.Link(
                f"Open dataset #{dataset['id']} in the live monitor",
                href=f"/live?dataset={dataset['id']}",
            ),
        ],
        id="up-accepted",
    )


def _plan_notes(dataset: dict) -> list:
    """What became of the OL plan: the layout (chosen, and why, where none was given) and the
    worst RMS error of each variable's fit (a held control: against its step function)."""
    if not dataset["has_coefs"]:
        return []
    layout, meta = dataset["layout"], dataset.get("meta") or {}
    notes = [
        f"OL plans of {', '.join(dataset['variables'])} over {layout['horizon']:g} s as "
        f"{layout['sections']} sections of order {layout['order']}"
        + (f" (chosen: {meta['layout_choice']})." if meta.get("layout_choice") else ".")
    ]
    sampling, errors = meta.get("ol_sampling") or {}, meta.get("fit_rms_max") or {}
    if errors:
        held = {var for var, how in sampling.items() if how.get("held")}
        fits = ", ".join(
            f"{var} {err:.3g}{' (held: against its step function)' if var in held else ''}"
            for var, err in errors.items()
        )
        notes.append(f"Fit error, RMS of the worst row: {fits}.")
    return [html.P(note, className="up-plan") for note in notes]
