"""Datasets, runs and instances as the API shows them."""

from __future__ import annotations

from typing import Any

from exampc.backend.schemas.common import UtcTime
from exampc.backend.schemas.models import Forecast
from pydantic import BaseModel, ConfigDict


class DatasetOut(BaseModel):
    """A set of closed-loop runs: what every run shares, and how much there is."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    source: str
    created_at: UtcTime
    layout: dict[str, Any]
    variables: list[str]
    feature_names: list[str]
    kpi_names: list[str]
    extra_names: list[str]
    has_coefs: bool
    bounds: dict[str, list[float]]
    meta: dict[str, Any]
    n_runs: int
    n_instances: int


class RunOut(BaseModel):
    """One closed-loop run; `live` while a job still appends to it; t_end in s."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    dataset_id: int
    label: str
    scenario: dict[str, Any] | None
    live: bool
    n_instances: int
    t_end: float | None
    created_at: UtcTime


class InstanceOut(BaseModel):
    """One control step: time t (s), features, KPIs; the OL plan when asked for.

    coefs: variable -> sections x (order + 1) Legendre coefficients. forecast: a KPI
    monitor's forecast of its features, where the listing asked for one. extra: the
    log's further columns at this step (plant_x, plant_y in m, plant_psi in rad, ...;
    null where the log held no finite value). previous_plan: where asked for, the
    previous step's plan as the `prev_plan_*` features a warm-started approximate NMPC
    takes beside `features` (null at a run's first step: such a model then takes its
    training mean, as it did in training).
    """

    id: int
    dataset_id: int
    run_id: int
    step: int
    t: float
    features: dict[str, float]
    kpis: dict[str, float]
    extra: dict[str, float | None] = {}
    coefs: dict[str, list[list[float]]] | None = None
    forecast: Forecast | None = None
    previous_plan: dict[str, float] | None = None


class Spread(BaseModel):
    """Spread of one column over a dataset's instances (its own units)."""

    min: float
    p1: float
    median: float
    p99: float
    max: float
    mean: float


class DatasetStatisticsOut(BaseModel):
    """Per feature and per KPI, their spread over every instance of the dataset: the ranges a
    client grids an operating region over, the medians it holds the other features at."""

    dataset_id: int
    instances: int
    features: dict[str, Spread]
    kpis: dict[str, Spread]
