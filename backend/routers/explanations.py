"""SHAP explanations of forests: per instance (a stored instance or a posted feature vector)
and the global summary stored at training, per output (a coefficient or a KPI)."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Query
from sqlalchemy import select

from backend.deps import ModelsDep, PageDep, RowId, SessionDep
from backend.errors import NotFound, Unprocessable
from backend.queries import features_of, get_row, page
from backend.schemas.common import Page
from backend.schemas.models import ExplainRequest, GlobalExplanationOut, InstanceExplanationOut
from backend.served import Served
from exampc.learning.explain import explain
from exampc.learning.forest import Forest
from store.models import Dataset, Explanation, Instance, Model

router = APIRouter(tags=["explanations"])
Output = Annotated[str | None, Query(max_length=200, description="only this output")]


def _explain(served: Served, x: np.ndarray, output: str | None, instance_id: int | None):
    if not isinstance(served.estimator, Forest):
        raise Unprocessable(
            f"model {served.model_id} is a {served.kind} model; SHAP explains forests only"
        )
    names = served.output_names
    if output is not None and output not in names:
        raise Unprocessable(
            f"model {served.model_id} has no output {output!r}; it has {list(names)}"
        )
    result = explain(served.estimator, x[None, :], served.feature_names, names)
    wanted = [names.index(output)] if output is not None else range(len(names))
    return {
        "model_id": served.model_id,
        "instance_id": instance_id,
        "features": dict(zip(served.feature_names, x.tolist(), strict=True)),
        "outputs": [
            {
                "output": names[j],
                "base_value": float(result.base_values[j]),
                "prediction": float(result.prediction[0, j]),
                "shap": dict(
                    zip(served.feature_names, result.values[0, :, j].tolist(), strict=True)
                ),
            }
            for j in wanted
        ],
    }


@router.post("/models/{model_id}/explanations", response_model=InstanceExplanationOut)
def explain_features(
    model_id: RowId, body: ExplainRequest, models: ModelsDep, output: Output = None
):
    """SHAP values of a posted feature vector, per output."""
    served = models.get(model_id)
    return _explain(served, served.matrix([body.features])[0], output, None)


@router.get(
    "/models/{model_id}/explanations/instances/{instance_id}",
    response_model=InstanceExplanationOut,
)
def explain_instance(
    model_id: RowId,
    instance_id: RowId,
    session: SessionDep,
    models: ModelsDep,
    output: Output = None,
):
    """SHAP values of a stored instance, per output; its dataset must have the model's features."""
    served = models.get(model_id)
    instance = get_row(session, Instance, instance_id, "instance")
    dataset = session.get(Dataset, instance.dataset_id)
    if tuple(dataset.feature_names) != served.feature_names:
        raise Unprocessable(
            f"instance {instance_id} has the features {dataset.feature_names}; "
            f"model {model_id} takes {list(served.feature_names)}"
        )
    return _explain(served, features_of(instance), output, instance_id)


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
    query = select(Explanation).where(
        Explanation.model_id == model_id, Explanation.instance_id.is_(None)
    )
    if output is not None:
        query = query.where(Explanation.target == output)
    result = page(
        session, query.order_by(Explanation.id), paging, lambda row: _summary(row, beeswarm)
    )
    if output is not None and not result["total"]:
        raise NotFound(f"model {model_id} has no global explanation of {output!r}")
    return result


def _summary(row: Explanation, beeswarm: bool) -> dict:
    payload = dict(row.payload)
    if not beeswarm:
        payload["beeswarm"] = None
    return {"output": row.target, **payload}
