"""Simulation campaigns: closed-loop scenarios run by the workers into a new dataset."""

from __future__ import annotations

from dataclasses import fields, replace

from fastapi import APIRouter, Depends

from backend.deps import StoreDep, require_write
from backend.errors import Unprocessable
from backend.schemas.jobs import JobOut, SimulationRequest
from store.models import Job
from workers.campaign import CampaignParams, sample, scenario_module
from workers.jobs import JobError, submit

router = APIRouter(tags=["simulations"])
ACCEPTED = {f.name for f in fields(CampaignParams)}


@router.post(
    "/simulations", status_code=202, response_model=JobOut, dependencies=[Depends(require_write)]
)
def start_campaign(body: SimulationRequest, store: StoreDep):
    """Queue a campaign job; follow it at /jobs/{id}; its result names the new dataset."""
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
