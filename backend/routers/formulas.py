"""Formulas of the KPI monitors (the Pareto front of symbolic regression) and their
operating region: where a KPI stays within a budget over one or two features."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from exampc.backend.deps import PageDep, RowId, SessionDep
from exampc.backend.errors import Unprocessable
from exampc.backend.queries import get_row, page
from exampc.backend.routing import Route
from exampc.backend.schemas.common import Page
from exampc.backend.schemas.models import FormulaOut, RegionOut, RegionRequest
from exampc.store.models import Formula, Model
from fastapi import APIRouter, Query
from sqlalchemy import select

from exampc.learning.region import operating_region
from exampc.learning.symbolic import formula_function, parse_formula

router = APIRouter(tags=["formulas"], route_class=Route)


def formula_values(row: Formula) -> dict:
    metrics = row.metrics or {}
    return {
        "id": row.id,
        "model_id": row.model_id,
        "kpi": row.kpi,
        "expression": row.expression,
        "latex": metrics.get("latex", ""),
        "complexity": row.complexity,
        "loss": metrics.get("loss"),
        "chosen": bool(metrics.get("chosen", False)),
        "test_rmse": metrics.get("test_rmse"),
        "validation_mse": metrics.get("validation_mse"),
        "rejected": bool(metrics.get("rejected", False)),
    }


@router.get("/formulas", response_model=Page[FormulaOut])
def list_formulas(
    session: SessionDep,
    paging: PageDep,
    model_id: Annotated[int | None, Query(ge=1, le=2**62)] = None,
    kpi: Annotated[str | None, Query(max_length=100)] = None,
):
    """Formulas by model and KPI, each front from the simplest formula to the most complex."""
    query = select(Formula)
    if model_id is not None:
        query = query.where(Formula.model_id == model_id)
    if kpi is not None:
        query = query.where(Formula.kpi == kpi)
    query = query.order_by(Formula.model_id, Formula.complexity, Formula.id)
    return page(session, query, paging, formula_values)


@router.get("/formulas/{formula_id}", response_model=FormulaOut)
def read_formula(formula_id: RowId, session: SessionDep):
    return formula_values(get_row(session, Formula, formula_id, "formula"))


@router.post("/formulas/{formula_id}/region", response_model=RegionOut)
def formula_region(formula_id: RowId, body: RegionRequest, session: SessionDep):
    """Grid the chosen features over their ranges, others held: where is kpi <= budget?"""
    formula = get_row(session, Formula, formula_id, "formula")
    model = session.get(Model, formula.model_id)
    names = tuple(model.params["feature_names"])
    for feature, (low, high) in body.ranges.items():
        if not low < high:
            raise Unprocessable(f"range of {feature!r} needs low < high, got [{low}, {high}]")
    # The expression was written by the service's own training job, never by a user.
    expression = parse_formula(formula.expression, names)
    # served inside the training range (models trained before it was kept: unclipped)
    trained = ((model.metrics or {}).get("test") or {}).get("feature_range")
    lower = upper = None
    if trained is not None:
        lower, upper = (np.array([trained[n][i] for n in names]) for i in (0, 1))
    predict = formula_function(expression, names, lower, upper)

    try:
        region = operating_region(
            predict, names, body.budget, body.ranges, body.held, body.points, lower, upper
        )
    except ValueError as exc:
        raise Unprocessable(str(exc)) from None
    if not all(np.isfinite(axis).all() for axis in region.axes.values()):
        raise Unprocessable("the ranges are too wide to grid in floating point")
    return {
        "formula_id": formula_id,
        "kpi": formula.kpi,
        "budget": region.budget,
        "axes": {f: axis.tolist() for f, axis in region.axes.items()},
        "kpi_values": np.where(np.isfinite(region.kpi), region.kpi, None).tolist(),  # JSON: no NaN
        "within": region.within.tolist(),
        "fraction_within": region.fraction_within,
        "held": region.held,
        "out_of_domain": region.out_of_domain.tolist(),
        "rejected": bool((formula.metrics or {}).get("rejected", False)),
    }
