"""Job kind `train`: a stored dataset, a target and an algorithm -> stored models.

params: `TrainParams` (what `POST /api/v1/models` sends). Each trained model is
one part of the job (symbolic: one per KPI), stored in one transaction with what
explains it: the global SHAP summary of a forest per output, the Pareto front of a
formula. The in-domain indicator of the training runs is a model row of kind
`domain`, named by `params["domain_id"]`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

from exampc.store.models import Explanation, Formula, Model
from exampc.store.repository import read_dataset
from exampc.workers.jobs import JobContext, job_kind, job_params
from sqlalchemy.orm import Session

from exampc.learning import DEFAULT_EPOCHS, DEFAULT_TREES
from exampc.learning.explain import explain
from exampc.learning.forest import Forest
from exampc.learning.monitor import DomainIndicator
from exampc.learning.serialize import dump_model, json_safe
from exampc.learning.symbolic import SymbolicRegressor
from exampc.learning.train import TrainResult, train

EXPLAINED_INSTANCES = 200  # test instances behind a global SHAP summary and its beeswarm


@dataclass(frozen=True)
class TrainParams:
    """dataset_id: what to learn from. target: trajectory | kpi; algo: one of
    `exampc.learning.ALGOS`. kpis: KPI names without kpi_ (None: the defaults). seed:
    of the split by run and the model. trees: of a forest; epochs: of a net.
    previous_kpis, budget (s): of a KPI monitor; previous_plan: of an approximate NMPC (see
    `exampc.learning.train.train`).
    demo: the demo seed's name of this training (None: not the demo's).
    """

    dataset_id: int
    target: str
    algo: str
    kpis: list[str] | None = None
    seed: int = 0
    trees: int = DEFAULT_TREES
    epochs: int = DEFAULT_EPOCHS
    previous_kpis: bool = False
    budget: float | None = None
    previous_plan: bool = False
    demo: str | None = None

    @classmethod
    def from_dict(cls, params: dict[str, Any]) -> TrainParams:
        return job_params(cls, params, "train")


def model_kind(target: str, algo: str) -> str:
    """approx_forest, approx_net_mse, approx_net_resafe, monitor_forest, monitor_symbolic."""
    role = "approx" if target == "trajectory" else "monitor"
    return f"{role}_{algo.replace('-', '_')}"


@job_kind("train")
def train_job(ctx: JobContext) -> dict:
    p = TrainParams.from_dict(ctx.params)
    with ctx.store.read() as session:
        log = read_dataset(session, p.dataset_id)
    kpis = p.kpis or None
    if p.algo == "symbolic":
        kpis = kpis or [k for k in ("cost", "solve_time") if k in log.kpis]
        groups = [[k] for k in kpis]  # a formula per KPI
    else:
        groups = [kpis]
    ctx.set_total(len(groups))
    done = ctx.done_parts()
    for part, group in enumerate(groups):
        if part in done:
            continue
        result = train(
            log,
            p.target,
            p.algo,
            group,
            p.seed,
            p.epochs,
            p.trees,
            previous_kpis=p.previous_kpis,
            budget=p.budget,
            previous_plan=p.previous_plan,
        )
        # Computed before the write: inside it, the SHAP values held SQLite's write lock for
        # over its 30 s busy timeout, and `exampc up` following the demo seed died of it.
        prepared = _prepared(result, domain="domain_id" not in ctx.result())
        ctx.record_part(part, functools.partial(_store, ctx=ctx, result=result, prepared=prepared))
    return ctx.result()


def _prepared(result: TrainResult, domain: bool) -> dict:
    """What a trained model's write needs that takes time to compute: the domain indicator
    (when the job has none yet) and, of a forest, its global explanations."""
    out = {}
    if domain:
        train_part = result.split.train
        out["domain"] = DomainIndicator().fit(train_part.X, groups=train_part.run)
    if isinstance(result.model, Forest):
        out["explanations"] = _global_explanations(result)
    return out


def _store(session: Session, job_result: dict, *, ctx, result: TrainResult, prepared: dict) -> dict:
    """Write one trained model (and the domain indicator, once per job); returns the part."""
    p, meta = ctx.params, result.metadata
    if "domain_id" not in job_result:
        domain = prepared["domain"]
        job_result["domain_id"] = _add_model(
            session,
            ctx,
            "domain",
            f"domain of job {ctx.job_id}",
            {"feature_names": meta["feature_names"]},
            {"threshold": domain.threshold_},
            dump_model(domain, {"target": "domain", "feature_names": meta["feature_names"]}),
        )
    kind = model_kind(p["target"], p["algo"])
    outputs = "+".join(meta["output_names"]) if p["target"] == "kpi" else p["target"]
    if p.get("previous_plan"):
        outputs += " warm-started from the previous plan"
    if p.get("previous_kpis"):
        outputs += " from the previous step's KPIs"
    params = {**p, **{k: meta[k] for k in ("feature_names", "output_names", "runs")}}
    params["domain_id"] = job_result["domain_id"]
    model_id = _add_model(
        session,
        ctx,
        kind,
        f"{p['algo']} {outputs} of dataset {p['dataset_id']}",
        params,
        {"test": result.metrics, "baseline": result.baseline},
        dump_model(result.model, meta),
    )
    for output, payload in prepared.get("explanations", ()):
        session.add(
            Explanation(model_id=model_id, instance_id=None, target=output, payload=payload)
        )
    if isinstance(result.model, SymbolicRegressor):
        _add_formulas(session, model_id, result)
    job_result["model_ids"] = [*job_result.get("model_ids", []), model_id]
    return {"model_id": model_id}


def _add_model(session, ctx, kind, name, params, metrics, artifact) -> int:
    row = Model(
        dataset_id=ctx.params["dataset_id"],
        job_id=ctx.job_id,
        kind=kind,
        name=name,
        params=json_safe(params),
        metrics=json_safe(metrics),
        artifact=artifact,
    )
    session.add(row)
    session.flush()
    return row.id


def _global_explanations(result: TrainResult) -> list[tuple[str, dict]]:
    """Mean |SHAP| per feature of every output on the test runs, with the beeswarm values."""
    test, meta = result.split.test, result.metadata
    shap = explain(
        result.model,
        test.X,
        meta["feature_names"],
        meta["output_names"],
        max_instances=EXPLAINED_INSTANCES,
    )
    out = []
    for output in shap.output_names:
        j = shap.output_index(output)
        share = shap.share(output)
        payload = {
            "base_value": float(shap.base_values[j]),
            "instances": len(shap.data),
            "importance": [
                {"feature": f, "mean_abs_shap": value, "share": share[f]}
                for f, value in shap.importance(output)
            ],
            "feature_names": list(shap.feature_names),
            "space": "log" if output in shap.log_outputs else "units",
            "beeswarm": {k: v.tolist() for k, v in shap.beeswarm(output).items()},
        }
        out.append((output, payload))
    return out


def _add_formulas(session: Session, model_id: int, result: TrainResult) -> None:
    """The Pareto front, simplest first, with validation MSEs; the chosen formula carries its
    test RMSE and whether it is rejected (no better than the training mean on validation)."""
    model, kpi = result.model, result.metadata["output_names"][0]
    test_rmse = result.metrics["rmse"].get(kpi)
    for formula in model.pareto_:
        chosen = formula is model.formula_
        metrics = {"loss": formula.loss, "latex": formula.latex, "chosen": chosen}
        metrics["validation_mse"] = formula.validation_mse
        if chosen:
            metrics["test_rmse"] = test_rmse
            metrics["rejected"] = model.rejected_
        session.add(
            Formula(
                model_id=model_id,
                kpi=kpi,
                expression=str(formula.expression),
                complexity=formula.complexity,
                metrics=json_safe(metrics),
            )
        )
