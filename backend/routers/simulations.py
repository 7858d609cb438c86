"""Simulation campaigns: closed-loop scenarios run by the workers into a new dataset."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from backend.deps import StoreDep, require_write
from backend.schemas.jobs import JobOut, SimulationRequest
from store.models import Job
from workers.jobs import submit

router = APIRouter(tags=["simulations"])


@router.post(
    "/simulations", status_code=202, response_model=JobOut, dependencies=[Depends(require_write)]
)
def start_campaign(body: SimulationRequest, store: StoreDep):
    """Queue a campaign job; follow it at /jobs/{id}, its result names the dataset."""
    job_id = submit(store, "campaign", body.model_dump())
    with store.read() as session:
        return JobOut.model_validate(session.get(Job, job_id))
