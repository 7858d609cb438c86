"""KPI monitors around the forests: log-space forecasts, the chance of missing the
solve budget, the in-domain indicator and lookahead forecasts.

A KPI monitor is a `MonitorForest` fitted on a KPI dataset (cost, solve_time,
sqp_iter, ...): a `Forest` that learns the heavy-tailed KPIs in log space and
answers in units, with an `OverBudget` classifier beside it when solve time is
among its outputs. Features may include the previous step's KPIs
(`previous_kpi_features`): they are known before the solve.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.ensemble import RandomForestClassifier

from exampc.learning.dataset import Dataset, DatasetError, Normalizer, previous_rows
from exampc.learning.flat import FlatForest, Flattened
from exampc.learning.forest import Forest
from exampc.learning.metrics import LOG_KPIS, log_shift, to_log
from exampc.logformat import control_period
from exampc.spline import SplineLayout, decode

PREVIOUS_PREFIX = "prev_kpi_"  # feature name of a KPI at the run's previous control step
BUDGET_KPI = "kpi_solve_time"  # the deadline is wall-clock: what the over-budget chance is about


class MonitorForest(Forest):
    """A `Forest` on KPIs that learns the heavy-tailed ones in log space; predicts in units.

    log_outputs: names of the outputs learned as log(y + s) (s: 1 % of the training
    median); output_names names the columns of Y. When kpi_solve_time is among
    them and `fit` gets the time t, an `OverBudget` classifier of `budget` (s;
    None: the control period) is fitted too, as `over_budget_` (else None).
    Everything else is `Forest`'s, with one forest per KPI (`per_output`). predict_normalized,
    and SHAP on it, is in the learned (log) space.
    """

    def __init__(
        self,
        output_names: tuple[str, ...] = (),
        log_outputs: tuple[str, ...] = LOG_KPIS,
        budget: float | None = None,
        n_estimators: int = 20,
        max_leaf_nodes: int | None = 1000,
        max_depth: int | None = None,
        min_samples_leaf: int = 3,
        max_features: float | str | None = 1.0,
        random_state: int = 0,
        n_jobs: int = 1,
        per_output: bool = True,
    ):
        super().__init__(
            n_estimators=n_estimators,
            max_leaf_nodes=max_leaf_nodes,
            max_depth=max_depth,
            min_samples_leaf=min_samples_leaf,
            max_features=max_features,
            random_state=random_state,
            n_jobs=n_jobs,
            per_output=per_output,
        )
        self.output_names = output_names
        self.log_outputs = log_outputs
        self.budget = budget

    def fit(self, X, Y, t=None, groups=None) -> MonitorForest:
        """Y: (n, O) KPIs in units; t, groups: time (s) and runs, for the over-budget classifier."""
        Y = np.asarray(Y, dtype=float)
        Y2 = Y.reshape(len(Y), -1)
        if self.output_names and len(self.output_names) != Y2.shape[1]:
            raise DatasetError(f"{len(self.output_names)} output names for {Y2.shape[1]} KPIs")
        self.logged_ = np.array([n in self.log_outputs for n in self.output_names], dtype=bool)
        if not self.output_names:
            self.logged_ = np.zeros(Y2.shape[1], dtype=bool)
        self.shift_ = log_shift(Y2[:, self.logged_])
        Z = Y2.copy()
        Z[:, self.logged_] = to_log(Y2[:, self.logged_], self.shift_)
        super().fit(X, Z[:, 0] if Y.ndim == 1 else Z)
        self.over_budget_ = None
        if BUDGET_KPI in self.output_names and (t is not None or self.budget is not None):
            solve_time = Y2[:, list(self.output_names).index(BUDGET_KPI)]
            classifier = OverBudget(budget=self.budget, random_state=self.random_state)
            self.over_budget_ = classifier.fit(X, solve_time, t, groups)
        return self

    def predict(self, X) -> np.ndarray:
        Z = self.y_norm_.inverse_transform(self.predict_normalized(X))
        Z[:, self.logged_] = np.exp(Z[:, self.logged_]) - self.shift_
        Z[:, self.logged_] = np.maximum(Z[:, self.logged_], 0.0)
        return Z[:, 0] if self.single_output_ else Z


def _control_period(t, run=None) -> float:
    """The control period (s) of rows at times t in runs, refused when there is none."""
    t = np.asarray(t, dtype=float)
    period = control_period(np.zeros(len(t)) if run is None else np.asarray(run), t)
    if period is None:
        raise DatasetError("no two time steps in a run: the control period is unknown")
    return period


class OverBudget(Flattened, ClassifierMixin, BaseEstimator):
    """Chance that a solve takes longer than a budget (s), from the features before it.

    budget: s; None takes the control period of the training data (`fit`'s t and
    groups). A random forest of balanced classes on normalized features, its
    trees bounded by max_leaf_nodes as `Forest`'s (the artifact stays a few MB
    whatever the dataset size); predict_proba(X)[:, 1] is the chance of going
    over. Each leaf holds at least min_weight_fraction_leaf of the balanced weight:
    with few solves over (50 of 17 000 on racing laps), a leaf of a few samples is
    one solve over, weighed as hundreds, and the chance ranks like a nearest
    neighbour (racing test laps: AUC 0.84 / 0.88 with leaves of 5 samples, 0.94 / 0.93
    with 1 % of the weight; 40 AVP runs at a budget of 5 / 10 ms: 0.83-0.98 against
    0.88-0.99). When every training solve is on one side of the budget the chance is
    that side's, 0 or 1.
    """

    def __init__(
        self,
        budget: float | None = None,
        n_estimators: int = 50,
        max_leaf_nodes: int | None = 1000,
        min_samples_leaf: int = 5,
        min_weight_fraction_leaf: float = 0.01,
        random_state: int = 0,
    ):
        self.budget = budget
        self.n_estimators = n_estimators
        self.max_leaf_nodes = max_leaf_nodes
        self.min_samples_leaf = min_samples_leaf
        self.min_weight_fraction_leaf = min_weight_fraction_leaf
        self.random_state = random_state

    def fit(self, X, solve_time, t=None, groups=None) -> OverBudget:
        """solve_time: (n,) s. t, groups: time (s) and runs, for the default budget."""
        if self.budget is None and t is None:
            raise DatasetError("give a budget (s) or the time t for the control period")
        self.budget_ = float(self.budget) if self.budget is not None else _control_period(t, groups)
        if not self.budget_ > 0:
            raise DatasetError(f"the budget must be > 0 s, got {self.budget_}")
        over = np.asarray(solve_time, dtype=float).ravel() > self.budget_
        self.x_norm_ = Normalizer().fit(X)
        self.classes_ = np.array([False, True])
        self.over_fraction_ = float(over.mean())
        self.forest_ = None
        if 0 < over.sum() < len(over):
            self.forest_ = RandomForestClassifier(
                n_estimators=self.n_estimators,
                max_leaf_nodes=self.max_leaf_nodes,
                min_samples_leaf=self.min_samples_leaf,
                min_weight_fraction_leaf=self.min_weight_fraction_leaf,
                class_weight="balanced",
                random_state=self.random_state,
                n_jobs=1,
            ).fit(self.x_norm_.transform(X), over)
        self.n_features_in_ = np.asarray(X).shape[1]
        return self

    def predict_proba(self, X) -> np.ndarray:
        """(n, 2): chance of within budget, chance of over."""
        Z = self.x_norm_.transform(np.atleast_2d(X))
        if self.forest_ is None:
            p = np.full(len(Z), self.over_fraction_)
        else:
            # the mean of the trees' class shares, as RandomForestClassifier.predict_proba,
            # without its validation and joblib (~2 ms a call)
            p = self.flat_.mean(Z)[:, 0]
        return np.column_stack([1.0 - p, p])

    def _flatten(self) -> FlatForest:  # each tree's share of "over"
        over = list(self.forest_.classes_).index(True)
        return FlatForest.of_classifier(self.forest_.estimators_, over)

    def predict(self, X) -> np.ndarray:
        return self.predict_proba(X)[:, 1] > 0.5


def over_budget_probability(monitor, X) -> np.ndarray | None:
    """The chance (n,) that each solve misses the monitor's budget, None if it has no classifier."""
    classifier = getattr(monitor, "over_budget_", None)
    return None if classifier is None else classifier.predict_proba(X)[:, 1]


def previous_kpi_inputs(feature_names, base_names) -> tuple[str, ...] | None:
    """The KPIs (without kpi_) a monitor taking feature_names wants from the run's previous
    step, in its feature order: () when it takes base_names alone, None when its features
    are not base_names followed by `prev_kpi_*` ones (a monitor of other data)."""
    names, base = tuple(feature_names), tuple(base_names)
    extra = names[len(base) :]
    if names[: len(base)] != base or not all(n.startswith(PREVIOUS_PREFIX) for n in extra):
        return None
    return tuple(n.removeprefix(PREVIOUS_PREFIX) for n in extra)


def previous_kpi_fill(data: Dataset) -> dict[str, float]:
    """The previous-KPI features a run's first step takes (it has no previous step): per KPI
    (without kpi_), the value `previous_kpi_features` gave the dataset's first steps."""
    _, first = previous_rows(data.run, data.t)
    row = int(np.flatnonzero(first)[0])
    return {
        n.removeprefix(PREVIOUS_PREFIX): float(data.X[row, j])
        for j, n in enumerate(data.feature_names)
        if n.startswith(PREVIOUS_PREFIX)
    }


def previous_kpi_features(data: Dataset, kpis: dict[str, np.ndarray]) -> Dataset:
    """The dataset with each KPI of the run's previous step added as a feature `prev_kpi_<name>`.

    kpis: name (without kpi_) -> (n,) values on the dataset's rows (a KPI holding NaN
    is left out). Known before the
    solve, so honest features; a run's first step has none and takes the median of
    the dataset's other steps (a client serving the model passes its own last KPIs).
    """
    prev_index, first = previous_rows(data.run, data.t)
    columns, names = [], []
    for name, values in kpis.items():
        values = np.asarray(values, dtype=float)
        if not np.isfinite(values).all():
            continue  # a KPI some steps lack (NaN) is no feature a forest can split on
        col = values[prev_index]
        col[first] = np.median(col[~first]) if (~first).any() else np.median(values)
        columns.append(col)
        names.append(PREVIOUS_PREFIX + name)
    return replace(
        data,
        X=np.column_stack([data.X, *columns]),
        feature_names=(*data.feature_names, *names),
    )


@dataclass(frozen=True)
class DomainCheck:
    """How far instances are from the training data.

    distance: (n,) nearest-neighbour distance in the normalized feature space.
    ratio: distance / threshold (> 1: farther than almost all training data).
    in_domain: (n,) ratio <= 1 and every feature inside its training range.
    out_of_range: (n, F) features outside their training range (plus margin).
    """

    distance: np.ndarray
    ratio: np.ndarray
    in_domain: np.ndarray
    out_of_range: np.ndarray


class DomainIndicator:
    """Nearest-neighbour distance to the training features, with a threshold from training data.

    The threshold is the `quantile` of the distances from training instances to
    the nearest training instance of another run (runs given as groups; within
    a run consecutive instances are near copies and would make it far too tight).
    margin: tolerated excess over each feature's training range, in normalized units.
    """

    def __init__(self, quantile: float = 0.99, margin: float = 0.05, max_reference: int = 5000):
        self.quantile = quantile
        self.margin = margin
        self.max_reference = max_reference

    def fit(self, X, groups=None) -> DomainIndicator:
        self.x_norm_ = Normalizer().fit(X)
        Z = self.x_norm_.transform(X)
        self.tree_ = cKDTree(Z)
        rng = np.random.default_rng(0)
        pick = rng.choice(len(Z), min(len(Z), self.max_reference), replace=False)
        if groups is None:
            dist, _ = self.tree_.query(Z[pick], k=min(2, len(Z)))
            near = dist[:, -1]
        else:
            groups = np.asarray(groups)
            k = min(len(Z), 256)
            dist, idx = self.tree_.query(Z[pick], k=k)
            other = groups[idx] != groups[pick][:, None]
            # first neighbour of another run; the k-th distance bounds it when none is in reach
            first = np.where(other.any(axis=1), other.argmax(axis=1), k - 1)
            near = dist[np.arange(len(pick)), first]
        self.threshold_ = float(np.quantile(near, self.quantile)) or 1e-12
        return self

    def check(self, X) -> DomainCheck:
        Z = self.x_norm_.transform(np.atleast_2d(X))
        distance, _ = self.tree_.query(Z, k=1)
        out = np.abs(Z) > 1.0 + self.margin
        ratio = distance / self.threshold_
        return DomainCheck(distance, ratio, (ratio <= 1.0) & ~out.any(axis=1), out)

    def predict(self, X) -> np.ndarray:
        """True where an instance is in the training domain."""
        return self.check(X).in_domain


def lookahead_features(
    X,
    coefs: np.ndarray,
    layout: SplineLayout,
    variables: tuple[str, ...],
    feature_names: tuple[str, ...],
    feature_map: dict[str, tuple[str, float]],
    times,
) -> np.ndarray:
    """Features the NMPC would see at times (s) ahead, along predicted plans.

    X: (n, F) features now; coefs: (n, V, S, M + 1) plans. feature_map: feature
    -> (variable, gain): feature(t) = feature(0) + gain * (x(t) - x(0)); gain -1
    suits an error to a held reference (input_refv_error against vx). Features
    not in the map (scenario parameters) are held. Returns (n, len(times), F).
    """
    X = np.asarray(X, dtype=float)
    times = np.asarray(times, dtype=float)
    grid = np.concatenate([[0.0], times])
    x = decode(layout, coefs, grid)  # (n, V, 1 + L)
    out = np.repeat(X[:, None, :], len(times), axis=1)
    for feature, (variable, gain) in feature_map.items():
        f, v = feature_names.index(feature), variables.index(variable)
        out[:, :, f] += gain * (x[:, v, 1:] - x[:, v, :1])
    return out


LOOKAHEAD_SWEEPS = 3  # the monitor's own forecast fed back as the previous step's KPIs


def rolled_forecast(predict, ahead, previous, wanted, output_names):
    """KPI forecasts (n, L, O) at the lookahead's times of a monitor of the previous step's
    KPIs, and the features it was fed there (n, L, F + K).

    ahead: (n, L, F) the features along the plans (`lookahead_features`); previous: (n, K)
    the KPIs of the step before now (the last measured ones), K = `wanted`, KPI names
    without kpi_. At a time ahead the step before has not been measured: as a KPI changes
    little in one control period, it is taken as the forecast there, the monitor's fixed
    point, approached by LOOKAHEAD_SWEEPS sweeps from the forecast at the time before (at
    the first time, from `previous`). A KPI the monitor takes but does not forecast is held.
    """
    ahead, prev = np.asarray(ahead, dtype=float), np.array(previous, dtype=float)
    n, L, F = ahead.shape
    fed = [(j, output_names.index(f"kpi_{k}")) for j, k in enumerate(wanted)
           if f"kpi_{k}" in output_names]  # fmt: skip
    Y = np.zeros((n, L, len(output_names)))
    features = np.zeros((n, L, F + len(wanted)))
    for step in range(L):
        for _ in range(LOOKAHEAD_SWEEPS):
            features[:, step] = np.hstack([ahead[:, step], prev])
            Y[:, step] = predict(features[:, step])
            for j, o in fed:
                prev[:, j] = Y[:, step, o]
    return Y, features


def lookahead_forecast(
    monitor, approximator, data: Dataset, plan_data: Dataset, feature_map, times
) -> np.ndarray:
    """KPI forecasts (n, L, O) at times ahead: the monitor fed features along approximate plans.

    data: the KPI dataset of the instances; plan_data: a trajectory dataset of
    the same log (its layout and variables decode the approximator's plans).
    """
    plans = plan_data.coefs(approximator.predict(data.X))
    feats = lookahead_features(
        data.X, plans, plan_data.layout, plan_data.variables, data.feature_names, feature_map, times
    )
    n, L, F = feats.shape
    return monitor.predict(feats.reshape(n * L, F)).reshape(n, L, -1)


def lookahead_error(forecast: np.ndarray, data: Dataset, times) -> dict[float, dict[str, float]]:
    """RMSE per lookahead time (s) and KPI of forecasts (n, L, O) against what then happened.

    An instance counts for time tau when its run has an instance within half a
    control period of t + tau.
    """
    result = {}
    for li, tau in enumerate(np.asarray(times, dtype=float)):
        errs = []
        for r in np.unique(data.run):
            idx = np.flatnonzero(data.run == r)
            t = data.t[idx]
            period = np.median(np.diff(t)) if len(t) > 1 else np.inf
            j = np.clip(np.searchsorted(t, t + tau), 0, len(t) - 1)
            ok = np.abs(t[j] - (t + tau)) <= 0.5 * period
            errs.append(forecast[idx[ok], li] - data.Y[idx[j[ok]]])
        err = np.concatenate(errs) if errs else np.empty((0, data.Y.shape[1]))
        rmse = np.sqrt(np.mean(err**2, axis=0)) if len(err) else np.full(data.Y.shape[1], np.nan)
        result[float(tau)] = {n: float(v) for n, v in zip(data.output_names, rmse, strict=True)}
    return result
