"""Live monitor: a run's cost and solve time against the monitor's forecasts, as they arrive.

Every second the page asks the API for the run's instances after the last t
seen (a live run) or up to the replay clock (a stored run replayed), forecasts
each new instance from its features (what was known before that solve), and
forecasts the coming seconds along the approximate NMPC's plan. Clicking an
instance opens its explanation.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import dash
import numpy as np
from dash import Input, Output, State, callback, ctx, dcc, html, no_update
from exampc.dashboard import figures
from exampc.dashboard.app import api
from exampc.dashboard.client import TICK_MS, ApiError
from exampc.dashboard.components import (
    dataset_options,
    failure,
    field,
    graph,
    message,
    model_label,
    warm_started,
)
from exampc.dashboard.scene import lap_summary, scenario_of, scene_at

from exampc.learning.monitor import PREVIOUS_PREFIX

dash.register_page(__name__, path="/live", name="Live monitor", order=1, graphs=True)

AHEAD_POINTS = 5  # times ahead the lookahead forecasts, evenly spread over the plan's horizon
MODES = {
    "live": "follow as it arrives",
    "replay-1": "replay x1",
    "replay-5": "replay x5",
    "all": "whole run",
}


class Kpi(NamedTuple):
    """A KPI the page draws: its name in the log, its title, its unit shown and the factor
    from the log's unit to it (1000: s shown as ms)."""

    name: str
    title: str
    unit: str
    scale: float


class Ahead(NamedTuple):
    """A KPI's lookahead forecasts: absolute times (s) and the values there."""

    t: list[float]
    values: list | None


KPIS = (Kpi("cost", "cost", "", 1.0), Kpi("solve_time", "solve time", "ms", 1000.0))
POSE = ("plant_x", "plant_y", "plant_psi")


def _kpi(name: str) -> str:
    return name.removeprefix("kpi_")


def layout(dataset=None, job=None, **_):
    if job and not dataset:  # a live job started from the overview: its dataset, once it has one
        try:
            dataset = (api().job(int(job)).get("result") or {}).get("dataset_id")
        except (ApiError, ValueError) as exc:
            return html.Div([html.H2("Live monitor"), failure(exc, f"read job {job}")])
        if dataset is None:
            return _waiting(int(job))
    try:
        datasets = api().datasets()
        models = api().models()
    except ApiError as exc:
        return html.Div([html.H2("Live monitor"), failure(exc, "read the datasets and models")])
    chosen = int(dataset) if dataset else (datasets[0]["id"] if datasets else None)
    names = {d["id"]: d["name"] for d in datasets}
    monitors = [m for m in models if m["kind"].startswith("monitor_forest")]
    # the forest first: the most accurate plans for the lookahead; not a warm-started one,
    # which needs each step's previous plan, and the lookahead's steps ahead have none
    approximations = sorted(
        (m for m in models if m["kind"].startswith("approx_") and not warm_started(m)),
        key=lambda m: m["kind"] != "approx_forest",
    )
    monitor_options = [{"label": model_label(m, names), "value": m["id"]} for m in monitors]
    approx_options = [{"label": model_label(m, names), "value": m["id"]} for m in approximations]
    # the first choices made here, not by a callback after the page arrives: one round trip less
    try:
        runs, run_id, budget, monitor_id, approx_id, mode = _choices(
            chosen, monitor_options, approx_options, datasets, models
        )
    except ApiError:
        runs, run_id, budget, monitor_id, approx_id, mode = [], None, None, None, None, "replay-1"
    # and the first second drawn with the page: the tick's round trip after it arrives was
    # a second request and a second draw before anything showed
    state, cost, solve_time, status, done = _advance(
        None, "lm-tick", run_id, monitor_id, approx_id, mode, budget, chosen
    )
    controls = html.Div(
        [
            field(
                "dataset",
                dcc.Dropdown(
                    id="lm-dataset",
                    options=dataset_options(datasets),
                    value=chosen,
                    clearable=False,
                ),
            ),
            field("run", dcc.Dropdown(id="lm-run", options=runs, value=run_id, clearable=False)),
            field(
                "KPI monitor",
                dcc.Dropdown(id="lm-monitor", options=monitor_options, value=monitor_id),
            ),
            field(
                "approximate NMPC (lookahead)",
                dcc.Dropdown(id="lm-approx", options=approx_options, value=approx_id),
            ),
            field(
                "mode",
                dcc.Dropdown(
                    id="lm-mode",
                    options=[{"label": v, "value": k} for k, v in MODES.items()],
                    value=mode,
                    clearable=False,
                ),
            ),
            field(
                "solve-time budget (ms)",
                dcc.Input(id="lm-budget", type="number", value=budget, min=0, debounce=True),
            ),
        ],
        className="row card",
    )
    notes = (
        []
        if monitors
        else [message("No KPI monitor trained yet: only the measured KPIs are shown.", "info")]
    )
    return html.Div(
        [
            html.H2("Live monitor"),
            controls,
            *notes,
            dcc.Interval(id="lm-tick", interval=TICK_MS, disabled=done),
            dcc.Store(id="lm-state", data=state),
            html.Div(status, id="lm-status"),
            html.Div(
                [
                    graph("lm-cost", loading=False, figure=cost),
                    graph("lm-solve-time", loading=False, figure=solve_time),
                ],
                className="card",
            ),
            html.Div(
                [
                    html.H3("Explanation of the instance"),
                    html.Div(
                        message(
                            "Click an instance in a graph above to see why it was forecast so.",
                            "info",
                        ),
                        id="lm-explanation",
                    ),
                ],
                className="card",
            ),
        ]
    )


def _waiting(job_id: int):
    """The page of a live job whose first instances are not stored yet; it reloads itself on
    the job's dataset as soon as there is one."""
    return html.Div(
        [
            html.H2("Live monitor"),
            message(f"Live job #{job_id}: waiting for its first instances…", "info"),
            html.Div(id="lm-wait-status"),
            dcc.Interval(id="lm-wait", interval=TICK_MS),
            dcc.Store(id="lm-job", data=job_id),
            dcc.Location(id="lm-go", refresh=True),
        ]
    )


@callback(
    Output("lm-go", "href"),
    Output("lm-wait-status", "children"),
    Input("lm-wait", "n_intervals"),
    State("lm-job", "data"),
    prevent_initial_call=True,
)
def wait_for_job(_, job_id):
    try:
        job = api().job(job_id)
    except ApiError as exc:
        return no_update, failure(exc, f"read job {job_id}")
    dataset_id = (job.get("result") or {}).get("dataset_id")
    if dataset_id is not None:
        return f"/live?dataset={dataset_id}", no_update
    if job["status"] in ("failed", "cancelled"):
        return no_update, message(f"Job #{job_id} {job['status']}: {job.get('error')}")
    return no_update, message(f"Job #{job_id} is {job['status']}.", "info")


@callback(
    Output("lm-run", "options"),
    Output("lm-run", "value"),
    Output("lm-budget", "value"),
    Output("lm-monitor", "value"),
    Output("lm-approx", "value"),
    Output("lm-mode", "value"),
    Input("lm-dataset", "value"),
    State("lm-monitor", "options"),
    State("lm-approx", "options"),
    prevent_initial_call=True,  # the layout makes the first choices
)
def choose_dataset(dataset_id, monitors, approximations):
    if dataset_id is None:
        return [], None, None, no_update, no_update, no_update
    try:
        return _choices(dataset_id, monitors, approximations, api().datasets(), api().models())
    except ApiError:
        return [], None, None, no_update, no_update, no_update  # the tick's status says why


def _choices(dataset_id, monitors, approximations, datasets, models):
    """For a dataset: its runs (options), the run to show (a live one first), the solve-time
    budget (its control period), the monitor and approximation to use, the mode."""
    if dataset_id is None:
        return [], None, None, None, None, "replay-1"
    runs = api().runs(dataset_id)
    dataset = api().dataset(dataset_id)
    own = _kin_models(dataset, datasets, models)
    options = [
        {
            "label": f"run {r['label']} (#{r['id']}{', live' if r['live'] else ''}, "
            f"{r['n_instances']} steps)",
            "value": r["id"],
        }
        for r in runs
    ]
    live = [r["id"] for r in runs if r["live"]]
    period = dataset.get("meta", {}).get("control_period")
    budget = round(1000 * float(period), 3) if period else None
    run_id = live[0] if live else (runs[0]["id"] if runs else None)
    mode = "live" if live else "replay-1"
    return options, run_id, budget, _prefer(monitors, own), _prefer(approximations, own), mode


def _kin_models(dataset: dict, datasets: list[dict], models: list[dict]) -> dict[int, int]:
    """Model id -> 0 if trained on this dataset, 1 if on one of the same tuning (a live run's)."""
    tuning = (dataset.get("meta") or {}).get("tuning")
    kin = {
        d["id"]
        for d in datasets
        if d["id"] != dataset["id"] and tuning and (d.get("meta") or {}).get("tuning") == tuning
    }
    rank = {}
    for m in models:
        if m["dataset_id"] == dataset["id"]:
            rank[m["id"]] = 0
        elif m["dataset_id"] in kin:
            rank[m["id"]] = 1
    return rank


def _prefer(options: list[dict], rank: dict[int, int]):
    """The best-ranked model offered, in the order offered (unranked ones last)."""
    values = [o["value"] for o in options]
    return min(values, key=lambda v: (rank.get(v, 2), values.index(v)), default=None)


def _empty_state(dataset_id, run_id) -> dict:
    state = {
        "dataset": dataset_id,
        "run": run_id,
        "clock": 0.0,
        "t0": None,
        "last_t": None,
        "done": False,
        "id": [],
        "t": [],
        "in_domain": [],
        "features": None,
        "pose": {k: [] for k in POSE},
        "alerts": [],  # raised on the run by the API (a streamed run's appends)
    }
    for kpi in KPIS:
        state[kpi.name] = []
        state["f_" + kpi.name] = []
    return state


def _fetch(state: dict, mode: str, run: dict, monitor_id=None) -> tuple[list[dict], Any]:
    """New instances: after the last t seen, up to the replay clock when replaying; each with
    the monitor's forecast (read beside them). A monitor that cannot forecast them leaves
    the instances without, and a message why."""
    client = api()
    before = None
    if mode.startswith("replay-"):
        if state["t0"] is None:
            first = client.instances(state["dataset"], state["run"], limit=1)
            state["t0"] = first[0]["t"] if first else 0.0
        state["clock"] += float(mode.split("-")[1]) * TICK_MS / 1000.0
        before = state["t0"] + state["clock"]
    where = {"t_after": state["last_t"], "t_before": before}
    note = None
    try:
        new = client.instances(state["dataset"], state["run"], **where, monitor_id=monitor_id)
    except ApiError as exc:
        if not monitor_id or exc.status not in (404, 422):
            raise
        note = failure(exc, f"forecast with monitor {monitor_id}")  # the measurements still
        new = client.instances(state["dataset"], state["run"], **where)
    if new:
        state["last_t"] = new[-1]["t"]
    complete = not run["live"] and (run["t_end"] is None or (state["last_t"] or 0) >= run["t_end"])
    state["done"] = complete and (mode == "all" or not new)
    return new, note


def _append(state: dict, new: list[dict]) -> None:
    """Add new instances with their forecasts (those read beside them)."""
    for inst in new:
        state["id"].append(inst["id"])
        state["t"].append(inst["t"])
        extra = inst.get("extra") or {}
        for key in POSE:
            state["pose"][key].append(extra.get(key))
        forecast = inst.get("forecast")
        fc = {_kpi(n): v for n, v in forecast["kpis"].items()} if forecast else {}
        for kpi in KPIS:
            state[kpi.name].append(inst["kpis"].get(kpi.name))
            state["f_" + kpi.name].append(fc.get(kpi.name))
        state["in_domain"].append(forecast["in_domain"] if forecast else True)
    if new:
        state["features"] = new[-1]["features"]
        state["kpis_now"] = new[-1]["kpis"]  # the step before the next solve's


def lookahead_times(horizon: float, points: int = AHEAD_POINTS) -> list[float]:
    """Times ahead (s) to forecast: `points` evenly spaced in (0, horizon], the approximate
    NMPC's horizon, the only span its plans cover."""
    return [horizon * (k + 1) / points for k in range(points)]


def _ahead_s(state: dict, approx_id) -> list[float]:
    """The lookahead's times for the approximation chosen, from its dataset's layout (kept)."""
    if state.get("ahead_for") != approx_id:
        dataset_id = api().model(approx_id)["dataset_id"]
        state["ahead_s"] = lookahead_times(api().dataset(dataset_id)["layout"]["horizon"])
        state["ahead_for"] = approx_id
    return state["ahead_s"]


def _previous_kpis(state: dict, monitor_id) -> dict[str, float]:
    """The last instance's measured KPIs as the prev_kpi_* features a monitor of the previous
    step's KPIs takes (its feature names read once per monitor); {} for a plain monitor."""
    if state.get("takes_for") != monitor_id:
        names = api().model(monitor_id)["params"]["feature_names"]
        state["takes"] = [n for n in names if n.startswith(PREVIOUS_PREFIX)]
        state["takes_for"] = monitor_id
    now = state.get("kpis_now") or {}
    return {n: now.get(n.removeprefix(PREVIOUS_PREFIX)) for n in state["takes"]}


def _lookahead(state: dict, monitor_id, approx_id) -> dict:
    """KPI forecasts of the coming seconds from the last instance, by KPI name."""
    if not (monitor_id and approx_id and state["features"]):
        return {}
    times = _ahead_s(state, approx_id)
    instance = state["features"] | _previous_kpis(state, monitor_id)
    ahead = api().lookahead(monitor_id, approx_id, [instance], times)[0]
    by_kpi = {_kpi(n): v for n, v in ahead["kpis"].items()}
    t_now = state["t"][-1]
    return {kpi.name: Ahead([t_now + s for s in times], by_kpi.get(kpi.name)) for kpi in KPIS}


@callback(
    Output("lm-state", "data"),
    Output("lm-cost", "figure"),
    Output("lm-solve-time", "figure"),
    Output("lm-status", "children"),
    Output("lm-tick", "disabled"),
    Input("lm-tick", "n_intervals"),
    Input("lm-run", "value"),
    Input("lm-monitor", "value"),
    Input("lm-approx", "value"),
    Input("lm-mode", "value"),
    Input("lm-budget", "value"),
    State("lm-dataset", "value"),
    State("lm-state", "data"),
    prevent_initial_call=True,  # the layout draws the first second
)
def tick(_, run_id, monitor_id, approx_id, mode, budget_ms, dataset_id, state):
    return _advance(
        state, ctx.triggered_id, run_id, monitor_id, approx_id, mode, budget_ms, dataset_id
    )


def _advance(state, trigger, run_id, monitor_id, approx_id, mode, budget_ms, dataset_id):
    """One tick: the new instances and their forecasts added to the state (a fresh one when
    the run, monitor or mode changed), then the state, the two KPI figures, the status and
    whether the run is complete (the ticks stop)."""
    if run_id is None:
        empty = figures.message_figure("Choose a run to monitor.")
        return (
            None,
            empty,
            empty,
            message("No run chosen: the dataset has no runs yet.", "info"),
            True,
        )
    if not state or state.get("run") != run_id or trigger in ("lm-run", "lm-monitor", "lm-mode"):
        state = _empty_state(dataset_id, run_id)
        trigger = "lm-tick"
    notes = []
    if trigger == "lm-tick":
        try:
            new, note = _fetch(state, mode, api().run(dataset_id, run_id), monitor_id)
        except ApiError as exc:
            shown = figures.message_figure(f"No data: {exc.message}")
            return state, shown, shown, failure(exc, "read the run's instances"), False
        _append(state, new)
        notes.append(note)
        notes.append(_alerts(state))
    try:
        ahead = _lookahead(state, monitor_id, approx_id)
    except ApiError as exc:
        ahead = {}
        notes.append(failure(exc, "forecast the coming seconds"))
    budget = None if budget_ms in (None, "") else float(budget_ms) / 1000.0
    figs = [
        _kpi_figure(state, kpi, budget if kpi.name == "solve_time" else None, ahead.get(kpi.name))
        for kpi in KPIS
    ]
    status = _status(state, mode)
    listed = _alert_list(state.get("alerts", []))
    return state, *figs, html.Div([status, *notes, listed]), bool(state["done"])


ALERTS_LISTED = 10  # the newest alerts the page lists
ALERT_KPIS = {"deadline": ("solve_time",), "out_of_domain": ("cost", "solve_time")}


def _alerts(state: dict):
    """Add the alerts raised on the run since the last one seen; a message if that failed."""
    alerts = state.setdefault("alerts", [])
    seen = alerts[-1]["seq"] if alerts else None
    try:
        alerts += api().alerts(state["dataset"], state["run"], after_seq=seen)
    except ApiError as exc:
        return failure(exc, "read the run's alerts")
    return None


def _alert_list(alerts: list[dict]):
    if not alerts:
        return html.Div(id="lm-alert-list")
    newest = alerts[-ALERTS_LISTED:][::-1]
    items = [
        html.Li(f"seq {a['seq']}, t = {a['t']:.2f} s, {a['kind']}: {a['message']}") for a in newest
    ]
    return html.Div(
        [html.H3(f"Alerts ({len(alerts)})"), html.Ul(items)], id="lm-alert-list", className="card"
    )


def _alert_markers(fig, state: dict, name: str, scale: float) -> None:
    """Mark the alerts that concern KPI name on its figure, at the instance nearest in time."""
    mine = [
        a
        for a in state.get("alerts", [])
        if name in ALERT_KPIS.get(a["kind"], ()) or name in (a.get("detail") or {})
    ]
    if not mine or not state["t"]:
        return
    t = np.asarray(state["t"], dtype=float)
    at = np.clip(np.searchsorted(t, [a["t"] for a in mine]), 0, len(t) - 1)
    measured = np.asarray(state[name], dtype=float) * scale
    fig.add_scatter(
        x=t[at],
        y=measured[at],
        mode="markers",
        name="alert",
        marker={"symbol": "x", "size": 12, "color": "#d62728"},
        hovertext=[a["message"] for a in mine],
        hoverinfo="text",
    )


def _kpi_figure(state, kpi: Kpi, budget: float | None, ahead: Ahead | None):
    if not state["t"]:
        waiting = "No instances yet: waiting for the run's first solve."
        return figures.message_figure(waiting, kpi.title)
    forecast = state["f_" + kpi.name]
    has_forecast = any(v is not None for v in forecast)
    fig = figures.kpi_timeseries(
        state["t"],
        np.array(state[kpi.name], dtype=float),
        np.array(forecast, dtype=float) if has_forecast else None,
        kpi=kpi.title,
        unit=kpi.unit,
        scale=kpi.scale,
        budget=budget,
        in_domain=state["in_domain"] if has_forecast else None,
        lookahead_t=ahead.t if ahead else None,
        lookahead=ahead.values if ahead else None,
        instance_ids=state["id"],
    )
    _alert_markers(fig, state, kpi.name, kpi.scale)
    return fig


def _status(state, mode) -> html.Div:
    n, outside = len(state["t"]), state["in_domain"].count(False)
    span = f"t = {state['t'][0]:.2f} … {state['t'][-1]:.2f} s" if n else "no instances yet"
    done = "run complete" if state["done"] else ("following" if mode == "live" else "replaying")
    domain = f"; {outside} forecasts outside the training domain" if outside else ""
    return message(f"{n} instances, {span} ({done}){domain}.", "info")


@callback(
    Output("lm-explanation", "children"),
    Input("lm-cost", "clickData"),
    Input("lm-solve-time", "clickData"),
    State("lm-monitor", "value"),
    State("lm-state", "data"),
    prevent_initial_call=True,
)
def explain(click_cost, click_solve, monitor_id, state):
    click = click_cost if ctx.triggered_id == "lm-cost" else click_solve
    points = (click or {}).get("points") or []
    instance_id = points[0].get("customdata") if points else None
    if instance_id is None:
        return no_update
    try:
        instance = api().instance(instance_id, coefs=False)
        run = api().run(instance["dataset_id"], instance["run_id"])
        dataset = api().dataset(instance["dataset_id"])
        explanation = api().explain_instance(monitor_id, instance_id) if monitor_id else None
    except ApiError as exc:
        return failure(exc, f"explain instance {instance_id}")
    waterfalls = (
        [
            dcc.Graph(
                figure=figures.shap_waterfall(
                    list(out["shap"]),
                    list(out["shap"].values()),
                    out["base_value"],
                    [explanation["features"][f] for f in out["shap"]],
                    output=_kpi(out["output"]),
                ),
                config={"displaylogo": False},
            )
            for out in explanation["outputs"]
        ]
        if explanation
        else [message("Choose a KPI monitor to explain its forecasts.", "info")]
    )
    rows = [html.Tr([html.Td(k), html.Td(f"{v:.4g}")]) for k, v in instance["features"].items()]
    kpis = ", ".join(f"{k} {v:.4g}" for k, v in instance["kpis"].items())
    laps = lap_summary(dataset)  # racing: the lap against the QSS yardstick
    return html.Div(
        [
            html.P(
                f"Instance #{instance_id}, step {instance['step']} at t = {instance['t']:.2f} s; "
                f"measured {kpis}."
            ),
            html.Div(waterfalls, className="cols"),
            html.Div(
                [
                    html.Div(
                        [html.H3("Feature values"), html.Table(html.Tbody(rows), className="grid")]
                    ),
                    html.Div(
                        [
                            _vehicle(instance, scenario_of(run, dataset), state),
                            html.P(laps, id="lm-laps", hidden=laps is None),
                        ]
                    ),
                ],
                className="cols",
            ),
        ],
        id="lm-explained",
    )


def _vehicle(instance: dict, scenario: dict, state: dict | None):
    extra = instance.get("extra") or {}
    if not all(k in extra for k in POSE):
        return message(
            "The vehicle's position is not available: "
            "the API's instance has no plant_x, plant_y, plant_psi.",
            "info",
        )
    scene = scene_at(scenario, instance["t"])
    trace_x = trace_y = None
    if state and state["t"]:
        upto = [i for i, t in enumerate(state["t"]) if t <= instance["t"]]
        trace_x = [state["pose"]["plant_x"][i] for i in upto]
        trace_y = [state["pose"]["plant_y"][i] for i in upto]
    fig = figures.vehicle_on_path(
        scene.path,
        tuple(extra[k] for k in POSE),
        trace_x=trace_x,
        trace_y=trace_y,
        obstacles=scene.obstacles,
    )
    return dcc.Graph(figure=fig, config={"displaylogo": False})
