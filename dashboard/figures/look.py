"""The look every figure shares: colours, plotly's default template, and the small
builders (a figure, its title and margins, rules, panel grids) the theme modules use.

Theme modules call these through the module (`look.figure(...)`), never a copy bound by
`from .look import figure`: the figure tests replace `look.figure` with a validating one.
"""

from __future__ import annotations

from collections.abc import Sequence

import plotly.colors as pc
import plotly.graph_objects as go
import plotly.io as pio

MEASURED = "#1f4e79"
FORECAST = "#e07b00"
BUDGET = "#c0392b"
OUT_OF_DOMAIN = "#7f7f7f"
PLAN_COLORS = ("#1f4e79", "#e07b00", "#2e8b57", "#8e44ad")
# a feature's value, low (blue) to high (red); as stops, since plotly.js knows no "RdBu_r"
# (plotly's validation resolved the name, and the figures skip it: see `figure`)
LOW_HIGH = pc.get_colorscale("RdBu_r")
# The look of every figure, as plotly's default: a template set on each figure is validated
# and deep-copied there (about 15 ms a figure); the default is applied once, when serialized.
# plotly_white less two browser costs: automargin measures every tick label and lays the
# figure out again (half of a beeswarm's draw: 104 -> 55 ms), and tick labels that "hide
# past div" are measured once more (a third of the rest). Each figure sets its margins.
_LOOK = go.layout.Template(pio.templates["plotly_white"])
for _axis in (_LOOK.layout.xaxis, _LOOK.layout.yaxis):
    _axis.update(automargin=False, ticklabeloverflow="allow")
pio.templates["exampc"] = _LOOK
pio.templates.default = "exampc"


def figure(data: list | None = None, layout: dict | None = None) -> go.Figure:
    """A figure whose properties plotly does not validate as they are set: validation took
    ~10 ms a figure, on every page load and every tick (a page draws two to four). The
    figure tests build every figure validated (test_dashboard_figures.validated)."""
    return go.Figure(data=data, layout=layout, _validate=False)


def base(
    title: str, height: int = 360, data: list | None = None, subtitle: str = "", **layout
) -> go.Figure:
    """A figure of the dashboard's look; layout: more of it, or in place of the defaults."""
    defaults = {
        "title": {
            "text": title,
            "x": 0.01,
            **({"subtitle": {"text": subtitle}} if subtitle else {}),
        },
        "height": height,
        "margin": {"l": 60, "r": 20, "t": 50, "b": 45},
        "legend": {"orientation": "h", "y": -0.18},
    }
    return figure(data, {**defaults, **layout})


def rule_shape(*, x=None, y=None, line: dict) -> dict:
    """A vertical (x) or horizontal (y) line across the plot, as a layout shape."""
    if x is not None:
        span = {"x0": x, "x1": x, "xref": "x", "y0": 0, "y1": 1, "yref": "paper"}
    else:
        span = {"x0": 0, "x1": 1, "xref": "paper", "y0": y, "y1": y, "yref": "y"}
    return {"type": "line", "line": line, **span}


def rule(fig: go.Figure, *, x=None, y=None, line: dict, label: str | None = None) -> None:
    """A vertical (x) or horizontal (y) line across the plot, with an optional label:
    add_vline / add_hline draw the same for ~3 ms each, a shape costs a third of it."""
    if x is not None:
        at = {"x": x, "xref": "x", "y": 1, "yref": "paper", "xanchor": "left"}
    else:
        at = {"x": 0, "xref": "paper", "y": y, "yref": "y", "xanchor": "left"}
    fig.add_shape(rule_shape(x=x, y=y, line=line))
    if label:
        fig.add_annotation(text=label, showarrow=False, yanchor="bottom", **at)


def colorbar(title: str, **extra) -> dict:
    """A colorbar whose tick labels are not measured against the figure's edge (see _LOOK)."""
    return {"title": {"text": title}, "len": 0.6, "ticklabeloverflow": "allow", **extra}


def message_figure(text: str, title: str = "") -> go.Figure:
    """A figure that says why there is nothing to draw (instead of a blank graph)."""
    fig = base(title, height=260)
    fig.add_annotation(
        text=text, x=0.5, y=0.5, xref="paper", yref="paper", showarrow=False, font={"size": 15}
    )
    fig.update_xaxes(visible=False)
    fig.update_yaxes(visible=False)
    return fig


def panel_grid(
    titles: Sequence[str],
    columns: int,
    v_gap: float,
    h_gap: float = 0.08,
    x_title: str | None = "t (s)",
    x_type: str = "linear",
):
    """Layout of a grid of panels (axes and titles) and each panel's (xaxis, yaxis) names;
    x_title under the bottom panels, x_type of every x axis (the y axes are linear).

    What make_subplots does, without its cost of ~25 ms a figure: the figures are
    built for every page load and every slider step.
    """
    rows = -(-len(titles) // columns)
    width = (1.0 - h_gap * (columns - 1)) / columns
    height = (1.0 - v_gap * (rows - 1)) / rows
    layout: dict = {"annotations": []}
    refs = []
    for i, title in enumerate(titles):
        r, c = divmod(i, columns)
        x0 = c * (width + h_gap)
        y1 = 1.0 - r * (height + v_gap)
        n = "" if i == 0 else str(i + 1)
        # the axis types said, not guessed by the browser from the data of every trace
        layout[f"xaxis{n}"] = {"domain": [x0, x0 + width], "anchor": f"y{n}", "type": x_type}
        layout[f"yaxis{n}"] = {"domain": [y1 - height, y1], "anchor": f"x{n}", "type": "linear"}
        if x_title and (r == rows - 1 or i + columns >= len(titles)):
            layout[f"xaxis{n}"]["title"] = {"text": x_title}
        layout["annotations"].append(
            {
                "text": title,
                "x": x0 + width / 2,
                "y": y1,
                "xref": "paper",
                "yref": "paper",
                "xanchor": "center",
                "yanchor": "bottom",
                "showarrow": False,
                "font": {"size": 14},
            }
        )
        refs.append((f"x{n}", f"y{n}"))
    return layout, refs, rows


def short(name: str) -> str:
    return name.removeprefix("input_")
