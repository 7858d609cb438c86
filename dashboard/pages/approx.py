"""Approximate NMPC: for one instance, the NMPC's own OL plan against the approximations'.

The NMPC's plan is the instance's stored coefficients, decoded here with the
core's spline and hull functions; each approximation's plan, hulls and
certificate come from the API's predictions. Below, the approximations' test
metrics side by side (MSE vs RESAFE: violating instances and error).
"""

from __future__ import annotations

import dash
import numpy as np
from dash import Input, Output, State, callback, dcc, html
from exampc.dashboard import figures
from exampc.dashboard.app import api
from exampc.dashboard.client import ApiError
from exampc.dashboard.components import (
    dataset_options,
    failure,
    field,
    graph,
    message,
    model_label,
    warm_started,
)

from exampc.hull import envelope, region_times
from exampc.learning.plan import to_relative
from exampc.spline import SplineLayout, decode

dash.register_page(__name__, path="/approx", name="Approximate NMPC", order=2, graphs=True)

POINTS = 101  # decoded samples over the horizon
PREFERRED = ("approx_forest", "approx_net_resafe")
SHOWN = 4  # variables drawn first: a panel each, and each costs the browser its draw


def layout(dataset=None, **_):
    try:
        datasets = api().datasets()
        models = [m for m in api().models() if m["kind"].startswith("approx_")]
    except ApiError as exc:
        return html.Div([html.H2("Approximate NMPC"), failure(exc, "read datasets and models")])
    with_plans = [d for d in datasets if d["has_coefs"]]
    chosen = int(dataset) if dataset else _default_dataset(models, with_plans)
    # the run and step chosen here, not by a callback after the page arrives: a round trip less
    try:
        run_options, run_id, last, marks, step = _run_choice(chosen, None)
        variable_options, variables = _variable_choice(chosen)
    except ApiError:
        run_options, run_id, last, marks, step = [], None, 0, {}, 0
        variable_options, variables = [], []
    approximations = _default_approximations(models, chosen)
    plans, status = _plans_view(step, approximations, variables, run_id, chosen)
    comparison, comparison_note = _compare_view(chosen, models)
    return html.Div(
        [
            html.H2("Approximate NMPC"),
            html.Div(
                [
                    field(
                        "dataset",
                        dcc.Dropdown(
                            id="ap-dataset",
                            options=dataset_options(with_plans),
                            value=chosen,
                            clearable=False,
                        ),
                    ),
                    field(
                        "run",
                        dcc.Dropdown(
                            id="ap-run", options=run_options, value=run_id, clearable=False
                        ),
                    ),
                    field(
                        "approximations",
                        dcc.Dropdown(
                            id="ap-models",
                            options=[{"label": model_label(m), "value": m["id"]} for m in models],
                            value=approximations,
                            multi=True,
                        ),
                    ),
                    field(
                        "variables",
                        dcc.Dropdown(
                            id="ap-variables",
                            options=variable_options,
                            value=variables,
                            multi=True,
                        ),
                    ),
                ],
                className="row card",
            ),
            html.Div(
                [
                    field(
                        "instance (step of the run)",
                        dcc.Slider(id="ap-step", min=0, max=last, step=1, value=step, marks=marks),
                    )
                ],
                className="card",
            ),
            html.Div(status, id="ap-status"),
            html.Div([graph("ap-plans", figure=plans)], className="card"),
            html.Div(
                [
                    html.H3("MSE vs RESAFE on the test runs"),
                    html.Div(comparison_note, id="ap-compare-note"),
                    graph("ap-compare", figure=comparison),
                ],
                className="card",
            ),
        ]
    )


def _default_dataset(models: list[dict], with_plans: list[dict]):
    """The newest dataset with both nets (MSE vs RESAFE compared), else the newest
    approximation's, else the first with OL plans (models come newest first)."""
    nets = {}
    for m in models:
        nets.setdefault(m["dataset_id"], set()).add(m["kind"])
    both = [d for d, kinds in nets.items() if {"approx_net_mse", "approx_net_resafe"} <= kinds]
    trained = [m["dataset_id"] for m in models]
    return next(iter(both + trained), with_plans[0]["id"] if with_plans else None)


def _default_approximations(models: list[dict], dataset_id) -> list[int]:
    """The dataset's newest forest and RESAFE net: the accurate one and the one that keeps
    the bounds (models of another dataset may not take its features)."""
    own = [m for m in models if m["dataset_id"] == dataset_id]
    picks = [next((m["id"] for m in own if m["kind"] == k), None) for k in PREFERRED]
    return [p for p in picks if p is not None] or [m["id"] for m in own][:2]


def _variable_choice(dataset_id) -> tuple[list[str], list[str]]:
    """The dataset's plan variables and those drawn first: the bounded ones (where the
    approximations' bounds are kept or not), at most SHOWN, else the first SHOWN."""
    if dataset_id is None:
        return [], []
    dataset = api().dataset(dataset_id)
    variables = dataset["variables"]
    bounded = [v for v in variables if any(b is not None for b in dataset["bounds"].get(v, ()))]
    return variables, (bounded or variables)[:SHOWN]


@callback(
    Output("ap-variables", "options"),
    Output("ap-variables", "value"),
    Output("ap-models", "value"),
    Input("ap-dataset", "value"),
    prevent_initial_call=True,  # the layout makes the first choice
)
def choose_variables(dataset_id):
    """A dataset's variables (the first shown) and its own approximations."""
    try:
        options, shown = _variable_choice(dataset_id)
        models = [m for m in api().models() if m["kind"].startswith("approx_")]
    except ApiError:
        return [], [], []  # show_plans says what failed
    return options, shown, _default_approximations(models, dataset_id)


@callback(
    Output("ap-run", "options"),
    Output("ap-run", "value"),
    Output("ap-step", "max"),
    Output("ap-step", "marks"),
    Output("ap-step", "value"),
    Input("ap-dataset", "value"),
    Input("ap-run", "value"),
    prevent_initial_call=True,  # the layout makes the first choice
)
def choose_run(dataset_id, run_id):
    try:
        return _run_choice(dataset_id, run_id)
    except ApiError:
        return [], None, 0, {}, 0  # show_plans says what failed


def _run_choice(dataset_id, run_id):
    """The dataset's runs (the first chosen when the dataset changes) and the run's steps:
    run options, run id, last step, slider marks, the step shown first (the middle one)."""
    if dataset_id is None:
        return [], None, 0, {}, 0
    runs = api().runs(dataset_id)
    options = [
        {"label": f"run {r['label']} ({r['n_instances']} steps)", "value": r["id"]} for r in runs
    ]
    chosen = next((r for r in runs if r["id"] == run_id), runs[0] if runs else None)
    if chosen is None:
        return options, None, 0, {}, 0
    last = max(chosen["n_instances"] - 1, 0)
    marks = {int(k): str(int(k)) for k in np.linspace(0, last, min(6, last + 1))}
    return options, chosen["id"], last, marks, last // 2


@callback(
    Output("ap-plans", "figure"),
    Output("ap-status", "children"),
    Input("ap-step", "value"),
    Input("ap-models", "value"),
    Input("ap-variables", "value"),
    State("ap-run", "value"),
    State("ap-dataset", "value"),
    prevent_initial_call=True,  # the layout draws the first instance
)
def show_plans(step, model_ids, shown, run_id, dataset_id):
    return _plans_view(step, model_ids, shown, run_id, dataset_id)


def _plans_view(step, model_ids, shown, run_id, dataset_id):
    """The instance's plans (NMPC and approximations) of the variables shown, and the
    status above them."""
    if run_id is None:
        return figures.message_figure("Choose a dataset with OL plans and a run."), None
    if not shown:
        return figures.message_figure("Choose the variables to draw."), None
    client = api()
    try:
        dataset = client.dataset(dataset_id)
        instance = client.instance_at(dataset_id, run_id, step or 0, previous_plan=True)
    except ApiError as exc:
        return figures.message_figure(f"No plan: {exc.message}"), failure(exc, "read the instance")
    if instance is None or not instance.get("coefs"):
        return figures.message_figure("This instance has no stored OL plan."), None
    layout = SplineLayout.from_dict(dataset["layout"])
    variables = dataset["variables"]
    t = np.linspace(0.0, layout.horizon, POINTS)
    # the NMPC's plan in the frame the approximations predict in (progress from its start)
    own = to_relative(layout, np.array([[instance["coefs"][v] for v in variables]]), variables)
    own = own[0][0]  # (V, S, M + 1)
    plans = {"NMPC": decode(layout, own, t)}
    envelopes = {"NMPC": envelope(layout, own)}
    notes = []
    for model_id in model_ids or []:
        try:
            features = _features_of(client.model(model_id), instance)
            answer = client.predict(model_id, [features], times=t.tolist())
        except ApiError as exc:
            notes.append(failure(exc, f"predict with model {model_id}"))
            continue
        pred = answer["predictions"][0]
        label = f"{answer['kind'].removeprefix('approx_')} #{model_id}"
        plans[label] = np.array([pred["trajectories"][v] for v in variables])
        envelopes[label] = (
            np.array([pred["envelope"][v]["lower"] for v in variables]),
            np.array([pred["envelope"][v]["upper"] for v in variables]),
        )
        if pred["not_certified"]:
            notes.append(
                message(
                    f"{label}: bounds not proven in continuous time for "
                    f"{', '.join(pred['not_certified'])}.",
                    "info",
                )
            )
        if not pred["in_domain"]:
            notes.append(
                message(f"{label}: this instance is outside the model's training domain.", "info")
            )
        if pred.get("warm_start") == "training_mean":
            notes.append(
                message(
                    f"{label}: warm-started from the previous plan, which a run's first step "
                    "does not have; it started from its training mean.",
                    "info",
                )
            )
    bounds = {
        v: tuple(np.inf if b is None else b for b in lohi) for v, lohi in dataset["bounds"].items()
    }
    rows = [variables.index(v) for v in variables if v in shown]  # in the dataset's order
    fig = figures.ol_trajectories(
        t,
        [variables[k] for k in rows],
        {source: plan[rows] for source, plan in plans.items()},
        region_t=region_times(layout),
        envelopes={source: (lo[rows], hi[rows]) for source, (lo, hi) in envelopes.items()},
        bounds=bounds,
    )
    head = message(
        f"Instance #{instance['id']} at t = {instance['t']:.2f} s, horizon {layout.horizon:g} s."
        + "".join(f" {note}" for note in sampling_notes(dataset.get("meta") or {})),
        "info",
    )
    return fig, html.Div([head, *notes])


def _features_of(model: dict, instance: dict) -> dict[str, float]:
    """What a model takes of an instance: its features, and for a warm-started approximate
    NMPC the previous step's plan (none at a run's first step: the model's training mean)."""
    if not warm_started(model):
        return instance["features"]
    return {**instance["features"], **(instance.get("previous_plan") or {})}


def sampling_notes(meta: dict) -> list[str]:
    """How the log gave its plans, where it gave samples (ol_*): the variables held over
    each interval, drawn as their spline fit, and each variable's worst fit error."""
    sampling, errors = meta.get("ol_sampling") or {}, meta.get("fit_rms_max") or {}
    held = [v for v, how in sampling.items() if how.get("held")]
    notes = []
    if held:
        notes.append(
            f"{', '.join(held)}: held over each interval in the log (a zero-order hold), "
            "drawn as the spline nearest its steps."
        )
    if errors:
        worst = ", ".join(f"{v} {e:.3g}" for v, e in errors.items())
        notes.append(f"Fit of the logged samples, RMS of the worst row: {worst}.")
    return notes


@callback(
    Output("ap-compare", "figure"),
    Output("ap-compare-note", "children"),
    Input("ap-dataset", "value"),
    prevent_initial_call=True,  # the layout draws the first comparison
)
def compare(dataset_id):
    try:
        models = [m for m in api().models(dataset_id=dataset_id) if m["kind"].startswith("approx_")]
    except ApiError as exc:
        return figures.message_figure(f"No metrics: {exc.message}"), failure(exc, "read the models")
    return _compare_view(dataset_id, models)


def _compare_view(dataset_id, approximations: list[dict]):
    """MSE vs RESAFE (and any approximation) on the test runs of a dataset, and a note;
    approximations: the approximate NMPC models (of any dataset), newest first."""
    models = [m for m in approximations if m["dataset_id"] == dataset_id]
    metrics = {
        f"{m['kind'].removeprefix('approx_')} #{m['id']}": m["metrics"]["test"]
        for m in reversed(models)
        if "violating" in m["metrics"].get("test", {})
    }
    if not metrics:
        return figures.message_figure("No approximate NMPC trained on this dataset yet."), None
    kinds = {m["kind"] for m in models}
    note = (
        None
        if {"approx_net_mse", "approx_net_resafe"} <= kinds
        else message("Train both net-mse and net-resafe on this dataset to compare them.", "info")
    )
    return figures.approximation_comparison(metrics), note
