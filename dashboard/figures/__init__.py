"""Pure figure functions: plain data in, a `plotly.graph_objects.Figure` out.

No I/O and no Dash here, so every figure is unit-tested without a browser.
Times are in s, solve times in s (shown in ms where said), positions in m.

One module per theme: `timeseries` (the live monitor's KPIs), `plans` (open-loop plans and
their hulls), `approximations` (MSE vs RESAFE), `explanations` (SHAP), `formulas`
(symbolic KPI monitors), `scene` (the vehicle on its path); `look` holds what they share.
This package is their one public face: a page calls `figures.kpi_timeseries(...)` and
draws from several themes (the live page: KPIs, a SHAP waterfall and the scene), so the
pages need not know which module a figure lives in, and a figure can move between
themes without touching them.
"""

from .approximations import approximation_comparison, skill_text
from .explanations import shap_beeswarm, shap_dependence, shap_waterfall
from .formulas import operating_region, pareto_front
from .look import message_figure
from .plans import ol_trajectories
from .scene import vehicle_on_path
from .timeseries import kpi_timeseries, predicted_peaks

__all__ = [
    "approximation_comparison",
    "kpi_timeseries",
    "message_figure",
    "ol_trajectories",
    "operating_region",
    "pareto_front",
    "predicted_peaks",
    "shap_beeswarm",
    "shap_dependence",
    "shap_waterfall",
    "skill_text",
    "vehicle_on_path",
]
