"""Approximate NMPC predictions (plans, hulls, continuous-time certificate) and KPI forecasts."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter

from backend.deps import ModelsDep, RowId
from backend.errors import Unprocessable
from backend.schemas.models import ForecastOut, ForecastRequest, PredictionOut, PredictionRequest
from backend.served import Served
from exampc.hull import certify, envelope, region_times
from exampc.spline import decode

router = APIRouter(tags=["predictions"])


def _served(models, model_id: int, target: str) -> Served:
    served = models.get(model_id)
    if served.kind == "domain" or served.target != target:
        other = "forecasts" if target == "trajectory" else "predictions"
        raise Unprocessable(
            f"model {model_id} is a {served.kind} model; it does not answer this (try {other})"
        )
    return served


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


@router.post("/models/{model_id}/predictions", response_model=PredictionOut)
def predict_plans(model_id: RowId, body: PredictionRequest, models: ModelsDep):
    """The approximate NMPC's OL plan for each feature vector: coefficients, the plan decoded
    at the requested times, each variable's hull envelope, and which bounds the hulls prove."""
    served = _served(models, model_id, "trajectory")
    layout, variables = served.layout, served.variables
    X = served.matrix(body.instances)
    coefs = served.predict(X).reshape(len(X), len(variables), layout.n_sections, -1)
    times = (
        np.asarray(body.times)
        if body.times is not None
        else np.linspace(0.0, layout.horizon, body.points)
    )
    plans = decode(layout, coefs, times)  # (n, V, T); LayoutError (422) for times off the horizon
    lo_env, hi_env = envelope(layout, coefs)  # (n, V, S, K)
    lower, upper = served.bound_arrays()
    proven = certify(layout, coefs, lower, upper)  # (n, V)
    bounded = [
        v for v, lo, hi in zip(variables, lower, upper, strict=True) if np.isfinite([lo, hi]).any()
    ]
    in_domain, ratio = served.in_domain(X)
    predictions = []
    for i in range(len(X)):
        certified = {v: bool(proven[i, j]) for j, v in enumerate(variables) if v in bounded}
        predictions.append(
            {
                "coefs": {v: coefs[i, j].tolist() for j, v in enumerate(variables)},
                "trajectories": {v: plans[i, j].tolist() for j, v in enumerate(variables)},
                "envelope": {
                    v: {"lower": lo_env[i, j].tolist(), "upper": hi_env[i, j].tolist()}
                    for j, v in enumerate(variables)
                },
                "certified": certified,
                "not_certified": [v for v, ok in certified.items() if not ok],
                "in_domain": bool(in_domain[i]),
                "domain_ratio": _finite(ratio[i]),
            }
        )
    return {
        "model_id": model_id,
        "kind": served.kind,
        "times": times.tolist(),
        "region_times": region_times(layout).tolist(),
        "bounds": {
            v: [_finite(lo), _finite(hi)] for v, lo, hi in zip(variables, lower, upper, strict=True)
        },
        "predictions": predictions,
    }


@router.post("/models/{model_id}/forecasts", response_model=ForecastOut)
def forecast_kpis(model_id: RowId, body: ForecastRequest, models: ModelsDep):
    """A KPI monitor's forecast for each feature vector, before the NMPC solves."""
    served = _served(models, model_id, "kpi")
    X = served.matrix(body.instances)
    Y = served.predict(X)
    in_domain, ratio = served.in_domain(X)
    names = served.output_names
    return {
        "model_id": model_id,
        "kind": served.kind,
        "forecasts": [
            {
                "kpis": dict(zip(names, Y[i].tolist(), strict=True)),
                "in_domain": bool(in_domain[i]),
                "domain_ratio": _finite(ratio[i]),
            }
            for i in range(len(X))
        ],
    }
