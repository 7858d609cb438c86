"""Trained models and what they answer: predictions, forecasts, explanations, formulas."""

from __future__ import annotations

from typing import Any, Literal

from exampc.backend.schemas.common import UtcTime
from exampc.backend.served import MAX_BATCH
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat

Features = dict[str, FiniteFloat]


class ModelOut(BaseModel):
    """A trained estimator. kind: approx_forest | approx_net_mse | approx_net_resafe
    (approximate NMPC), monitor_forest | monitor_symbolic (KPI monitor), domain
    (the in-domain indicator of a training). metrics: on the test runs."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    dataset_id: int | None
    job_id: int | None
    kind: str
    name: str
    params: dict[str, Any]
    metrics: dict[str, Any]
    created_at: UtcTime


class PredictionRequest(BaseModel):
    """Feature vectors by name (one or a batch). The plans are decoded at `times` (s,
    within the horizon) or, when not given, at `points` equally spaced times from 0 to T_H."""

    model_config = ConfigDict(extra="forbid")

    instances: list[Features] = Field(min_length=1, max_length=MAX_BATCH)
    times: list[FiniteFloat] | None = Field(None, min_length=1, max_length=2000)
    points: int = Field(51, ge=2, le=2000)


class Envelope(BaseModel):
    """Hull envelope of one variable: lower and upper bound per section and region."""

    lower: list[list[float]]
    upper: list[list[float]]


class Prediction(BaseModel):
    """One approximate OL plan.

    coefs: variable -> sections x (order + 1). trajectories: variable -> values at
    `times`. envelope: per variable, per section and hull region. certified:
    variable -> True where the hulls prove lower <= x(t) <= upper on the whole
    horizon; not_certified lists the bounded variables they do not (a possible
    violation in continuous time). in_domain / domain_ratio: nearest-neighbour
    distance to the training features over its threshold (<= 1 is in domain).
    warm_start: of a warm-started approximate NMPC (it learned the correction to the
    previous plan, `prev_plan_*`), "previous_plan" where the instance gave that plan,
    "training_mean" where it gave none and the model took its training mean, as it did
    for a run's first step; null for other models.
    """

    coefs: dict[str, list[list[float]]]
    trajectories: dict[str, list[float]]
    envelope: dict[str, Envelope]
    certified: dict[str, bool]
    not_certified: list[str]
    in_domain: bool
    domain_ratio: float | None
    warm_start: Literal["previous_plan", "training_mean"] | None = None


class PredictionOut(BaseModel):
    """region_times: start and end (s) of every hull region, sections x regions x 2."""

    model_id: int
    kind: str
    times: list[float]
    region_times: list[list[list[float]]]
    bounds: dict[str, list[float | None]]
    predictions: list[Prediction]


class ForecastRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    instances: list[Features] = Field(min_length=1, max_length=MAX_BATCH)


class Forecast(BaseModel):
    """KPIs forecast before the solve (kpi_cost, kpi_solve_time in s, ...) and the domain check.

    over_budget_probability: chance that the solve takes longer than the model's
    `budget` (null: the model has no over-budget classifier). inputs_clipped: a
    formula's features were outside its training range and were clipped to it.
    """

    kpis: dict[str, float]
    in_domain: bool
    domain_ratio: float | None
    over_budget_probability: float | None = None
    inputs_clipped: bool = False


class ForecastOut(BaseModel):
    """budget: s, of over_budget_probability. rejected: why the model's forecasts are not
    to be used (a formula no better than the training mean on validation runs), else null."""

    model_id: int
    kind: str
    budget: float | None = None
    rejected: str | None = None
    forecasts: list[Forecast]


class LookaheadRequest(BaseModel):
    """Feature vectors now, an approximate NMPC (same features) whose plans carry them ahead,
    and the times ahead (s, within its horizon, increasing) to forecast at. A monitor of the
    previous step's KPIs also takes them (prev_kpi_*, the last measured) in each instance:
    ahead, its own forecasts stand for them (`exampc.learning.monitor.rolled_forecast`)."""

    model_config = ConfigDict(extra="forbid")

    approx_id: int = Field(ge=1, le=2**62)
    instances: list[Features] = Field(min_length=1, max_length=MAX_BATCH)
    times: list[FiniteFloat] = Field(default=[0.5, 1.0, 1.5, 2.0, 3.0], min_length=1, max_length=50)


class Lookahead(BaseModel):
    """One instance's forecasts ahead: kpis: name -> value at each time; features: the ones
    that moved with the plan (name -> value at each time); in_domain per time."""

    kpis: dict[str, list[float]]
    features: dict[str, list[float]]
    in_domain: list[bool]
    domain_ratio: list[float | None]


class LookaheadOut(BaseModel):
    """moved: feature -> [plan variable, gain]: feature(t) = feature(0) + gain (x(t) - x(0));
    every other feature (scenario parameters) is held."""

    model_id: int
    approx_id: int
    times: list[float]
    moved: dict[str, tuple[str, float]]
    lookaheads: list[Lookahead]


class ExplainRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    features: Features


class OutputExplanation(BaseModel):
    """SHAP values of one output: base value + sum of shap = prediction, in the output's
    units, or (space "log": a monitor's solve times and iterations) in log(kpi + s)."""

    output: str
    base_value: float
    prediction: float
    shap: dict[str, float]
    space: str = "units"


class InstanceExplanationOut(BaseModel):
    model_id: int
    instance_id: int | None
    features: Features
    outputs: list[OutputExplanation]


class Importance(BaseModel):
    feature: str
    mean_abs_shap: float
    share: float


class GlobalExplanationOut(BaseModel):
    """Global SHAP summary of one output over test instances, most important feature first.

    beeswarm (when asked for): shap and feature values, instances x features, in
    the order of `feature_names`.
    """

    output: str
    base_value: float
    instances: int
    importance: list[Importance]
    feature_names: list[str]
    beeswarm: dict[str, list[list[float]]] | None = None
    space: str = "units"  # "log": SHAP of log(kpi + s), as the monitor learned it


class FormulaOut(BaseModel):
    """One formula of a KPI's Pareto front: complexity (tree nodes), training MSE loss."""

    id: int
    model_id: int
    kpi: str
    expression: str
    latex: str
    complexity: int | None
    loss: float | None
    chosen: bool
    test_rmse: float | None = None
    validation_mse: float | None = None
    rejected: bool = False


class RegionRequest(BaseModel):
    """One or two features gridded over [low, high]; every other feature held at a value."""

    model_config = ConfigDict(extra="forbid")

    budget: FiniteFloat
    ranges: dict[str, tuple[FiniteFloat, FiniteFloat]] = Field(min_length=1, max_length=2)
    held: Features = Field(default_factory=dict)
    points: int = Field(101, ge=2, le=401)


class RegionOut(BaseModel):
    """KPI on the grid (first feature along the first axis) and where it is within budget."""

    formula_id: int
    kpi: str
    budget: float
    axes: dict[str, list[float]]
    kpi_values: list[Any]
    within: list[Any]
    fraction_within: float
    held: Features
    out_of_domain: list[Any] = []
    rejected: bool = False
