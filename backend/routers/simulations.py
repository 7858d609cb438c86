"""Simulation campaigns: closed-loop scenarios run by the workers into a new dataset."""

from __future__ import annotations

from dataclasses import fields, replace

from exampc.backend.deps import StoreDep, require_write
from exampc.backend.errors import Unprocessable
from exampc.backend.routing import Route
from exampc.backend.schemas.jobs import JobOut, SimulationRequest
from exampc.store.models import Job
from exampc.workers.campaign import CampaignParams, sample, scenario_module
from exampc.workers.jobs import JobError, submit
from exampc.workers.live import LiveParams
from fastapi import APIRouter, Depends

router = APIRouter(tags=["simulations"], route_class=Route)
ACCEPTED = {f.name for f in fields(CampaignParams)}


@router.post(
    "/simulations", status_code=202, response_model=JobOut, dependencies=[Depends(require_write)]
)
def start_campaign(body: SimulationRequest, store: StoreDep):
    """Queue a campaign job, or with `live` a live job; follow it at /jobs/{id}; its result
    names the new dataset (and a live job's run, as soon as its first instances are stored)."""
    if body.live:
        return _start_live(body, store)
    params = body.campaign_params()
    refused = sorted(set(params) - ACCEPTED)
    if refused:
        raise Unprocessable(f"the campaign runner does not take {refused} yet")
    try:
        module = scenario_module(body.scenario)
        # one scenario drawn now: a track the sampler refuses is a 422, not a failed job
        sample(module, replace(CampaignParams.from_dict(params), n=1))
    except JobError as exc:
        raise Unprocessable(str(exc)) from None
    job_id = submit(store, "campaign", params)
    with store.read() as session:
        return JobOut.model_validate(session.get(Job, job_id))


def _start_live(body: SimulationRequest, store):
    given = sorted(k for k in ("track", "track_csv") if getattr(body, k) is not None)
    count = body.count if "count" in body.model_fields_set else 1  # left out: one scenario
    if count != 1 or given:
        what = f"count {count}" if count != 1 else f"{given}"
        raise Unprocessable(f"a live simulation runs one scenario of a built-in track, not {what}")
    params = body.live_params()
    try:
        scenario_module(body.scenario)
        LiveParams.from_dict(params)
    except JobError as exc:
        raise Unprocessable(str(exc)) from None
    job_id = submit(store, "live", params)
    with store.read() as session:
        return JobOut.model_validate(session.get(Job, job_id))
