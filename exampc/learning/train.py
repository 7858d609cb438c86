"""One training: a log, a target and an algorithm in; a fitted model, its test metrics out.

What `exampc train` and a training job both run. Split by run, fit on the
training runs (the nets keep their best validation epoch), measure on the test runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from exampc.learning import ALGOS, TARGETS
from exampc.learning.dataset import Dataset, Normalizer, Split, from_log, split_by_run
from exampc.learning.forest import Forest
from exampc.learning.metrics import kpi_metrics, trajectory_metrics
from exampc.learning.net import SequenceNet
from exampc.learning.plan import PlanSpace
from exampc.learning.serialize import model_metadata
from exampc.learning.symbolic import SymbolicRegressor
from exampc.logformat import ClosedLoopLog


class TrainingError(ValueError):
    """A target / algorithm combination or a dataset that cannot be trained."""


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
    epochs: int = 200,
    trees: int = 20,
    normalization: str | None = None,
):
    """The estimator of an algorithm name for a (training) dataset: its layout and bounds for
    the nets, for plans its `PlanSpace` (continuity, known starts; normalization of the
    coefficients, "coefficient" or "variable", default `plan.DEFAULT_NORMALIZATION`)."""
    plan = plan_space(data, normalization) if data.target == "trajectory" else None
    if algo == "forest":
        # plans: extremely randomized trees (AVP 32 x 30 s: coefficient skill 0.86 against
        # 0.83 of best splits, fitted in a third of the time; bench_learning.py's fidelity)
        return Forest(n_estimators=trees, random_state=seed, plan=plan, extra=plan is not None)
    if algo in ("net-mse", "net-resafe"):
        if data.target != "trajectory":
            raise TrainingError(f"{algo} learns OL plans; use --target trajectory")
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
    if algo == "symbolic":
        if data.target != "kpi" or data.Y.shape[1] != 1:
            raise TrainingError("symbolic regression learns one KPI; use --target kpi --kpi NAME")
        return SymbolicRegressor(feature_names=data.feature_names, random_state=seed)
    raise TrainingError(f"algo must be one of {ALGOS}, got {algo!r}")


def plan_space(data: Dataset, normalization: str | None = None) -> PlanSpace:
    """The plans' space, its known starts checked on the (training) dataset's instances."""
    return PlanSpace.fit(
        data.layout, data.variables, data.feature_names, data.X, data.Y,
        normalization=normalization,
    )  # fmt: skip


def _metrics(
    data: Dataset, Y_pred: np.ndarray, y_norm: Normalizer, Y_mean: np.ndarray
) -> dict[str, Any]:
    if data.target == "trajectory":
        return trajectory_metrics(data, Y_pred, y_norm, Y_mean).to_dict()
    return kpi_metrics(data, Y_pred, y_norm).to_dict()


def train(
    log: ClosedLoopLog,
    target: str,
    algo: str,
    kpis: list[str] | None = None,
    seed: int = 0,
    epochs: int = 200,
    trees: int = 20,
    progress: Callable[[int, int, float], None] | None = None,
    normalization: str | None = None,
) -> TrainResult:
    """Train `algo` on `target` of a log; progress(epoch, epochs, loss) for the nets;
    normalization: of plan coefficients (see `make_model`)."""
    if target not in TARGETS:
        raise TrainingError(f"target must be one of {TARGETS}, got {target!r}")
    data = from_log(log, target=target, kpis=kpis)
    split = split_by_run(data, seed=seed)
    tr, va, te = split.train, split.validation, split.test
    model = make_model(algo, tr, seed, epochs, trees, normalization)
    if isinstance(model, SequenceNet):
        model.fit(tr.X, tr.Y, va.X, va.Y, progress=progress)
    else:
        model.fit(tr.X, tr.Y if tr.Y.shape[1] > 1 else tr.Y[:, 0])
    y_norm = Normalizer().fit(tr.Y)
    pred = np.asarray(model.predict(te.X)).reshape(len(te), -1)
    mean = tr.Y.mean(axis=0)  # the training runs' mean: what skill compares with
    metrics = _metrics(te, pred, y_norm, mean)
    baseline = _metrics(te, np.tile(mean, (len(te), 1)), y_norm, mean)
    if isinstance(model, SymbolicRegressor):
        metrics["formula"] = str(model.formula_)
        metrics["latex"] = model.formula_.latex
        metrics["pareto"] = [
            {"complexity": f.complexity, "loss": f.loss, "formula": str(f), "latex": f.latex}
            for f in model.pareto_
        ]
    runs = {
        name: sorted(map(str, np.unique(part.run)))
        for name, part in zip(("train", "validation", "test"), (tr, va, te), strict=True)
    }
    meta = model_metadata(data, metrics, algo=algo, seed=seed, runs=runs)
    return TrainResult(model=model, metrics=metrics, baseline=baseline, metadata=meta, split=split)
