"""Pieces every page uses: messages instead of blank graphs, graphs, choosers fed by the API."""

from __future__ import annotations

import base64
import binascii

from dash import dcc, html
from exampc.dashboard.client import ApiError

from exampc.learning.plan import PREVIOUS_PLAN


def message(text: str, kind: str = "error") -> html.Div:
    """A message on the page: kind error, info or ok."""
    return html.Div(text, className=f"message message-{kind}", role="status")


def failure(exc: ApiError, doing: str) -> html.Div:
    """What went wrong, in the API's words, while doing something (e.g. 'reading the runs')."""
    return message(f"Could not {doing}: {exc.message}")


def graph(graph_id: str, loading: bool = True, figure=None):
    """A graph, under a loading spinner (long work shows progress) unless it redraws every
    second (a spinner over a live graph would flicker and catch the user's clicks).
    figure: drawn with the page itself (no callback round trip before the first draw)."""
    extra = {} if figure is None else {"figure": figure}
    shown = dcc.Graph(id=graph_id, config={"displaylogo": False}, **extra)
    return dcc.Loading(shown, type="dot") if loading else shown


def field(label: str, control) -> html.Label:
    return html.Label([html.Span(label, className="field-label"), control], className="field")


def dataset_options(datasets: list[dict]) -> list[dict]:
    return [
        {"label": f"{d['name']} (#{d['id']}, {d['n_runs']} runs)", "value": d["id"]}
        for d in datasets
    ]


def model_label(model: dict, dataset_names: dict[int, str] | None = None) -> str:
    """A model as a person picks it: its name, id and kind, and its dataset's name if known."""
    on = (dataset_names or {}).get(model.get("dataset_id"))
    return f"{model['name']} (#{model['id']}, {model['kind']})" + (f" on {on}" if on else "")


def warm_started(model: dict) -> bool:
    """Whether an approximate NMPC is warm-started: it takes the run's previous plan
    (`prev_plan_*` features) beside the instance's own."""
    takes = (model.get("params") or {}).get("feature_names") or ()
    return any(name.startswith(PREVIOUS_PLAN) for name in takes)


def uploaded_bytes(contents: str | None) -> bytes:
    """The bytes of a file dropped on a dcc.Upload (its data URL); ValueError if unreadable."""
    try:
        return base64.b64decode((contents or "").split(",", 1)[1], validate=True)
    except (IndexError, binascii.Error):
        raise ValueError("the browser could not read the file") from None
