"""SHAP explanations of forests: per instance (a stored instance or a posted feature vector)
and the global summary stored at training, per output (a coefficient or a KPI)."""

from __future__ import annotations

from functools import partial
from typing import Annotated

import numpy as np
from exampc.backend.deps import ModelsDep, PageDep, RowId, SessionDep, StoreDep
from exampc.backend.errors import NotFound, Unprocessable
from exampc.backend.queries import get_row, page, previous_instance, previous_plan
from exampc.backend.routing import Route
from exampc.backend.schemas.common import Page
from exampc.backend.schemas.models import (
    ExplainRequest,
    GlobalExplanationOut,
    InstanceExplanationOut,
)
from exampc.backend.served import Served
from exampc.store.db import Store
from exampc.store.models import Dataset, Instance, Model
from exampc.store.models import Explanation as StoredExplanation
from exampc.store.repository import from_blob
from fastapi import APIRouter, Query
from sqlalchemy import select
from starlette.concurrency import run_in_threadpool

from exampc.learning.explain import Explanation, explain
from exampc.learning.forest import Forest

router = APIRouter(tags=["explanations"], route_class=Route)
Output = Annotated[str | None, Query(max_length=200, description="only this output")]


def _check(served: Served, output: str | None) -> None:
    if not isinstance(served.estimator, Forest):
        raise Unprocessable(
            f"model {served.model_id} is a {served.kind} model; SHAP explains forests only"
        )
    if output is not None and output not in served.output_names:
        raise Unprocessable(
            f"model {served.model_id} has no output {output!r}; it has {list(served.output_names)}"
        )


def _shap(served: Served, x: np.ndarray) -> Explanation:
    return explain(served.estimator, x[None, :], served.feature_names, served.output_names)


def _answer(served: Served, result: Explanation, output: str | None, instance_id: int | None):
    names, features = served.output_names, served.feature_names
    wanted = [names.index(output)] if output is not None else range(len(names))
    values = result.values[0]
    return {
        "model_id": served.model_id,
        "instance_id": instance_id,
        "features": dict(zip(features, result.data[0].tolist(), strict=True)),
        "outputs": [
            {
                "output": names[j],
                "base_value": float(result.base_values[j]),
                "prediction": float(result.prediction[0, j]),
                "shap": dict(zip(features, values[:, j].tolist(), strict=True)),
                "space": "log" if names[j] in result.log_outputs else "units",
            }
            for j in wanted
        ],
    }


@router.post("/models/{model_id}/explanations", response_model=InstanceExplanationOut)
async def explain_features(
    model_id: RowId, body: ExplainRequest, models: ModelsDep, output: Output = None
):
    """SHAP values of a posted feature vector, per output."""
    served = await models.aget(model_id)
    _check(served, output)
    x = served.matrix([body.features])[0]
    key = x.tobytes()
    result = served.posted.get(key)
    if result is None:  # SHAP in a thread, off the event loop
        make = partial(_shap, served, x)
        result = await run_in_threadpool(served.posted.get_or_make, key, make)
    return _answer(served, result, output, None)


@router.get(
    "/models/{model_id}/explanations/instances/{instance_id}",
    response_model=InstanceExplanationOut,
)
async def explain_instance(
    model_id: RowId,
    instance_id: RowId,
    store: StoreDep,
    models: ModelsDep,
    output: Output = None,
):
    """SHAP values of a stored instance, per output; its dataset must have the model's features.

    Stored instances do not change, so a repeated request is one lookup in the model's cache."""
    served = await models.aget(model_id)
    _check(served, output)
    result = served.instances.get(instance_id)
    if result is None:  # the store read and SHAP in one thread hop, off the event loop

        def make():
            return _shap(served, _instance_features(store, served, instance_id))

        result = await run_in_threadpool(served.instances.get_or_make, instance_id, make)
    return _answer(served, result, output, instance_id)


def _instance_features(store: Store, served: Served, instance_id: int) -> np.ndarray:
    """The model's features of a stored instance: the dataset's, and for a warm-started
    approximate NMPC the previous step's plan (`prev_plan_*`) after them."""
    with store.read() as session:
        instance = get_row(session, Instance, instance_id, "instance")
        dataset = session.get(Dataset, instance.dataset_id)
        own, first = tuple(dataset.feature_names), served.first_step
        if (*own, *first) != served.feature_names:
            raise Unprocessable(
                f"instance {instance_id} has the features {dataset.feature_names}; "
                f"model {served.model_id} takes {list(served.feature_names)}"
            )
        features = from_blob(instance.features)
        if not first:
            return features
        previous = previous_plan(dataset, previous_instance(session, instance)) or first
        return np.concatenate([features, [previous[n] for n in first]])


@router.get("/models/{model_id}/explanations/global", response_model=Page[GlobalExplanationOut])
def global_explanations(
    model_id: RowId,
    session: SessionDep,
    paging: PageDep,
    output: Output = None,
    beeswarm: Annotated[bool, Query(description="include the values behind a beeswarm")] = False,
):
    """Mean |SHAP| per feature for each output, computed on the test runs at training."""
    get_row(session, Model, model_id, "model")
    query = select(StoredExplanation).where(
        StoredExplanation.model_id == model_id, StoredExplanation.instance_id.is_(None)
    )
    if output is not None:
        query = query.where(StoredExplanation.target == output)
    result = page(
        session, query.order_by(StoredExplanation.id), paging, lambda row: _summary(row, beeswarm)
    )
    if output is not None and not result["total"]:
        raise NotFound(f"model {model_id} has no global explanation of {output!r}")
    return result


def _summary(row: StoredExplanation, beeswarm: bool) -> dict:
    payload = dict(row.payload)
    if not beeswarm:
        payload["beeswarm"] = None
    return {"output": row.target, **payload}
