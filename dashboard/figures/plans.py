"""Open-loop plans of the NMPC and its approximations, a panel per variable, with their hulls."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import plotly.graph_objects as go

from . import look
from .look import BUDGET, PLAN_COLORS


def _hull_band(region_t: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[list, list]:
    """Closed rectangles, one per hull region, separated by None (for fill='toself')."""
    xs: list = []
    ys: list = []
    for (t0, t1), a, b in zip(region_t.reshape(-1, 2), lo.ravel(), hi.ravel(), strict=True):
        xs += [t0, t1, t1, t0, t0, None]
        ys += [a, a, b, b, a, None]
    return xs, ys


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
    layout, refs, rows = look.panel_grid(list(variables), columns, v_gap=0.35 / rows)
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
    return look.figure(traces, layout)
