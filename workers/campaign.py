"""Job kind `campaign`: N scenarios simulated on Dask, each run stored as it finishes.

A scenario module (`exampc.scenarios.<kind>`) provides `sample_scenarios(n, seed)`
(scenarios with `to_dict`/`from_dict`) and a pure `simulate(scenario, tuning=...,
duration=...) -> ClosedLoopLog`. The Dask task gets plain dicts and returns the
log; only this job's worker writes, one transaction per scenario together with
its `job_parts` row, so a resumed campaign runs only the scenarios not stored.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from exampc.logformat import ClosedLoopLog
from store.repository import add_run, create_dataset
from workers.jobs import JobContext, JobError, job_kind


@dataclass(frozen=True)
class CampaignParams:
    """scenario: module name under exampc.scenarios. n: scenarios; seed: of the sampler.
    tuning: the module's tuning name (None: its default). duration: s of closed loop
    per scenario (None: the module's default). name: of the dataset.
    """

    scenario: str = "avp"
    n: int = 8
    seed: int = 0
    tuning: str | None = None
    duration: float | None = None
    name: str | None = None

    @classmethod
    def from_dict(cls, params: dict[str, Any]) -> CampaignParams:
        try:
            return cls(**params)
        except TypeError as exc:
            raise JobError(f"bad campaign parameters {params}: {exc}") from exc

    def simulate_options(self) -> dict[str, Any]:
        options = {"tuning": self.tuning, "duration": self.duration}
        return {k: v for k, v in options.items() if v is not None}


def scenario_module(kind: str) -> ModuleType:
    try:
        module = importlib.import_module(f"exampc.scenarios.{kind}")
    except ModuleNotFoundError as exc:
        raise JobError(f"no scenario kind {kind!r} (exampc.scenarios.{kind})") from exc
    for name in ("sample_scenarios", "simulate"):
        if not hasattr(module, name):
            raise JobError(f"exampc.scenarios.{kind} has no {name}(); it cannot run campaigns")
    return module


def simulate_scenario(kind: str, scenario: dict, options: dict) -> ClosedLoopLog:
    """The Dask task: one scenario's closed loop. Pure; touches no store."""
    module = scenario_module(kind)
    scenario_type = type(module.sample_scenarios(1, 0)[0])
    return module.simulate(scenario_type.from_dict(scenario), **options)


def store_scenario(index: int, scenario: dict, log: ClosedLoopLog, name: str):
    """The write of one finished scenario, for JobContext.record_part."""

    def write(session, job_result: dict) -> dict:
        if "dataset_id" not in job_result:
            job_result["dataset_id"] = create_dataset(session, log, name, "campaign").id
        run_id = add_run(session, job_result["dataset_id"], str(index), log, scenario=scenario)
        return {"run_id": run_id, "instances": len(log)}

    return write


@job_kind("campaign")
def campaign(ctx: JobContext) -> dict:
    from distributed import as_completed

    params = CampaignParams.from_dict(ctx.params)
    scenarios = [
        s.to_dict()
        for s in scenario_module(params.scenario).sample_scenarios(params.n, params.seed)
    ]
    ctx.set_total(len(scenarios))
    done = ctx.done_parts()
    name = params.name or f"campaign {ctx.job_id}"
    client = ctx.resources["dask"]()
    options = params.simulate_options()
    futures = {
        client.submit(
            simulate_scenario,
            params.scenario,
            scenario,
            options,
            key=f"campaign-{ctx.job_id}-scenario-{index}",
        ): index
        for index, scenario in enumerate(scenarios)
        if index not in done
    }
    try:
        for future in as_completed(futures):
            index = futures.pop(future)
            ctx.record_part(index, store_scenario(index, scenarios[index], future.result(), name))
    finally:
        client.cancel(list(futures))  # when the job was lost or failed half-way
    return {"dataset_id": ctx.result().get("dataset_id"), "runs": len(scenarios)}
