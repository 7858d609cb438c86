"""Trained models: submit a training (a job), list and read models with their test metrics."""

from __future__ import annotations

from typing import Annotated

from exampc.backend.deps import PageDep, RowId, SessionDep, StoreDep, require_write
from exampc.backend.errors import Unprocessable
from exampc.backend.queries import get_row, page
from exampc.backend.routing import Route
from exampc.backend.schemas.common import Page
from exampc.backend.schemas.jobs import JobOut, TrainRequest
from exampc.backend.schemas.models import ModelOut
from exampc.store.models import Dataset, Job, Model
from exampc.workers.jobs import submit
from fastapi import APIRouter, Depends, Query
from sqlalchemy import select

from exampc.learning.train import TrainingError, check_training

router = APIRouter(tags=["models"], route_class=Route)


@router.get("/models", response_model=Page[ModelOut])
def list_models(
    session: SessionDep,
    paging: PageDep,
    dataset_id: Annotated[int | None, Query(ge=1, le=2**62)] = None,
    kind: Annotated[str | None, Query(max_length=100)] = None,
):
    """Models, newest first; filter by dataset and kind."""
    query = select(Model).order_by(Model.id.desc())
    if dataset_id is not None:
        query = query.where(Model.dataset_id == dataset_id)
    if kind is not None:
        query = query.where(Model.kind == kind)
    return page(session, query, paging)


@router.get("/models/{model_id}", response_model=ModelOut)
def read_model(model_id: RowId, session: SessionDep):
    return get_row(session, Model, model_id, "model")


@router.post(
    "/models",
    status_code=202,
    response_model=JobOut,
    dependencies=[Depends(require_write)],
)
def train_model(body: TrainRequest, session: SessionDep, store: StoreDep):
    """Queue a training job; the models it stores are listed in its result as `model_ids`."""
    dataset = get_row(session, Dataset, body.dataset_id, "dataset")
    try:
        check_training(
            body.target,
            body.algo,
            has_coefs=dataset.has_coefs,
            kpi_names=dataset.kpi_names,
            kpis=body.kpis,
            previous_kpis=body.previous_kpis,
            source=f"dataset {dataset.id}",
            previous_plan=body.previous_plan,
        )
    except TrainingError as exc:
        raise Unprocessable(str(exc)) from exc
    job_id = submit(store, "train", body.model_dump())
    with store.read() as fresh:
        return JobOut.model_validate(fresh.get(Job, job_id))
