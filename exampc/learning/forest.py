"""Multi-output random forest on normalized features and outputs (approximate NMPC, KPI monitor)."""

from __future__ import annotations

import inspect

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.ensemble import ExtraTreesRegressor, RandomForestRegressor

from exampc.learning.dataset import Normalizer
from exampc.learning.flat import FlatForest, Flattened
from exampc.learning.plan import PlanSpace


class Forest(Flattened, RegressorMixin, BaseEstimator):
    """Random forest mapping features (n, F) to outputs (n, O), both in physical units.

    Features and outputs are normalized per column to [-1, 1] inside, so every
    output weighs the same in the split criterion. Size is bounded by
    max_leaf_nodes (and min_samples_leaf): a tree holds at most 2 max_leaf_nodes - 1
    nodes, each storing O float64 outputs, so 20 trees of 1000 leaves and 120
    outputs are at most 38 MB whatever the dataset size.

    per_output: one forest per output instead of one multi-output forest (a KPI
    monitor: a noisy output, such as solve time, then takes no splits from the others;
    AVP 200 x 60 s with the previous KPIs: cost skill 0.9926 in one forest with the solve
    times, 0.9951 on its own); `forests_` then holds them (else it is empty) and
    `forest_` is None.

    plan: for an approximate NMPC, the `PlanSpace` of its outputs: predictions
    are projected onto it (continuous, started where known) and its
    normalization weighs the outputs; with a warm start (`PlanSpace.warm`) the
    trees learn the correction to it. extra: extremely randomized trees
    (random split thresholds) instead of the best split of each feature.
    """

    def __init__(
        self,
        n_estimators: int = 20,
        max_leaf_nodes: int | None = 1000,
        max_depth: int | None = None,
        min_samples_leaf: int = 3,
        max_features: float | str | None = 1.0,
        random_state: int = 0,
        n_jobs: int = 1,
        plan: PlanSpace | None = None,
        extra: bool = False,
        per_output: bool = False,
    ):
        self.n_estimators = n_estimators
        self.max_leaf_nodes = max_leaf_nodes
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.max_features = max_features
        self.random_state = random_state
        self.n_jobs = n_jobs
        self.plan = plan
        self.extra = extra
        self.per_output = per_output

    def __setstate__(self, state: dict) -> None:
        # an artifact pickled before a hyperparameter existed gets that parameter's default
        defaults = {
            name: p.default
            for name, p in inspect.signature(type(self).__init__).parameters.items()
            if p.default is not inspect.Parameter.empty
        }
        super().__setstate__({**defaults, "forests_": [], **state})

    def _flatten(self) -> FlatForest:
        if self.forests_:
            return FlatForest.of_regressors(self.forests_)
        return FlatForest.of_regressor(self.forest_.estimators_)

    @property
    def ensembles_(self) -> list:
        """Every fitted scikit-learn forest: the per-output ones, or the one."""
        return self.forests_ or [self.forest_]

    def fit(self, X, Y) -> Forest:
        Y = np.asarray(Y, dtype=float)
        self.single_output_ = Y.ndim == 1
        Y2 = Y.reshape(len(Y), -1)
        if self.plan is not None and self.plan.previous:
            Y2 = Y2 - self.plan.warm(X)
        self.x_norm_ = Normalizer().fit(X)
        groups = None if self.plan is None else self.plan.output_groups()
        self.y_norm_ = Normalizer(groups).fit(Y2)
        target = self.y_norm_.transform(Y2)
        trees = ExtraTreesRegressor if self.extra else RandomForestRegressor

        def forest():
            return trees(
                n_estimators=self.n_estimators,
                max_leaf_nodes=self.max_leaf_nodes,
                max_depth=self.max_depth,
                min_samples_leaf=self.min_samples_leaf,
                max_features=self.max_features,
                random_state=self.random_state,
                n_jobs=self.n_jobs,
            )

        Z = self.x_norm_.transform(X)
        if self.per_output and target.shape[1] > 1:
            self.forest_, self.forests_ = None, [forest().fit(Z, y) for y in target.T]
        else:  # one column goes in 1-d: sklearn warns on (n, 1)
            self.forests_ = []
            self.forest_ = forest().fit(Z, target[:, 0] if target.shape[1] == 1 else target)
        self.n_features_in_ = Z.shape[1]
        self.n_outputs_ = Y2.shape[1]
        return self

    def predict_normalized(self, X) -> np.ndarray:
        """Outputs in the normalized [-1, 1] space of the training data, (n, O)."""
        # not RandomForestRegressor.predict: its validation and joblib cost ~1 ms a call,
        # which dominates the latency of a single instance
        return self.flat_.mean(self.x_norm_.transform(X).reshape(-1, self.n_features_in_))

    def predict_raw(self, X) -> np.ndarray:
        """Outputs in physical units as the trees give them, before any plan projection
        (with a warm start: the correction to it)."""
        return self.y_norm_.inverse_transform(self.predict_normalized(X))

    def predict(self, X) -> np.ndarray:
        out = self.predict_raw(X)
        if self.plan is not None:
            out = self.plan.project(out, X)
        return out[:, 0] if self.single_output_ else out

    @property
    def n_nodes_(self) -> int:
        """Nodes over all trees: what the model's size grows with."""
        return int(sum(t.tree_.node_count for f in self.ensembles_ for t in f.estimators_))
