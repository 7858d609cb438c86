"""The monitor in the loop: what the service expects of a live run's next solve, and the
alerts it raises, from the run's KPI monitor and approximate NMPC.

The next solve will see the last features with the NMPC's states moved along the last
plan by one control period (scenario parameters held); the monitor forecasts it from
those. Each instance appended is also checked against the forecast its own features give.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from typing import Any
from uuid import uuid4

import httpx
import numpy as np
from exampc.backend.errors import ApiError, Unprocessable
from exampc.backend.served import Lru, ModelCache, Served
from exampc.store.db import Store
from exampc.store.models import Dataset, Model, Run
from exampc.store.repository import LiveRows, StoreError, control_period, kpis_at, newest_model
from sqlalchemy.orm import Session

from exampc.learning.monitor import (
    PREVIOUS_PREFIX,
    lookahead_features,
    over_budget_probability,
    previous_kpi_inputs,
)
from exampc.logformat import KPI_PREFIX, ClosedLoopLog, moved_features

log = logging.getLogger("exampc.api")

FAR_RMSE = 3.0  # a measured KPI this many of the monitor's test RMSEs from its forecast is far
OVER_BUDGET = 0.5  # probability of a solve over budget that is a predicted deadline miss
WEBHOOK_TIMEOUT_S = 5.0
MONITOR_KIND, APPROX_KIND = "monitor_forest", "approx_forest"  # the defaults of a live run


@dataclass(frozen=True)
class Watch:
    """How a live run is watched (kept as the run's options). monitor_id, approx_id: models
    (None: no forecast, no plan). budget, period: solve-time budget and control period (s).
    tolerance: KPI -> the largest |measured - forecast| not alerted, in the KPI's units."""

    monitor_id: int | None = None
    approx_id: int | None = None
    budget: float | None = None
    period: float | None = None
    tolerance: dict[str, float] = field(default_factory=dict)
    webhook_url: str | None = None

    @classmethod
    def of(cls, options: dict[str, Any] | None) -> Watch:
        return cls(**(options or {}))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def new_label() -> str:
    return f"live-{uuid4().hex[:12]}"


def watch_for(session: Session, dataset: Dataset, request) -> Watch:
    """The Watch of a run opened on dataset with a LiveRunRequest: the models asked for (or
    the newest forests trained on the dataset), each checked to take the dataset's features."""
    monitor = _model(session, dataset, request.monitor_id, MONITOR_KIND, "monitor_")
    approx = _model(session, dataset, request.approx_id, APPROX_KIND, "approx_")
    period = control_period(session, dataset)
    tolerance = {}
    if monitor is not None:
        rmse = (monitor.metrics.get("test") or {}).get("rmse") or {}
        tolerance = {k.removeprefix(KPI_PREFIX): FAR_RMSE * float(v) for k, v in rmse.items()}
    return Watch(
        monitor_id=None if monitor is None else monitor.id,
        approx_id=None if approx is None else approx.id,
        budget=request.budget or period,
        period=period,
        tolerance=tolerance,
        webhook_url=None if request.webhook_url is None else str(request.webhook_url),
    )


def _model(session, dataset: Dataset, model_id, default_kind: str, prefix: str) -> Model | None:
    if model_id is None:
        return newest_model(session, dataset.id, default_kind)
    model = session.get(Model, model_id)
    if model is None:
        raise StoreError(f"model {model_id} does not exist")
    if not model.kind.startswith(prefix):
        raise Unprocessable(f"model {model_id} is a {model.kind} model, not a {prefix}* one")
    takes = list((model.params or {}).get("feature_names") or [])
    previous = previous_kpi_inputs(takes, dataset.feature_names)
    if previous is None or (previous and prefix != "monitor_"):
        raise Unprocessable(
            f"model {model_id} takes {takes}; dataset {dataset.id} has {dataset.feature_names}"
        )
    lacking = [k for k in previous if k not in dataset.kpi_names]
    if lacking:
        raise Unprocessable(
            f"model {model_id} takes the previous step's kpi_{lacking[0]}; dataset "
            f"{dataset.id} has the KPIs {list(dataset.kpi_names)}"
        )
    return model


@dataclass(frozen=True)
class Watched:
    """A live run as its appends need it: its dataset's row reader, and its watch.
    last: the seq and KPIs of the last row this process appended ({} before any), for a
    monitor that takes the previous step's KPIs."""

    rows: LiveRows
    run_id: int
    watch: Watch
    last: dict[str, Any] = field(default_factory=dict)

    def remember(self, first_seq: int, rows: ClosedLoopLog) -> None:
        """Keep the KPIs of the last of rows (sequence numbers first_seq, ...)."""
        if len(rows):
            kpis = {k: float(v[-1]) for k, v in rows.kpis.items()}
            self.last.update(seq=first_seq + len(rows) - 1, kpis=kpis)


class LiveRuns:
    """Per live run, what every append reuses (a run's dataset and options never change)."""

    def __init__(self, store: Store, models: ModelCache, size: int = 256):
        self.store, self.models = store, models
        self._runs = Lru(size)

    def ready(self, dataset_id: int, run_id: int, with_plan: bool) -> bool:
        """Whether the run and the models its append needs are loaded (no store read)."""
        watched = self._runs.get((dataset_id, run_id))
        if watched is None:
            return False
        needed = [watched.watch.monitor_id, watched.watch.approx_id if with_plan else None]
        return all(self.models.cached(m) is not None for m in needed if m is not None)

    def get(self, dataset_id: int, run_id: int) -> Watched:
        return self._runs.get_or_make((dataset_id, run_id), lambda: self._load(dataset_id, run_id))

    def _load(self, dataset_id: int, run_id: int) -> Watched:
        with self.store.read() as session:
            run = session.get(Run, run_id)
            if run is None or run.dataset_id != dataset_id:
                raise StoreError(f"run {run_id} of dataset {dataset_id} does not exist")
            rows = LiveRows(session.get(Dataset, dataset_id))
            return Watched(rows, run_id, Watch.of(run.options))

    def kpis_before(self, watched: Watched, first_seq: int) -> dict[str, float] | None:
        """The KPIs of the run's step before first_seq (None for its first step, or when the
        store holds none): kept from this process's last append, else read from the store."""
        if first_seq == 0:
            return None
        if watched.last.get("seq") == first_seq - 1:
            return watched.last["kpis"]
        with self.store.read() as session:
            values = kpis_at(session, watched.run_id, first_seq - 1)
        if values is None:
            return None
        return dict(zip(watched.rows.kpi_names, values.tolist(), strict=True))

    def served(self, model_id: int | None) -> Served | None:
        """A model of a watch, or None when it is gone (the instances are stored all the same)."""
        if model_id is None:
            return None
        try:
            return self.models.get(model_id)
        except ApiError as exc:
            log.warning("live run model %s unavailable: %s", model_id, exc.message)
            return None


def expect(
    watch: Watch,
    monitor: Served | None,
    approx: Served | None,
    rows: ClosedLoopLog,
    first_seq: int,
    before: dict[str, float] | None = None,
) -> tuple[dict, list[dict]]:
    """What is expected of the solve after rows (an ExpectedOut; the plan when approx is
    given) and the alerts rows raise ({step, t, kind, message, detail}).

    A monitor that takes the previous step's KPIs (`prev_kpi_*`) gets each row's
    predecessor's, the next solve the last row's; the first row gets before (the KPIs of
    the step before the rows), its training fill on a run's first step (first_seq 0), and
    no forecast, so no alert, when neither is known."""
    names, variables = rows.feature_names, rows.variables
    moved = moved_features(names, variables) if rows.coefs is not None and watch.period else {}
    x_next = rows.features[-1:]
    if moved:
        plan = rows.coefs[-1:]
        x_next = lookahead_features(
            x_next, plan, rows.layout, variables, names, moved, [watch.period]
        )[:, 0]
    seq = first_seq + len(rows)
    t_next = float(rows.t[-1] + watch.period) if watch.period else None
    expected = {
        "seq": seq,
        "t": t_next,
        "monitor_id": None if monitor is None else monitor.model_id,
        "approx_id": None if approx is None else approx.model_id,
        "kpis": None,
        "budget": watch.budget,
        "over_budget_probability": None,
        "probability_budget": None,
        "in_domain": None,
        "domain_ratio": None,
        "moved": sorted(moved),
        "plan": None,
    }
    alerts: list[dict] = []
    X = np.vstack([rows.features, x_next])
    if monitor is not None:
        X = _with_previous_kpis(monitor, rows, first_seq, before, X)
    forecast = _forecast(monitor, X)
    if forecast is not None:
        kpis = [o.removeprefix(KPI_PREFIX) for o in monitor.output_names]
        alerts += _far(watch, rows, first_seq, kpis, forecast[:-1])
        expected["kpis"] = dict(zip(kpis, forecast[-1].tolist(), strict=True))
        in_domain, ratio = monitor.in_domain(X[-1:])
        if not np.isnan(ratio[0]):  # NaN: the monitor has no domain indicator
            expected["in_domain"] = bool(in_domain[0])
            expected["domain_ratio"] = float(ratio[0]) if np.isfinite(ratio[0]) else None
        chance = _over_budget(monitor, X[-1:])
        if chance is not None:
            expected["over_budget_probability"], expected["probability_budget"] = chance
        alerts += _ahead(expected, t_next if t_next is not None else float(rows.t[-1]))
    if approx is not None:
        coefs = approx.predict(x_next).reshape(len(approx.variables), approx.layout.n_sections, -1)
        expected["plan"] = {v: coefs[j].tolist() for j, v in enumerate(approx.variables)}
    return expected, alerts


def takes_previous(monitor: Served | None) -> bool:
    """Whether a monitor takes the previous step's KPIs (`prev_kpi_*` features)."""
    return monitor is not None and any(n.startswith(PREVIOUS_PREFIX) for n in monitor.feature_names)


def _with_previous_kpis(
    monitor: Served, rows: ClosedLoopLog, first_seq: int, before, X: np.ndarray
) -> np.ndarray:
    """X (the rows' features, then the next solve's) with the previous-step KPIs the monitor
    takes (see `expect`); X itself when it takes none. A row whose are unknown is NaN."""
    if not takes_previous(monitor):
        return X
    first = None if first_seq == 0 else (before if before is not None else {})
    measured = [{k: float(v[i]) for k, v in rows.kpis.items()} for i in range(len(rows))]
    return monitor.with_previous_kpis(X, [first, *measured], rows.feature_names)


def _over_budget(monitor: Served, X: np.ndarray) -> tuple[float, float] | None:
    """The chance that the solve of X[0] misses the monitor's own budget, and that budget (s),
    from the monitor's over-budget classifier; None where it has none."""
    p = over_budget_probability(monitor.estimator, X)
    if p is None or not np.isfinite(p[0]):
        return None
    return float(p[0]), float(monitor.estimator.over_budget_.budget_)


def _forecast(monitor: Served | None, X: np.ndarray) -> np.ndarray | None:
    """The monitor's KPIs for X, or None without one or when it gives no finite forecast
    (the instances are stored all the same; the answer says no forecast)."""
    if monitor is None:
        return None
    known = np.isfinite(X).all(axis=1)  # a row without its previous step's KPIs: no forecast
    try:
        if known.all():
            return monitor.predict(X)
        out = np.full((len(X), len(monitor.output_names)), np.nan)
        out[known] = monitor.predict(X[known])
        return out
    except ApiError as exc:
        log.info("live forecast of model %s refused: %s", monitor.model_id, exc.message)
        return None


def _far(watch: Watch, rows: ClosedLoopLog, first_seq: int, kpis, forecast) -> list[dict]:
    """kpi_far alerts, one per instance: the measured KPIs further from the forecast of the
    instance's own features than the watch's tolerance."""
    checked = [
        (j, k, watch.tolerance[k])
        for j, k in enumerate(kpis)
        if k in watch.tolerance and k in rows.kpis
    ]
    alerts = []
    for i in range(len(rows)):
        far = {
            k: {
                "measured": float(rows.kpis[k][i]),
                "forecast": float(forecast[i, j]),
                "tolerance": tol,
            }
            for j, k, tol in checked
            if abs(rows.kpis[k][i] - forecast[i, j]) > tol
        }
        if far:
            said = ", ".join(
                f"{k} {v['measured']:.4g} (forecast {v['forecast']:.4g})" for k, v in far.items()
            )
            alerts.append(
                {
                    "step": first_seq + i,
                    "t": float(rows.t[i]),
                    "kind": "kpi_far",
                    "message": f"far from the forecast (over {FAR_RMSE:g} test RMSE): {said}",
                    "detail": far,
                }
            )
    return alerts


def _ahead(expected: dict, t: float) -> list[dict]:
    """deadline and out_of_domain alerts on the next solve."""
    alerts, seq, budget = [], expected["seq"], expected["budget"]
    solve_time = (expected["kpis"] or {}).get("solve_time")
    p = expected["over_budget_probability"]
    forecast_late = budget is not None and solve_time is not None and solve_time > budget
    if forecast_late or (p is not None and p >= OVER_BUDGET):
        took = f", {1000 * solve_time:.3g} ms" if solve_time is not None else ""
        chance = ""
        if p is not None:
            chance = f", probability {p:.2f} of over {1000 * expected['probability_budget']:.3g} ms"
        alerts.append(
            {
                "step": seq,
                "t": t,
                "kind": "deadline",
                "message": f"the next solve is forecast over its budget of "
                f"{1000 * (budget or expected['probability_budget']):.3g} ms{took}{chance}",
                "detail": {
                    "solve_time": solve_time,
                    "budget": budget,
                    "probability": p,
                    "probability_budget": expected["probability_budget"],
                },
            }
        )
    if expected["in_domain"] is False:
        alerts.append(
            {
                "step": seq,
                "t": t,
                "kind": "out_of_domain",
                "message": "the next solve's features are outside the monitor's training "
                f"domain ({expected['domain_ratio'] or float('inf'):.2f} x its distance "
                "threshold): its forecast is not to be trusted",
                "detail": {"domain_ratio": expected["domain_ratio"]},
            }
        )
    return alerts


def post_alerts(url: str, payload: dict) -> None:
    """POST alerts to a run's webhook; a webhook that fails is logged, never retried."""
    try:
        httpx.post(url, json=payload, timeout=WEBHOOK_TIMEOUT_S).raise_for_status()
    except httpx.HTTPError as exc:
        log.warning("webhook %s failed: %s", url, exc)
