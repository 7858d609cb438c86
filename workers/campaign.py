"""Job kind `campaign`: N scenarios simulated on Dask, each run stored as it finishes.

A scenario module (`exampc.scenarios.<kind>`) provides `sample_scenarios(n, seed)`
(picklable scenarios with `to_dict`) and a pure `simulate(scenario, tuning=...,
duration=...) -> ClosedLoopLog`, which is the Dask task. Only this job's worker
writes: one transaction per scenario together with its `job_parts` row, so a
resumed campaign runs only the scenarios not yet stored.
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass, replace
from types import ModuleType
from typing import Any

from exampc.store.repository import add_run, create_dataset
from exampc.workers.jobs import JobContext, JobError, job_kind, job_params

from exampc.logformat import ClosedLoopLog
from exampc.scenarios import CAMPAIGN_SIZE


@dataclass(frozen=True)
class CampaignParams:
    """scenario: module name under exampc.scenarios. n: scenarios; seed: of the sampler.
    tuning: the module's tuning name (None: its default). duration: s of closed loop
    per scenario (None: the module's default). name: of the dataset. track, track_csv:
    where the scenarios run, for a module whose sampler takes them (racing: "builtin",
    "builtin:<seed>", "circuit", "circuit:<seed>", or a track file's text).
    """

    scenario: str = "avp"
    n: int = CAMPAIGN_SIZE
    seed: int = 0
    tuning: str | None = None
    duration: float | None = None
    name: str | None = None
    track: str | None = None
    track_csv: str | None = None

    @classmethod
    def from_dict(cls, params: dict[str, Any]) -> CampaignParams:
        return job_params(cls, params, "campaign")

    def sampler_options(self) -> dict[str, Any]:
        options = {"track": self.track, "track_csv": self.track_csv}
        return {k: v for k, v in options.items() if v is not None}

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


def sample(module: ModuleType, params: CampaignParams) -> list:
    """The campaign's scenarios; JobError naming what the module refuses (a bad track, a
    tuning not among the module's TUNINGS)."""
    tunings = getattr(module, "TUNINGS", None)
    if params.tuning is not None and tunings is not None and params.tuning not in tunings:
        raise JobError(
            f"tuning: {params.scenario} has no tuning {params.tuning!r}; one of {sorted(tunings)}"
        )
    options = params.sampler_options()
    taken = inspect.signature(module.sample_scenarios).parameters
    refused = sorted(set(options) - set(taken))
    if refused:
        raise JobError(f"{params.scenario} scenarios do not take {refused}")
    try:
        return module.sample_scenarios(params.n, params.seed, **options)
    except ValueError as exc:  # TrackError is a ValueError
        raise JobError(str(exc)) from exc


PER_RUN_META = ("scenarios", "end_reasons")  # kept on each run row, not on the dataset


def store_scenario(scenario: dict, log: ClosedLoopLog, name: str, job_id: int):
    """The write of one finished scenario, for JobContext.record_part."""
    label = str(log.runs[0])

    def write(session, job_result: dict) -> dict:
        if "dataset_id" not in job_result:
            shared = {k: v for k, v in log.meta.items() if k not in PER_RUN_META}
            template = replace(log, meta=shared)
            job_result["dataset_id"] = create_dataset(session, template, name, f"job {job_id}").id
        run_id = add_run(session, job_result["dataset_id"], label, log, scenario=scenario)
        return {"run_id": run_id, "instances": len(log)}

    return write


@job_kind("campaign")
def campaign(ctx: JobContext) -> dict:
    from distributed import as_completed

    params = CampaignParams.from_dict(ctx.params)
    module = scenario_module(params.scenario)
    scenarios = sample(module, params)
    ctx.set_total(len(scenarios))
    done = ctx.done_parts()
    name = params.name or f"campaign {ctx.job_id}"
    client = ctx.resources["dask"]()
    options = params.simulate_options()
    # Dask tasks are the module's pure simulate(); scenarios travel pickled.
    futures = {
        client.submit(module.simulate, scenario, **options, key=f"job-{ctx.job_id}-{index}"): index
        for index, scenario in enumerate(scenarios)
        if index not in done
    }
    try:
        for future in as_completed(futures):
            index = futures.pop(future)
            write = store_scenario(scenarios[index].to_dict(), future.result(), name, ctx.job_id)
            ctx.record_part(index, write)
    finally:
        client.cancel(list(futures))  # when the job was lost or failed half-way
    return {"dataset_id": ctx.result().get("dataset_id"), "runs": len(scenarios)}
