"""Datasets, their runs, and the instances of a run (paged, by time window)."""

from __future__ import annotations

from functools import partial
from typing import Annotated

import numpy as np
import orjson
from exampc.backend.deps import ModelsDep, PageDep, RowId, SessionDep
from exampc.backend.errors import Unprocessable
from exampc.backend.queries import get_row, get_run, instance_values, instances_query, page
from exampc.backend.routing import Route
from exampc.backend.schemas.common import Page
from exampc.backend.schemas.datasets import DatasetOut, DatasetStatisticsOut, InstanceOut, RunOut
from exampc.backend.served import Lru, ModelCache, Served
from exampc.store.models import Dataset, Instance, Run
from exampc.store.repository import from_blobs, kpis_at
from fastapi import APIRouter, Query, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

router = APIRouter(tags=["datasets"], route_class=Route)
# statistics by (dataset id, instances): a dataset only grows, so its size names its content
_statistics = Lru(64)
WithCoefs = Annotated[bool, Query(description="include the OL coefficients")]
WithPrevious = Annotated[
    bool,
    Query(
        description="include the previous step's plan as the `prev_plan_*` features a "
        "warm-started approximate NMPC takes"
    ),
]


@router.get("/datasets", response_model=Page[DatasetOut])
def list_datasets(session: SessionDep, paging: PageDep):
    """Every dataset, newest first."""
    return page(session, select(Dataset).order_by(Dataset.id.desc()), paging)


@router.get("/datasets/{dataset_id}", response_model=DatasetOut)
def read_dataset(dataset_id: RowId, session: SessionDep):
    return get_row(session, Dataset, dataset_id, "dataset")


@router.get("/datasets/{dataset_id}/statistics", response_model=DatasetStatisticsOut)
def dataset_statistics(dataset_id: RowId, session: SessionDep):
    """Min, 1st percentile, median, 99th percentile, max and mean of every feature and KPI."""
    dataset = get_row(session, Dataset, dataset_id, "dataset")
    key = (dataset_id, dataset.n_instances)
    return _statistics.get_or_make(key, lambda: _statistics_of(session, dataset))


def _statistics_of(session, dataset: Dataset) -> dict:
    rows = session.execute(
        select(Instance.features, Instance.kpis).where(Instance.dataset_id == dataset.id)
    ).all()
    if not rows:
        raise Unprocessable(f"dataset {dataset.id} has no instances yet")
    features = from_blobs([r[0] for r in rows], len(dataset.feature_names))
    kpis = from_blobs([r[1] for r in rows], len(dataset.kpi_names))
    return {
        "dataset_id": dataset.id,
        "instances": len(rows),
        "features": _spreads(dataset.feature_names, features),
        "kpis": _spreads(dataset.kpi_names, kpis),
    }


def _spreads(names, values: np.ndarray) -> dict[str, dict[str, float]]:
    q = np.nanpercentile(values, [0, 1, 50, 99, 100], axis=0)
    mean = np.nanmean(values, axis=0)
    keys = ("min", "p1", "median", "p99", "max")
    return {
        name: {**{k: float(q[i, j]) for i, k in enumerate(keys)}, "mean": float(mean[j])}
        for j, name in enumerate(names)
    }


@router.get("/datasets/{dataset_id}/runs", response_model=Page[RunOut])
def list_runs(dataset_id: RowId, session: SessionDep, paging: PageDep):
    """The runs of a dataset in the order stored."""
    get_row(session, Dataset, dataset_id, "dataset")
    return page(session, select(Run).where(Run.dataset_id == dataset_id).order_by(Run.id), paging)


@router.get("/datasets/{dataset_id}/runs/{run_id}", response_model=RunOut)
def read_run(dataset_id: RowId, run_id: RowId, session: SessionDep):
    return get_run(session, dataset_id, run_id)


@router.get("/datasets/{dataset_id}/runs/{run_id}/instances", response_model=Page[InstanceOut])
def list_instances(
    dataset_id: RowId,
    run_id: RowId,
    session: SessionDep,
    models: ModelsDep,
    paging: PageDep,
    t_after: Annotated[float | None, Query(description="only t > t_after (s)")] = None,
    t_before: Annotated[float | None, Query(description="only t < t_before (s)")] = None,
    coefs: WithCoefs = False,
    previous_plan: WithPrevious = False,
    monitor_id: Annotated[
        int | None, Query(ge=1, le=2**62, description="each with this KPI monitor's forecast")
    ] = None,
):
    """Instances of a run in time order; poll with t_after = the last t seen for what is new.
    With monitor_id, each carries the monitor's `forecast` of its own features (as `POST
    /models/{id}/forecasts` answers it), without sending the features back and forth."""
    dataset = get_row(session, Dataset, dataset_id, "dataset")
    get_run(session, dataset_id, run_id)
    monitor = None if monitor_id is None else _monitor_of(models, monitor_id, dataset)
    query = instances_query(run_id, t_after, t_before)
    with_previous = session if previous_plan else None  # one more read per instance
    values = page(
        session,
        query,
        paging,
        partial(instance_values, dataset, with_coefs=coefs, session=with_previous),
    )
    if monitor is not None and values["items"]:
        items = values["items"]
        X = np.array([list(i["features"].values()) for i in items])
        if monitor.previous_kpis(dataset.feature_names):  # read only for a monitor of them
            previous = _previous_kpis(session, dataset, items)
            X = monitor.with_previous_kpis(X, previous, dataset.feature_names)
        known = np.isfinite(X).all(axis=1)  # a step without its predecessor's KPIs: none
        forecasts = iter(monitor.forecasts(X[known]) if known.any() else ())
        for item, ok in zip(items, known, strict=True):
            item["forecast"] = next(forecasts) if ok else None
    # written straight from the values: validating a thousand instances against the schema
    # held the interpreter for milliseconds, while a live run's appends waited (the live
    # page asks this twice a second); the tests and the schemathesis run hold it to the schema
    return Response(orjson.dumps(values), media_type="application/json")


def _previous_kpis(session: Session, dataset: Dataset, items: list[dict]) -> list[dict | None]:
    """Per listed instance (of one run, in step order), its run's previous step's KPIs: the
    item before it, else read from the store; None for a run's first step."""
    out: list[dict | None] = []
    for i, item in enumerate(items):
        step = item["step"]
        if step == 0:
            out.append(None)
        elif i and items[i - 1]["step"] == step - 1:
            out.append(items[i - 1]["kpis"])
        else:
            values = kpis_at(session, item["run_id"], step - 1)
            names = dataset.kpi_names
            out.append({} if values is None else dict(zip(names, values.tolist(), strict=True)))
    return out


def _monitor_of(models: ModelCache, monitor_id: int, dataset: Dataset) -> Served:
    """The KPI monitor monitor_id, which must take the dataset's features, and maybe the
    previous step's KPIs of the dataset's (422 otherwise)."""
    monitor = models.get(monitor_id)
    if monitor.target != "kpi":
        raise Unprocessable(f"model {monitor_id} ({monitor.kind}) is not a KPI monitor")
    previous = monitor.previous_kpis(dataset.feature_names)
    if previous is None or not set(previous) <= set(dataset.kpi_names):
        raise Unprocessable(
            f"monitor {monitor_id} takes other features than dataset {dataset.id}: "
            f"{list(monitor.feature_names)[:5]}..., not {list(dataset.feature_names)[:5]}..."
        )
    return monitor


@router.get("/instances/{instance_id}", response_model=InstanceOut)
def read_instance(
    instance_id: RowId,
    session: SessionDep,
    coefs: WithCoefs = True,
    previous_plan: WithPrevious = False,
):
    instance = get_row(session, Instance, instance_id, "instance")
    dataset = session.get(Dataset, instance.dataset_id)
    return instance_values(dataset, instance, coefs, session if previous_plan else None)
