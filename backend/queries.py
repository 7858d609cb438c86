"""Reads the API needs beyond `store.repository`: counted pages, time windows, named values."""

from __future__ import annotations

import numpy as np
from exampc.backend.deps import PageParams
from exampc.backend.errors import NotFound
from exampc.store.models import Dataset, Instance, Run
from exampc.store.repository import instance_arrays
from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from exampc.learning.plan import previous_plan_names, previous_plan_values
from exampc.spline import SplineLayout


def page(session: Session, query: Select, params: PageParams, convert=None) -> dict:
    """One page of query (already ordered) with the total over all pages, as a `Page`.

    convert: row -> item, where the schema cannot be read from the row itself.
    """
    total = session.scalar(select(func.count()).select_from(query.order_by(None).subquery()))
    rows = list(session.scalars(query.limit(params.limit).offset(params.offset)))
    items = rows if convert is None else [convert(row) for row in rows]
    return {
        "items": items,
        "total": int(total or 0),
        "limit": params.limit,
        "offset": params.offset,
    }


def get_row(session: Session, model, row_id: int, what: str):
    """The row of `model` with id row_id, or 404 naming `what`."""
    row = session.get(model, row_id)
    if row is None:
        raise NotFound(f"{what} {row_id} does not exist")
    return row


def get_run(session: Session, dataset_id: int, run_id: int) -> Run:
    run = session.get(Run, run_id)
    if run is None or run.dataset_id != dataset_id:
        raise NotFound(f"run {run_id} of dataset {dataset_id} does not exist")
    return run


def instances_query(
    run_id: int, t_after: float | None = None, t_before: float | None = None
) -> Select:
    """Instances of a run in time order, with t_after < t < t_before (s) where given."""
    query = select(Instance).where(Instance.run_id == run_id)
    if t_after is not None:
        query = query.where(Instance.t > t_after)
    if t_before is not None:
        query = query.where(Instance.t < t_before)
    return query.order_by(Instance.step)


def previous_instance(session: Session, instance: Instance) -> Instance | None:
    """The step before an instance in its run (None at a run's first step)."""
    same_run = Instance.run_id == instance.run_id
    return session.scalar(select(Instance).where(same_run, Instance.step == instance.step - 1))


def previous_plan(dataset: Dataset, previous: Instance | None) -> dict[str, float] | None:
    """A step's previous-plan features (`prev_plan_*`, what a warm-started approximate NMPC
    takes beside the instance's own features) from the step before it; None where there is
    none (a run's first step) or it holds no plan."""
    if previous is None or previous.coefs is None:
        return None
    coefs = instance_arrays(dataset, previous).coefs
    layout, variables = SplineLayout.from_dict(dataset.layout), tuple(dataset.variables)
    values = previous_plan_values(layout, variables, coefs)
    return dict(zip(previous_plan_names(layout, variables), values.tolist(), strict=True))


def instance_values(
    dataset: Dataset, instance: Instance, with_coefs: bool, session: Session | None = None
) -> dict:
    """An instance row's arrays as named values (coefficients per variable when asked; with a
    session, its `previous_plan` features from the step before it)."""
    arrays = instance_arrays(dataset, instance)
    out = {
        "id": instance.id,
        "dataset_id": instance.dataset_id,
        "run_id": instance.run_id,
        "step": instance.step,
        "t": instance.t,
        "features": dict(zip(dataset.feature_names, arrays.features.tolist(), strict=True)),
        "kpis": dict(zip(dataset.kpi_names, arrays.kpis.tolist(), strict=True)),
        "extra": {},
        "coefs": None,
        "forecast": None,
        "previous_plan": None,
    }
    if session is not None:
        out["previous_plan"] = previous_plan(dataset, previous_instance(session, instance))
    if arrays.extra is not None:
        finite = np.isfinite(arrays.extra).tolist()
        out["extra"] = {
            name: (v if ok else None)
            for name, v, ok in zip(dataset.extra_names, arrays.extra.tolist(), finite, strict=True)
        }
    if with_coefs and arrays.coefs is not None:
        out["coefs"] = dict(zip(dataset.variables, arrays.coefs.tolist(), strict=True))
    return out
