"""Live runs: a dataset declared by its schema, a run opened on it, instances appended as a
controller solves, and what the service expects of the next solve."""

from __future__ import annotations

from typing import Annotated, Any

from exampc.backend.schemas.common import UtcTime
from exampc.store.repository import MAX_DECLARED_COLUMNS as MAX_COLUMNS
from pydantic import BaseModel, ConfigDict, Field, HttpUrl

Name = Annotated[str, Field(min_length=1, max_length=200)]
RowId = Annotated[int, Field(ge=1, le=2**62)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
MAX_ROWS = 1000  # instances per append


class LayoutIn(BaseModel):
    """The OL plan's spline layout: horizon T_H (s), sections, order M, hull regions per
    section; left out, sections, order and regions are the upload's defaults."""

    model_config = ConfigDict(extra="forbid")

    horizon: float = Field(gt=0, le=1e6, description="s")
    sections: int | None = Field(None, ge=1, le=50)
    order: int | None = Field(None, ge=0, le=20)
    regions: int | None = Field(None, ge=1, le=50)


class DatasetDeclaration(BaseModel):
    """A dataset declared by its schema, the columns of a log without its rows, for live
    runs to stream into. features: input_* names; kpis: names without kpi_ (cost and
    solve_time at least); variables: the planned variables, in the order of the plan (none:
    runs without a plan); extra: further numeric columns; bounds: variable -> [lower,
    upper]; control_period: s between solves (the default solve-time budget)."""

    model_config = ConfigDict(extra="forbid")

    name: Name
    features: list[Name] = Field(min_length=1, max_length=MAX_COLUMNS)
    kpis: list[Name] = Field(min_length=1, max_length=100)
    variables: list[Name] = Field([], max_length=100)
    layout: LayoutIn
    extra: list[Name] = Field([], max_length=MAX_COLUMNS)
    bounds: dict[Name, tuple[Finite, Finite]] = Field({}, max_length=100)
    control_period: float | None = Field(None, gt=0, le=3600, description="s")


class LiveRunRequest(BaseModel):
    """Open a live run (or join the live run of that label). monitor_id, approx_id: the KPI
    monitor and approximate NMPC that answer each append (default: the newest forests
    trained on the dataset); budget: solve-time budget in s (default: the dataset's
    control period); webhook_url: alerts are also POSTed there as they are raised."""

    model_config = ConfigDict(extra="forbid")

    label: Name | None = None
    monitor_id: RowId | None = None
    approx_id: RowId | None = None
    budget: float | None = Field(None, gt=0, le=3600, description="s")
    webhook_url: HttpUrl | None = None


class LiveRunOut(BaseModel):
    """A run a controller streams into; `next_seq`: the sequence number it expects next."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    dataset_id: int
    label: str
    live: bool
    n_instances: int
    next_seq: int
    t_end: float | None
    options: dict[str, Any] | None
    end_reason: str | None
    created_at: UtcTime


Cell = float | None
Row = Annotated[dict[Annotated[str, Field(max_length=200)], Cell], Field(max_length=MAX_COLUMNS)]


class AppendRequest(BaseModel):
    """Instances in the upload's columns (t, input_*, kpi_*, coef_* or ol_*, extra), the
    i-th with sequence number first_seq + i; plan: answer with the approximate NMPC's plan
    for the next solve."""

    model_config = ConfigDict(extra="forbid")

    first_seq: int = Field(ge=0, le=2**62)
    rows: list[Row] = Field(min_length=1, max_length=MAX_ROWS)
    plan: bool = False


class AlertOut(BaseModel):
    """A warning on an instance (seq) of a live run: kind deadline (the next solve is
    forecast over budget), out_of_domain (its features are outside the monitor's training
    domain) or kpi_far (a measured KPI far from its forecast); t in s."""

    model_config = ConfigDict(from_attributes=True)

    seq: int = Field(validation_alias="step")
    t: float
    kind: str
    message: str
    detail: dict[str, Any]


class ExpectedOut(BaseModel):
    """What the service expects of the next solve (sequence number seq, at time t in s), from
    the features it will see (the last ones, states moved along the last plan by one control
    period; `moved` names those features). kpis: the monitor's forecast (null without a
    monitor); budget: the run's solve-time budget (s); over_budget_probability: the chance
    that the solve takes longer than probability_budget (s, the monitor's own budget, fixed
    when it was trained), null when the monitor has no such estimate; plan: the approximate
    NMPC's coefficients when asked."""

    seq: int
    t: float | None
    monitor_id: int | None
    approx_id: int | None
    kpis: dict[str, float] | None
    budget: float | None
    over_budget_probability: float | None
    probability_budget: float | None
    in_domain: bool | None
    domain_ratio: float | None
    moved: list[str]
    plan: dict[str, list[list[float]]] | None


class AppendOut(BaseModel):
    """stored: new instances; duplicates: resent ones already held; alerts: raised by this
    append (on its instances and on the next solve)."""

    run_id: int
    stored: int
    duplicates: int
    next_seq: int
    expected: ExpectedOut
    alerts: list[AlertOut]
