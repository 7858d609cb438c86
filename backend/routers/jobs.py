"""Jobs: list, read status and progress, cancel."""

from __future__ import annotations

from typing import Annotated

from exampc.backend.deps import PageDep, RowId, SessionDep, StoreDep, require_write
from exampc.backend.errors import Conflict, ErrorBody
from exampc.backend.queries import get_row, page
from exampc.backend.routing import Route
from exampc.backend.schemas.common import Page
from exampc.backend.schemas.jobs import JobOut
from exampc.store.models import Job
from exampc.workers.jobs import JobEnded, cancel
from fastapi import APIRouter, Depends, Query
from sqlalchemy import select

router = APIRouter(tags=["jobs"], route_class=Route)


@router.get("/jobs", response_model=Page[JobOut])
def list_jobs(
    session: SessionDep,
    paging: PageDep,
    status: Annotated[str | None, Query(max_length=20)] = None,
    kind: Annotated[str | None, Query(max_length=100)] = None,
):
    """Jobs, newest first; filter by status and kind."""
    query = select(Job).order_by(Job.id.desc())
    if status is not None:
        query = query.where(Job.status == status)
    if kind is not None:
        query = query.where(Job.kind == kind)
    return page(session, query, paging)


@router.get("/jobs/{job_id}", response_model=JobOut)
def read_job(job_id: RowId, session: SessionDep):
    return get_row(session, Job, job_id, "job")


@router.post(
    "/jobs/{job_id}/cancel",
    response_model=JobOut,
    dependencies=[Depends(require_write)],
    responses={409: {"model": ErrorBody, "description": "the job has already ended"}},
)
def cancel_job(job_id: RowId, store: StoreDep):
    """Stop a queued or running job; a finished one is 409."""
    with store.write() as session:
        job = get_row(session, Job, job_id, "job")
        try:
            cancel(session, job)
        except JobEnded as exc:
            raise Conflict(str(exc)) from exc
        return JobOut.model_validate(job)
