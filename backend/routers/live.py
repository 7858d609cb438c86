"""Live runs of a user's own controller: declare a dataset by its schema, open a run on it,
append instances as they are solved; each append answers with what is expected of the
next solve. Appends are idempotent by sequence number."""

from __future__ import annotations

from functools import partial
from typing import Annotated

from exampc.backend.deps import RowId, SessionDep, StoreDep, require_write
from exampc.backend.errors import ErrorBody
from exampc.backend.live import (
    LiveRuns,
    expect,
    new_label,
    post_alerts,
    takes_previous,
    watch_for,
)
from exampc.backend.queries import get_row, get_run
from exampc.backend.routing import Route
from exampc.backend.schemas.datasets import DatasetOut
from exampc.backend.schemas.live import (
    AlertOut,
    AppendOut,
    AppendRequest,
    DatasetDeclaration,
    LiveRunOut,
    LiveRunRequest,
)
from exampc.backend.served import INLINE_BATCH
from exampc.store.models import Dataset, Run
from exampc.store.repository import (
    add_alerts,
    append_live,
    declare_dataset,
    finish_run,
    get_dataset,
    list_alerts,
    open_live_run,
)
from fastapi import APIRouter, BackgroundTasks, Depends, Query, Request, Response
from starlette.concurrency import run_in_threadpool

router = APIRouter(tags=["live"], route_class=Route)
CONFLICT = {409: {"model": ErrorBody, "description": "the sequence numbers do not follow"}}
WRITE = [Depends(require_write)]


async def get_live(request: Request) -> LiveRuns:
    return request.app.state.live


LiveDep = Annotated[LiveRuns, Depends(get_live)]


@router.post(
    "/datasets",
    status_code=201,
    response_model=DatasetOut,
    dependencies=WRITE,
    responses={200: {"model": DatasetOut, "description": "the same declaration made before"}},
)
def declare(body: DatasetDeclaration, store: StoreDep, response: Response):
    """A new empty dataset declared by its schema, for live runs (201; 422 names the
    column at fault), or the declared dataset of that name and schema (200)."""
    extra = {} if body.control_period is None else {"control_period": body.control_period}
    layout = body.layout.model_dump(exclude_none=True)
    bounds = {k: list(v) for k, v in body.bounds.items()}
    with store.write() as session:
        dataset, created = declare_dataset(
            session,
            body.name,
            body.features,
            body.kpis,
            body.variables,
            layout,
            body.extra,
            bounds,
            extra,
        )
        if not created:
            response.status_code = 200
        return DatasetOut.model_validate(dataset)


@router.post(
    "/datasets/{dataset_id}/runs",
    status_code=201,
    response_model=LiveRunOut,
    dependencies=WRITE,
    responses={
        200: {"model": LiveRunOut, "description": "joined the live run of that label"},
        409: {"model": ErrorBody, "description": "the run of that label is finished"},
    },
)
def open_run(dataset_id: RowId, body: LiveRunRequest, store: StoreDep, response: Response):
    """Open a live run on a dataset (201), or join the live run of that label (200)."""
    with store.write() as session:
        dataset = get_dataset(session, dataset_id)
        watch = watch_for(session, dataset, body)
        label = body.label or new_label()
        run, created = open_live_run(session, dataset_id, label, watch.to_dict())
        if not created:
            response.status_code = 200
        return _live_run(run)


@router.post(
    "/datasets/{dataset_id}/runs/{run_id}/instances",
    response_model=AppendOut,
    dependencies=WRITE,
    responses=CONFLICT,
)
async def append(
    dataset_id: RowId,
    run_id: RowId,
    body: AppendRequest,
    store: StoreDep,
    live: LiveDep,
    background: BackgroundTasks,
):
    """Append instances to a live run: validated as upload rows (422 names the seq and the
    column, nothing stored), the ones already held skipped; answers what the service
    expects of the next solve and the alerts raised."""
    work = partial(_append, dataset_id, run_id, body, store, live, background)
    # one instance of a run whose models are loaded is done on the event loop: the hop to a
    # thread cost more than the work (validation, forecast, one short write transaction)
    if len(body.rows) <= INLINE_BATCH and live.ready(dataset_id, run_id, body.plan):
        return work()
    return await run_in_threadpool(work)


def _append(dataset_id, run_id, body: AppendRequest, store, live: LiveRuns, background) -> dict:
    watched = live.get(dataset_id, run_id)
    rows = watched.rows.read(body.rows, body.first_seq)
    watch = watched.watch
    monitor = live.served(watch.monitor_id)
    approx = live.served(watch.approx_id) if body.plan else None
    previous = takes_previous(monitor)  # only then is the step before the rows needed
    before = live.kpis_before(watched, body.first_seq) if previous else None
    expected, alerts = expect(watch, monitor, approx, rows, body.first_seq, before)
    with store.append() as connection:
        appended = append_live(connection, run_id, body.first_seq, rows, watched.rows)
        new = add_alerts(connection, run_id, alerts)
    if previous:
        watched.remember(body.first_seq, rows)
    if new and watch.webhook_url:
        posted = [AlertOut.model_validate(a).model_dump() for a in new]
        payload = {"dataset_id": dataset_id, "run_id": run_id, "alerts": posted}
        background.add_task(post_alerts, watch.webhook_url, payload)
    return {
        "run_id": run_id,
        "stored": appended.stored,
        "duplicates": appended.duplicates,
        "next_seq": appended.next_seq,
        "expected": expected,
        "alerts": alerts,
    }


@router.post(
    "/datasets/{dataset_id}/runs/{run_id}/finish", response_model=LiveRunOut, dependencies=WRITE
)
def finish(
    dataset_id: RowId,
    run_id: RowId,
    store: StoreDep,
    end_reason: Annotated[str | None, Query(max_length=200, description="why it ended")] = None,
):
    """Close a live run: it takes no more appends."""
    with store.write() as session:
        get_run(session, dataset_id, run_id)
        return _live_run(finish_run(session, run_id, end_reason))


@router.get("/datasets/{dataset_id}/runs/{run_id}/alerts", response_model=list[AlertOut])
def alerts(
    dataset_id: RowId,
    run_id: RowId,
    session: SessionDep,
    after_seq: Annotated[int | None, Query(ge=-1, le=2**62, description="seq > after_seq")] = None,
):
    """The alerts of a run in seq order; poll with after_seq = the last seq seen."""
    get_row(session, Dataset, dataset_id, "dataset")
    get_run(session, dataset_id, run_id)
    return list_alerts(session, run_id, after_seq)


def _live_run(run: Run) -> LiveRunOut:
    fields = {k: getattr(run, k) for k in LiveRunOut.model_fields if k != "next_seq"}
    return LiveRunOut.model_validate({**fields, "next_seq": run.n_instances})
