"""Jobs, and the requests that create them: simulation campaigns and trainings.

A request's defaults are its job's (`CampaignParams`, `LiveParams`, `TrainParams`),
which are the schema of the jobs' parameters."""

from __future__ import annotations

from typing import Any, Literal

from exampc.backend.schemas.common import UtcTime
from exampc.workers.campaign import CampaignParams
from exampc.workers.live import LiveParams
from exampc.workers.training import TrainParams
from pydantic import BaseModel, ConfigDict, Field

from exampc.learning import ALGOS, TARGETS
from exampc.scenarios import SCENARIOS


class JobOut(BaseModel):
    """A durable unit of work: status queued | running | done | failed | cancelled.

    done / total: parts finished (scenarios of a campaign, epochs of a training);
    total is None until the worker knows it. result: what the job produced (ids).
    """

    model_config = ConfigDict(from_attributes=True)

    id: int
    kind: str
    params: dict[str, Any]
    status: str
    done: int
    total: int | None
    error: str | None
    result: dict[str, Any]
    attempts: int
    created_at: UtcTime
    started_at: UtcTime | None
    finished_at: UtcTime | None
    heartbeat_at: UtcTime | None


class SimulationRequest(BaseModel):
    """A closed-loop simulation campaign: `count` scenarios of `duration` s each; or, with
    `live`, one scenario run as a live job whose instances reach the store about every
    second (paced to the wall clock when `realtime`), for the live page to follow.

    scenario: avp (valet parking) or racing. seed: scenarios are drawn from it.
    tuning: the NMPC's cost tuning (avp: baseline, speed, lateral). track (racing):
    "builtin" (the built-in circuit generated from `seed`), "builtin:<seed>", "circuit" or
    "circuit:<seed>" (a generated circuit with a real one's features: a long straight into
    a chicane, hairpins, fast sweepers);
    track_csv (racing): the text of a track file in the public layout (x_m, y_m,
    w_tr_right_m, w_tr_left_m per centerline point). Left out, tuning, duration and
    track are the scenario's defaults.
    """

    model_config = ConfigDict(extra="forbid")

    scenario: Literal[SCENARIOS]
    count: int = Field(CampaignParams.n, ge=1, le=10_000)
    duration: float | None = Field(None, gt=0, le=3600, description="s per scenario")
    seed: int = Field(CampaignParams.seed, ge=0, le=2**31 - 1)
    tuning: str | None = Field(None, min_length=1, max_length=100)
    track: str | None = Field(None, min_length=1, max_length=200)
    track_csv: str | None = Field(None, min_length=1, max_length=2_000_000)
    name: str | None = Field(None, max_length=200, description="name of the new dataset")
    live: bool = Field(False, description="one scenario whose instances are stored as it runs")
    realtime: bool = Field(LiveParams.realtime, description="live: paced to the wall clock")

    def campaign_params(self) -> dict[str, Any]:
        """The parameters of a `campaign` job (workers.campaign.CampaignParams)."""
        params = {**self.model_dump(exclude={"count", "live", "realtime"}), "n": self.count}
        return {k: v for k, v in params.items() if v is not None}

    def live_params(self) -> dict[str, Any]:
        """The parameters of a `live` job (workers.live.LiveParams): scenario `seed`'s first."""
        params = self.model_dump(
            include={"scenario", "seed", "tuning", "duration", "realtime", "name"}
        )
        return {k: v for k, v in params.items() if v is not None}


class TrainRequest(BaseModel):
    """Train on a dataset: target trajectory (approximate NMPC) or kpi (monitor).

    algo: forest | net-mse | net-resafe (trajectory only) | symbolic (kpi only,
    one formula model per KPI). kpis: KPI names without kpi_ (default cost,
    solve_time and sqp_iter where present). seed: the split by run and the model.
    epochs: for the nets. trees: for the forests. previous_kpis: KPI monitors also
    see the run's previous-step KPIs (prev_kpi_*). budget: s, of a monitor's
    over-budget chance (default: the dataset's control period). previous_plan: an
    approximate NMPC also sees the run's previous plan, its warm start (prev_plan_*).
    """

    model_config = ConfigDict(extra="forbid")

    dataset_id: int = Field(ge=1, le=2**62)
    target: Literal[TARGETS]
    algo: Literal[ALGOS]
    kpis: list[str] | None = Field(TrainParams.kpis, max_length=50)
    seed: int = Field(TrainParams.seed, ge=0, le=2**31 - 1)
    trees: int = Field(TrainParams.trees, ge=1, le=500)
    epochs: int = Field(TrainParams.epochs, ge=1, le=5000)
    previous_kpis: bool = TrainParams.previous_kpis
    budget: float | None = Field(TrainParams.budget, gt=0, le=3600)
    previous_plan: bool = TrainParams.previous_plan
