"""Approximations side by side: violating instances, coefficient error and skill."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import plotly.graph_objects as go

from . import look
from .look import PLAN_COLORS


def approximation_comparison(metrics: Mapping[str, Mapping[str, float]]) -> go.Figure:
    """MSE vs RESAFE (or any approximations): violating instances, coefficient error, skill.

    metrics: model label -> {"violating": count, "instances": count, "coef_mse": float,
    "skill": float or None}. Skill is 1 - MSE / MSE of the training mean: a model at or
    below 0 is no better than that constant and its bar says so in red.
    """
    names = list(metrics)
    layout, refs, _ = look.panel_grid(
        ("instances leaving a bound (continuous time)", "coefficient MSE",
         "skill (1 exact, 0 the mean)"),
        columns=3,
        v_gap=0.0,
        x_title=None,
        x_type="category",
    )  # fmt: skip
    violating = [float(metrics[n].get("violating", np.nan)) for n in names]
    total = [metrics[n].get("instances") for n in names]
    mse = [float(metrics[n].get("coef_mse", np.nan)) for n in names]
    skill = [_number(metrics[n].get("skill")) for n in names]
    texts = (
        [
            f"{int(v)} of {int(n)}" if n and np.isfinite(v) else f"{v:g}"
            for v, n in zip(violating, total, strict=True)
        ],
        [f"{m:.3g}" for m in mse],
        [skill_text(k) for k in skill],
    )
    colors = [PLAN_COLORS[(i + 1) % len(PLAN_COLORS)] for i in range(len(names))]
    skill_colors = [NO_SKILL_COLOR if not k > 0 else c for k, c in zip(skill, colors, strict=True)]
    bars = [
        {
            "type": "bar",
            "x": names,
            "y": values,
            "text": text,
            # outside the bars, so that a count of 0 still reads "0 of n"
            "textposition": "outside",
            "cliponaxis": False,
            "marker": {"color": marker},
            "showlegend": False,
            "xaxis": x,
            "yaxis": y,
        }
        for values, text, marker, (x, y) in zip(
            (violating, mse, skill), texts, (colors, colors, skill_colors), refs, strict=True
        )
    ]
    layout["yaxis"]["range"] = [0, max(1.0, 1.15 * np.nanmax([0.0, *violating]))]
    layout["yaxis2"]["rangemode"] = "tozero"
    layout["yaxis3"]["range"] = [min(0.0, np.nanmin([0.0, *skill]) * 1.15), 1.15]
    layout.update(height=330, margin={"l": 50, "r": 20, "t": 50, "b": 40})
    return look.figure(bars, layout)


NO_SKILL_COLOR = "#d62728"  # a model no better than predicting the mean


def _number(value) -> float:
    return np.nan if value is None else float(value)


def skill_text(skill: float | None) -> str:
    """A skill figure as the dashboard writes it: the value, and a mark at or below 0."""
    if skill is None or not np.isfinite(skill):
        return "skill n/a"
    return f"{skill:.3g}" + (" (no better than the mean)" if skill <= 0 else "")
