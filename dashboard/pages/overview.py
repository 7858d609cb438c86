"""Overview: datasets, models and metrics, jobs with live progress; start a campaign or training."""

from __future__ import annotations

import dash
from dash import Input, Output, State, callback, dcc, html
from exampc.dashboard import figures
from exampc.dashboard.app import api
from exampc.dashboard.campaign import (
    FILE,
    SEEDED,
    TRACKS,
    FormError,
    campaign_request,
    live_request,
    track_text,
)
from exampc.dashboard.client import ApiError
from exampc.dashboard.components import dataset_options, failure, field, message, uploaded_bytes

dash.register_page(__name__, path="/", name="Overview", order=0)

REFRESH_MS = 2000


def layout(**_):
    # the tables filled with the page, not by the first refresh after it arrives
    health, jobs, datasets, models, dataset_choice = _tables()
    return html.Div(
        [
            html.H2("Overview"),
            dcc.Interval(id="ov-tick", interval=REFRESH_MS),
            html.Div(health, id="ov-health"),
            html.Div([html.H3("Jobs"), html.Div(jobs, id="ov-jobs")], className="card"),
            html.Div([html.H3("Datasets"), html.Div(datasets, id="ov-datasets")], className="card"),
            html.Div([html.H3("Models"), html.Div(models, id="ov-models")], className="card"),
            html.Div(
                [
                    html.Div([html.H3("Start a simulation campaign"), _campaign_form()]),
                    html.Div([html.H3("Start a training"), _training_form(dataset_choice)]),
                ],
                className="card cols",
            ),
        ]
    )


def _campaign_form():
    return html.Div(
        [
            html.Div(
                [
                    field(
                        "scenario",
                        dcc.Dropdown(
                            id="ov-sim-scenario",
                            options=[
                                {"label": "valet parking (AVP)", "value": "avp"},
                                {"label": "racing", "value": "racing"},
                            ],
                            value="avp",
                            clearable=False,
                        ),
                    ),
                    field("scenarios", dcc.Input(id="ov-sim-count", type="number", value=4, min=1)),
                    field(
                        "duration (s)",
                        dcc.Input(id="ov-sim-duration", type="number", value=20, min=1),
                    ),
                    field("seed", dcc.Input(id="ov-sim-seed", type="number", value=0, min=0)),
                    field(
                        "tuning",
                        dcc.Input(
                            id="ov-sim-tuning",
                            type="text",
                            value="baseline",
                            placeholder="the scenario's default",
                        ),
                    ),
                ],
                className="row",
            ),
            html.Div(_track_fields(), id="ov-sim-racing", className="racing", hidden=True),
            html.Div(
                [
                    html.Button("Start campaign", id="ov-sim-start", n_clicks=0),
                    html.Button(
                        "Start live run (1 scenario, real time)", id="ov-live-start", n_clicks=0
                    ),
                ],
                className="row",
            ),
            html.Div(id="ov-sim-result"),
        ]
    )


def _track_fields():
    """Where a racing campaign runs: shown when the scenario is racing."""
    return [
        html.Div(
            [
                field(
                    "track",
                    dcc.Dropdown(
                        id="ov-sim-track",
                        options=[{"label": v, "value": k} for k, v in TRACKS.items()],
                        value="builtin",
                        clearable=False,
                    ),
                ),
                field(
                    "track seed",
                    dcc.Input(id="ov-sim-track-seed", type="number", value=0, min=0, disabled=True),
                ),
            ],
            className="row",
        ),
        html.Div(
            [
                dcc.Upload(
                    id="ov-sim-track-file",
                    children=html.Div(["Drop a track CSV here, or ", html.A("choose one")]),
                    className="upload-zone",
                    multiple=False,
                ),
                field(
                    "or paste its rows (x_m, y_m, w_tr_right_m, w_tr_left_m in m)",
                    dcc.Textarea(
                        id="ov-sim-track-csv",
                        rows=4,
                        className="track-csv",
                        placeholder="# x_m,y_m,w_tr_right_m,w_tr_left_m\n0.0,0.0,5.0,5.0\n…",
                    ),
                ),
                html.Div(id="ov-sim-track-note"),
            ],
            id="ov-sim-track-source",
            hidden=True,
        ),
    ]


@callback(
    Output("ov-sim-racing", "hidden"),
    Output("ov-sim-tuning", "value"),
    Input("ov-sim-scenario", "value"),
    prevent_initial_call=True,  # the layout is set for avp
)
def choose_scenario(scenario):
    # racing has one tuning, its default; avp's first is the baseline
    return scenario != "racing", "baseline" if scenario == "avp" else ""


@callback(
    Output("ov-sim-track-source", "hidden"),
    Output("ov-sim-track-seed", "disabled"),
    Input("ov-sim-track", "value"),
    prevent_initial_call=True,  # the layout is set for the built-in track
)
def choose_track(track):
    return track != FILE, track != SEEDED


@callback(
    Output("ov-sim-track-csv", "value"),
    Output("ov-sim-track-note", "children"),
    Input("ov-sim-track-file", "contents"),
    State("ov-sim-track-file", "filename"),
    prevent_initial_call=True,
)
def read_track_file(contents, filename):
    try:
        text = track_text(uploaded_bytes(contents), filename)
    except (ValueError, FormError) as exc:
        return "", message(f"{filename}: {exc}")
    rows = sum(1 for line in text.splitlines() if line.strip())
    return text, message(f"{filename}: {rows} lines read; the API checks it on start.", "info")


def _training_form(dataset_choice: list[dict]):
    return html.Div(
        [
            html.Div(
                [
                    field("dataset", dcc.Dropdown(id="ov-train-dataset", options=dataset_choice)),
                    field(
                        "target",
                        dcc.Dropdown(
                            id="ov-train-target",
                            options=[
                                {
                                    "label": "OL trajectory (approximate NMPC)",
                                    "value": "trajectory",
                                },
                                {"label": "KPIs (monitor)", "value": "kpi"},
                            ],
                            value="kpi",
                            clearable=False,
                        ),
                    ),
                    field(
                        "algorithm",
                        dcc.Dropdown(
                            id="ov-train-algo",
                            options=["forest", "net-mse", "net-resafe", "symbolic"],
                            value="forest",
                            clearable=False,
                        ),
                    ),
                ],
                className="row",
            ),
            html.Button("Start training", id="ov-train-start", n_clicks=0),
            html.Div(id="ov-train-result"),
        ]
    )


def _table(header: list[str], rows: list[list]) -> html.Table:
    return html.Table(
        [
            html.Thead(html.Tr([html.Th(h) for h in header])),
            html.Tbody([html.Tr([html.Td(c) for c in r]) for r in rows]),
        ],
        className="grid",
    )


def metric_summary(metrics: dict, limit: int = 4) -> str:
    """A model's key metrics in a line: scalars as they are, per-output ones as name=value;
    skill has its own column (`skill_cell`)."""
    parts = []
    for key, value in metrics.items():
        if "skill" in key:
            continue
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            parts.append(f"{key} {value:.3g}")
        elif (
            isinstance(value, dict)
            and value
            and all(isinstance(v, (int, float)) for v in value.values())
        ):
            inner = ", ".join(f"{k} {v:.3g}" for k, v in list(value.items())[:3])
            parts.append(f"{key}: {inner}")
        if len(parts) == limit:
            break
    return "; ".join(parts) or "no metrics"


def skill_cell(metrics: dict):
    """A model's skill on its test runs (1 - MSE / MSE of the training mean), marked when it
    is no better than the mean; KPI models without an overall figure show their outputs'."""
    overall = metrics.get("skill")
    if overall is None and metrics.get("skill_by_output"):
        per = metrics["skill_by_output"]
        text = ", ".join(
            f"{k.removeprefix('kpi_')} {figures.skill_text(v)}" for k, v in per.items()
        )
        weakest = min((v for v in per.values() if v is not None), default=None)
    else:
        text, weakest = figures.skill_text(overall), overall
    poor = weakest is not None and weakest <= 0
    return html.Span(text, className="no-skill" if poor else None, title=SKILL_TITLE)


SKILL_TITLE = "1 - MSE / MSE of predicting the training runs' mean, on the test runs"


def _job_row(job: dict) -> list:
    total, done = job.get("total"), job.get("done", 0)
    bar = html.Progress(value=str(done), max=str(total)) if total else html.Progress()
    status = job["status"] + (f": {job['error']}" if job.get("error") else "")
    return [f"#{job['id']}", job["kind"], bar, f"{done} / {total or '?'}", status]


@callback(
    Output("ov-health", "children"),
    Output("ov-jobs", "children"),
    Output("ov-datasets", "children"),
    Output("ov-models", "children"),
    Output("ov-train-dataset", "options"),
    Input("ov-tick", "n_intervals"),
    prevent_initial_call=True,  # the layout shows the first
)
def refresh(_):
    return _tables()


def _tables():
    """The API's health, and the jobs, datasets and models tables; the datasets to train on."""
    client = api()
    try:
        client.health()
        datasets = client.datasets()
        jobs = client.jobs()
        models = [m for m in client.models() if m["kind"] != "domain"]
    except ApiError as exc:
        shown = failure(exc, "reach the API")
        return shown, shown, shown, shown, []
    health = message(f"API up at {client.base_url}", "ok")
    job_view = (
        _table(["job", "kind", "progress", "parts", "status"], [_job_row(j) for j in jobs])
        if jobs
        else message("No jobs yet: start a campaign or a training below.", "info")
    )
    dataset_view = (
        _table(
            ["dataset", "source", "runs", "instances", ""],
            [
                [
                    f"{d['name']} (#{d['id']})",
                    d["source"],
                    d["n_runs"],
                    d["n_instances"],
                    dcc.Link("monitor", href=f"/live?dataset={d['id']}"),
                ]
                for d in datasets
            ],
        )
        if datasets
        else message("No datasets yet: upload a log or run a campaign.", "info")
    )
    model_view = (
        _table(
            ["model", "kind", "dataset", "skill", "key metrics"],
            [
                [
                    f"{m['name']} (#{m['id']})",
                    m["kind"],
                    m.get("dataset_id"),
                    skill_cell(m["metrics"].get("test", m["metrics"])),
                    metric_summary(m["metrics"].get("test", m["metrics"])),
                ]
                for m in models
            ],
        )
        if models
        else message("No models yet: start a training below.", "info")
    )
    return health, job_view, dataset_view, model_view, dataset_options(datasets)


@callback(
    Output("ov-sim-result", "children"),
    Input("ov-sim-start", "n_clicks"),
    State("ov-sim-scenario", "value"),
    State("ov-sim-count", "value"),
    State("ov-sim-duration", "value"),
    State("ov-sim-seed", "value"),
    State("ov-sim-tuning", "value"),
    State("ov-sim-track", "value"),
    State("ov-sim-track-seed", "value"),
    State("ov-sim-track-csv", "value"),
    prevent_initial_call=True,
)
def start_campaign(_, scenario, count, duration, seed, tuning, track, track_seed, track_csv):
    try:
        request = campaign_request(
            scenario, count, duration, seed, tuning, track, track_seed, track_csv
        )
        job = api().start_simulation(request)
    except FormError as exc:
        return message(str(exc), "info")
    except ApiError as exc:
        return failure(exc, "start the campaign")
    return message(f"Campaign started as job #{job['id']}; its progress is in Jobs above.", "ok")


@callback(
    Output("ov-sim-result", "children", allow_duplicate=True),
    Input("ov-live-start", "n_clicks"),
    State("ov-sim-scenario", "value"),
    State("ov-sim-duration", "value"),
    State("ov-sim-seed", "value"),
    State("ov-sim-tuning", "value"),
    prevent_initial_call=True,
)
def start_live(_, scenario, duration, seed, tuning):
    """One scenario simulated in real time as a live job; the link follows it on the live page."""
    try:
        job = api().start_simulation(live_request(scenario, duration, seed, tuning))
    except FormError as exc:
        return message(str(exc), "info")
    except ApiError as exc:
        return failure(exc, "start the live run")
    return html.Div(
        [
            message(f"Live run started as job #{job['id']}.", "ok"),
            dcc.Link("Watch it on the live page", id="ov-live-link", href=f"/live?job={job['id']}"),
        ]
    )


@callback(
    Output("ov-train-result", "children"),
    Input("ov-train-start", "n_clicks"),
    State("ov-train-dataset", "value"),
    State("ov-train-target", "value"),
    State("ov-train-algo", "value"),
    prevent_initial_call=True,
)
def start_training(_, dataset_id, target, algo):
    if dataset_id is None:
        return message("Choose a dataset to train on.", "info")
    try:
        job = api().start_training({"dataset_id": dataset_id, "target": target, "algo": algo})
    except ApiError as exc:
        return failure(exc, "start the training")
    return message(f"Training started as job #{job['id']}; its progress is in Jobs above.", "ok")
