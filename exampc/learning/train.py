"""One training: a log, a target and an algorithm in; a fitted model, its test metrics out.

What `exampc train` and a training job both run. Split by run, fit on the
training runs (the nets keep their best validation epoch), measure on the test runs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from exampc.learning import ALGOS, DEFAULT_EPOCHS, DEFAULT_TREES, TARGETS
from exampc.learning.dataset import Dataset, Normalizer, Split, from_log, split_by_run
from exampc.learning.forest import Forest
from exampc.learning.metrics import kpi_metrics, trajectory_metrics
from exampc.learning.monitor import (
    BUDGET_KPI,
    MonitorForest,
    over_budget_probability,
    previous_kpi_features,
    previous_kpi_fill,
)
from exampc.learning.net import SequenceNet
from exampc.learning.plan import PlanSpace
from exampc.learning.serialize import model_metadata
from exampc.learning.symbolic import SymbolicRegressor
from exampc.logformat import ClosedLoopLog, control_period


class TrainingError(ValueError):
    """A target / algorithm combination or a dataset that cannot be trained."""


def check_training(
    target: str,
    algo: str,
    *,
    has_coefs: bool,
    kpi_names: Sequence[str],
    kpis: Sequence[str] | None = None,
    previous_kpis: bool = False,
    source: str = "the log",
    previous_plan: bool = False,
) -> None:
    """Raise TrainingError if `algo` cannot learn `target` from data like this.

    has_coefs: the data holds OL coefficients; kpi_names: its KPIs (without kpi_).
    What `train` checks before reading the data and the API before queueing a
    training; source names the data in the message ("dataset 3").
    """
    if target not in TARGETS:
        raise TrainingError(f"target must be one of {TARGETS}, got {target!r}")
    if algo not in ALGOS:
        raise TrainingError(f"algo must be one of {ALGOS}, got {algo!r}")
    if target == "trajectory":
        if algo == "symbolic":
            raise TrainingError("symbolic regression learns KPIs; use --target kpi")
        if not has_coefs:
            raise TrainingError(f"{source} holds no OL coefficients to learn")
        if previous_kpis:
            raise TrainingError("previous-step KPIs are features of KPI monitors (target kpi)")
    elif algo.startswith("net"):
        raise TrainingError(f"{algo} learns OL plans; use --target trajectory or --algo forest")
    elif previous_plan:
        raise TrainingError("previous plans are features of approximate NMPCs (target trajectory)")
    missing = [k for k in kpis or () if k not in kpi_names]
    if missing:
        raise TrainingError(f"{source} has no KPI {missing}; it has {list(kpi_names)}")


@dataclass(frozen=True)
class TrainResult:
    """The fitted model, its metrics on the test runs (and the mean's, for scale), metadata."""

    model: Any
    metrics: dict[str, Any]
    baseline: dict[str, Any]
    metadata: dict[str, Any]
    split: Split


def make_model(
    algo: str,
    data: Dataset,
    seed: int = 0,
    epochs: int = DEFAULT_EPOCHS,
    trees: int = DEFAULT_TREES,
    budget: float | None = None,
    normalization: str | None = None,
):
    """The estimator of an algorithm name for a (training) dataset: its layout and bounds for
    the nets, for plans its `PlanSpace` (continuity, known starts; normalization of the
    coefficients, "coefficient" or "variable", default `plan.DEFAULT_NORMALIZATION`).

    budget: s, of the KPI monitor's over-budget chance (None: the control period).
    """
    check_training(data.target, algo, has_coefs=data.target == "trajectory", kpi_names=())
    if algo == "forest" and data.target == "kpi":
        return MonitorForest(
            output_names=data.output_names, budget=budget, n_estimators=trees, random_state=seed
        )
    plan = plan_space(data, normalization) if data.target == "trajectory" else None
    if algo == "forest":
        # plans: extremely randomized trees (AVP 32 x 30 s: coefficient skill 0.86 against
        # 0.83 of best splits, fitted in a third of the time; bench_learning.py's fidelity)
        return Forest(n_estimators=trees, random_state=seed, plan=plan, extra=plan is not None)
    if algo in ("net-mse", "net-resafe"):
        lo, hi = data.bound_arrays()
        loss = algo.removeprefix("net-")
        return SequenceNet(
            loss=loss,
            layout=data.layout,
            lower=lo,
            upper=hi,
            epochs=epochs,
            random_state=seed,
            plan=plan,
        )
    if data.Y.shape[1] != 1:  # symbolic, for a KPI (checked above)
        raise TrainingError("symbolic regression learns one KPI; use --target kpi --kpi NAME")
    return SymbolicRegressor(feature_names=data.feature_names, random_state=seed)


def plan_space(data: Dataset, normalization: str | None = None) -> PlanSpace:
    """The plans' space, its known starts checked on the (training) dataset's instances;
    with the previous plan among the features, warm-started at the log's control period."""
    return PlanSpace.fit(
        data.layout, data.variables, data.feature_names, data.X, data.Y,
        normalization=normalization, period=control_period(data.run, data.t),
    )  # fmt: skip


def _metrics(
    data: Dataset, Y_pred: np.ndarray, y_norm: Normalizer, Y_train: np.ndarray
) -> dict[str, Any]:
    """Test metrics, skill against the mean of the training runs' outputs Y_train."""
    if data.target == "trajectory":
        return trajectory_metrics(data, Y_pred, y_norm, Y_train.mean(axis=0)).to_dict()
    return kpi_metrics(data, Y_pred, y_norm, Y_train).to_dict()


def over_budget_metrics(model, test: Dataset, kpi: str = BUDGET_KPI) -> dict[str, Any] | None:
    """The over-budget classifier's budget (s), AUC and share of solves over it on test runs,
    solves over being those whose `kpi` (a solve time output of test) exceeds the budget."""
    chance = over_budget_probability(model, test.X)
    if chance is None:
        return None
    from sklearn.metrics import roc_auc_score

    over = test.Y[:, test.output_names.index(kpi)] > model.over_budget_.budget_
    both = 0 < over.sum() < len(over)  # AUC needs both classes among the test solves
    return {
        "budget": model.over_budget_.budget_,
        "auc": float(roc_auc_score(over, chance)) if both else None,
        "over_fraction": float(over.mean()),
        "train_over_fraction": model.over_budget_.over_fraction_,
    }


def train(
    log: ClosedLoopLog,
    target: str,
    algo: str,
    kpis: list[str] | None = None,
    seed: int = 0,
    epochs: int = DEFAULT_EPOCHS,
    trees: int = DEFAULT_TREES,
    progress: Callable[[int, int, float], None] | None = None,
    previous_kpis: bool = False,
    budget: float | None = None,
    normalization: str | None = None,
    previous_plan: bool = False,
) -> TrainResult:
    """Train `algo` on `target` of a log; progress(epoch, epochs, loss) for the nets.

    previous_kpis: KPI targets only, add the run's previous-step KPIs as features
    (`prev_kpi_*`). budget: s, of a KPI monitor's over-budget chance (None: the
    control period). normalization: of plan coefficients (see `make_model`).
    previous_plan: trajectory targets only, add the run's previous plan, the NMPC's warm
    start, as features (`prev_plan_*`; AVP 200 x 60 s, forest: coefficient skill 0.88 ->
    0.94).
    """
    check_training(
        target,
        algo,
        has_coefs=log.coefs is not None,
        kpi_names=tuple(log.kpis),
        kpis=kpis,
        previous_kpis=previous_kpis,
        previous_plan=previous_plan,
    )
    data = from_log(log, target=target, kpis=kpis, previous_plan=previous_plan)
    if previous_kpis:
        data = previous_kpi_features(data, log.kpis)
    split = split_by_run(data, seed=seed)
    tr, va, te = split.train, split.validation, split.test
    model = make_model(algo, tr, seed, epochs, trees, budget=budget, normalization=normalization)
    if isinstance(model, SequenceNet):
        model.fit(tr.X, tr.Y, va.X, va.Y, progress=progress)
    elif isinstance(model, MonitorForest):
        model.fit(tr.X, tr.Y, tr.t, tr.run)
    elif isinstance(model, SymbolicRegressor):
        model.fit(tr.X, tr.Y[:, 0], va.X, va.Y[:, 0])
    else:
        model.fit(tr.X, tr.Y if tr.Y.shape[1] > 1 else tr.Y[:, 0])
    y_norm = Normalizer().fit(tr.Y)
    pred = np.asarray(model.predict(te.X)).reshape(len(te), -1)
    metrics = _metrics(te, pred, y_norm, tr.Y)
    baseline = _metrics(te, np.tile(tr.Y.mean(axis=0), (len(te), 1)), y_norm, tr.Y)
    over = over_budget_metrics(model, te)
    if over is not None:
        metrics["over_budget"] = over
    if isinstance(model, SymbolicRegressor):
        metrics.update(model.validation_summary())
        metrics["formula"] = str(model.formula_)
        metrics["latex"] = model.formula_.latex
        metrics["pareto"] = [
            {
                "complexity": f.complexity,
                "loss": f.loss,
                "validation_mse": f.validation_mse,  # null in JSON where it is not finite
                "validation_diverged": f.validation_mse is not None
                and not np.isfinite(f.validation_mse),
                "formula": str(f),
                "latex": f.latex,
            }
            for f in model.pareto_
        ]
        metrics["feature_range"] = {
            n: [float(lo), float(hi)]
            for n, lo, hi in zip(model.feature_names_, model.lower_, model.upper_, strict=True)
        }
    runs = {
        name: sorted(map(str, np.unique(part.run)))
        for name, part in zip(("train", "validation", "test"), (tr, va, te), strict=True)
    }
    meta = model_metadata(data, metrics, algo=algo, seed=seed, runs=runs)
    if previous_kpis:  # what a served run's first step takes (`previous_kpi_fill`)
        meta["previous_kpi_fill"] = previous_kpi_fill(data)
    return TrainResult(model=model, metrics=metrics, baseline=baseline, metadata=meta, split=split)
