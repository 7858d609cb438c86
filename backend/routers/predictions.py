"""Approximate NMPC predictions (plans, hulls, continuous-time certificate) and KPI forecasts."""

from __future__ import annotations

import numpy as np
import orjson
from exampc.backend.deps import ModelsDep, RowId, SettingsDep
from exampc.backend.errors import Unprocessable
from exampc.backend.routing import Route
from exampc.backend.schemas.models import (
    ForecastOut,
    ForecastRequest,
    LookaheadOut,
    LookaheadRequest,
    PredictionOut,
    PredictionRequest,
)
from exampc.backend.served import Served, compute
from fastapi import APIRouter, Response

from exampc.hull import envelope, region_times
from exampc.learning.monitor import lookahead_features, rolled_forecast
from exampc.logformat import moved_features

router = APIRouter(tags=["predictions"], route_class=Route)
JSON = "application/json"


async def _served(models, model_id: int, target: str) -> Served:
    served = await models.aget(model_id)
    if served.kind == "domain" or served.target != target:
        other = "forecasts" if target == "trajectory" else "predictions"
        raise Unprocessable(
            f"model {model_id} is a {served.kind} model; it does not answer this (try {other})"
        )
    return served


def _check_size(settings, instances: int, times: int) -> None:
    """422 for a request asking more instances x times than `max_instance_times`."""
    asked, cap = instances * times, settings.max_instance_times
    if asked > cap:
        raise Unprocessable(
            f"{instances} instances x {times} times = {asked} values; one request may ask "
            f"for at most {cap} (EXAMPC_MAX_INSTANCE_TIMES): send fewer per request"
        )


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


@router.post("/models/{model_id}/predictions", response_model=PredictionOut)
async def predict_plans(
    model_id: RowId, body: PredictionRequest, models: ModelsDep, settings: SettingsDep
):
    """The approximate NMPC's OL plan for each feature vector: coefficients, the plan decoded
    at the requested times, each variable's hull envelope, and which bounds the hulls prove.
    At most `max_instance_times` instances x times per request (422 beyond)."""
    times = len(body.times) if body.times is not None else body.points
    _check_size(settings, len(body.instances), times)
    served = await _served(models, model_id, "trajectory")
    payload = await compute(lambda: _plans(served, body), len(body.instances))
    # written straight from the arrays: validating the nested lists against PredictionOut
    # and serializing them took a tenth of the request; the tests and the schemathesis run
    # hold the answer to the schema
    return Response(orjson.dumps(payload, option=orjson.OPT_SERIALIZE_NUMPY), media_type=JSON)


def _plans(served: Served, body: PredictionRequest) -> dict:
    layout, variables = served.layout, served.variables
    X = served.matrix(body.instances)
    coefs = served.predict(X).reshape(len(X), len(variables), layout.n_sections, -1)
    times = (
        np.asarray(body.times)
        if body.times is not None
        else np.linspace(0.0, layout.horizon, body.points)
    )
    plans = served.decode(coefs, times)  # (n, V, T); LayoutError (422) for times off the horizon
    lo_env, hi_env = envelope(layout, coefs)  # (n, V, S, K)
    lower, upper = served.bound_arrays()
    # what hull.certify proves, from the envelope already at hand
    inside = (lo_env >= lower[:, None, None]) & (hi_env <= upper[:, None, None])
    proven = inside.all(axis=(-2, -1))  # (n, V)
    bounded = [
        v for v, lo, hi in zip(variables, lower, upper, strict=True) if np.isfinite([lo, hi]).any()
    ]
    in_domain, ratio = served.in_domain(X)
    warm = served.warm_starts(body.instances)
    predictions = []
    for i in range(len(X)):
        certified = {v: bool(proven[i, j]) for j, v in enumerate(variables) if v in bounded}
        predictions.append(
            {
                "coefs": {v: coefs[i, j] for j, v in enumerate(variables)},
                "trajectories": {v: plans[i, j] for j, v in enumerate(variables)},
                "envelope": {
                    v: {"lower": lo_env[i, j], "upper": hi_env[i, j]}
                    for j, v in enumerate(variables)
                },
                "certified": certified,
                "not_certified": [v for v, ok in certified.items() if not ok],
                "in_domain": bool(in_domain[i]),
                "domain_ratio": _finite(ratio[i]),
                "warm_start": warm[i],
            }
        )
    return {
        "model_id": served.model_id,
        "kind": served.kind,
        "times": times,
        "region_times": region_times(layout),
        "bounds": {
            v: [_finite(lo), _finite(hi)] for v, lo, hi in zip(variables, lower, upper, strict=True)
        },
        "predictions": predictions,
    }


@router.post("/models/{model_id}/forecasts", response_model=ForecastOut)
async def forecast_kpis(model_id: RowId, body: ForecastRequest, models: ModelsDep):
    """A KPI monitor's forecast for each feature vector, before the NMPC solves."""
    served = await _served(models, model_id, "kpi")
    return await compute(lambda: _forecasts(served, body), len(body.instances))


def _forecasts(served: Served, body: ForecastRequest) -> dict:
    model = served.estimator
    chance = getattr(model, "over_budget_", None)
    return {
        "model_id": served.model_id,
        "kind": served.kind,
        "budget": None if chance is None else chance.budget_,
        "rejected": served.meta.get("metrics", {}).get("rejection"),
        "forecasts": served.forecasts(served.matrix(body.instances)),
    }


@router.post("/models/{model_id}/lookahead", response_model=LookaheadOut)
async def lookahead(
    model_id: RowId, body: LookaheadRequest, models: ModelsDep, settings: SettingsDep
):
    """A KPI monitor's forecasts of the coming seconds: fed the features the NMPC would see
    along the approximate NMPC's plan (states moved with the plan, scenario parameters held).
    At most `max_instance_times` instances x times per request (422 beyond)."""
    _check_size(settings, len(body.instances), len(body.times))
    monitor = await _served(models, model_id, "kpi")
    approx = await _served(models, body.approx_id, "trajectory")
    previous = monitor.previous_kpis(approx.feature_names)
    if previous is None:
        raise Unprocessable(
            f"model {model_id} takes {list(monitor.feature_names)} but the approximate NMPC "
            f"{body.approx_id} takes {list(approx.feature_names)}; lookahead needs the same, "
            "or those followed by the previous step's KPIs (prev_kpi_*)"
        )
    horizon = approx.layout.horizon
    times = np.asarray(body.times)
    if (times <= 0).any() or (times > horizon).any() or (np.diff(times) <= 0).any():
        raise Unprocessable(
            f"times ahead must increase within (0, {horizon:g}] s, the approximate NMPC's "
            f"horizon; got {body.times}"
        )
    return await compute(
        lambda: _lookahead(monitor, approx, body, times, previous), len(body.instances)
    )


def _lookahead(monitor: Served, approx: Served, body: LookaheadRequest, times, previous) -> dict:
    """previous: the KPIs the monitor takes from the step before (`Served.previous_kpis`),
    which the instances carry as prev_kpi_* (the last measured ones)."""
    names, variables = approx.feature_names, approx.variables
    moved = moved_features(names, variables)
    X = monitor.matrix(body.instances)
    base = X[:, : len(names)]
    coefs = approx.predict(base).reshape(len(X), len(variables), approx.layout.n_sections, -1)
    ahead = lookahead_features(base, coefs, approx.layout, variables, names, moved, times)
    n, L, F = ahead.shape
    if previous:
        Y, fed = rolled_forecast(
            monitor.predict, ahead, X[:, len(names) :], previous, monitor.output_names
        )
        flat = fed.reshape(n * L, -1)
    else:
        flat = ahead.reshape(n * L, F)
        Y = monitor.predict(flat).reshape(n, L, -1)
    in_domain, ratio = (a.reshape(n, L) for a in monitor.in_domain(flat))
    columns = {f: names.index(f) for f in moved}
    return {
        "model_id": monitor.model_id,
        "approx_id": approx.model_id,
        "times": times.tolist(),
        "moved": moved,
        "lookaheads": [
            {
                "kpis": {k: Y[i, :, j].tolist() for j, k in enumerate(monitor.output_names)},
                "features": {f: ahead[i, :, c].tolist() for f, c in columns.items()},
                "in_domain": in_domain[i].tolist(),
                "domain_ratio": [_finite(r) for r in ratio[i]],
            }
            for i in range(n)
        ],
    }
