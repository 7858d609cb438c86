"""A fitted tree ensemble flattened into arrays and walked by compiled code (numba).

scikit-learn's trees cost a few microseconds of Python and checks per tree and call, so
one instance through a monitor (20 regression trees, 50 classifier trees) cost about
0.3 ms, nearly all of it overhead: the latency of the live monitor's answer. Walking
every tree of the ensemble in one compiled loop gives the same numbers (the same
float32 comparison of features, the same side for a missing value) in microseconds.
Without numba the trees are asked one by one, as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba comes with shap, the explanations' library
    njit = None


@dataclass(frozen=True)
class FlatForest:
    """Every node of every tree: feature (-2 at a leaf), threshold, children (indices into
    the flat arrays), the side of a missing value, and the leaves' values (nodes, O)."""

    roots: np.ndarray  # (T,) int64
    feature: np.ndarray  # (N,) int64
    threshold: np.ndarray  # (N,) float64
    left: np.ndarray  # (N,) int64
    right: np.ndarray  # (N,) int64
    missing_left: np.ndarray  # (N,) bool
    value: np.ndarray  # (N, O) float64
    trees: tuple  # the sklearn trees, for the walk without numba

    @classmethod
    def of_regressor(cls, estimators) -> FlatForest:
        """The trees of a (multi-output) regression forest: leaf values as they predict."""
        return cls._of(estimators, lambda k, v: v[:, :, 0])

    @classmethod
    def of_classifier(cls, estimators, column: int) -> FlatForest:
        """The trees of a classifier: each leaf's share of class `column` (one output)."""
        return cls._of(estimators, lambda k, v: (v[:, 0, column] / v[:, 0, :].sum(axis=1))[:, None])

    @classmethod
    def of_regressors(cls, forests) -> FlatForest:
        """The trees of one single-output regression forest per output, as one ensemble of
        (nodes, O) leaves: a tree of output j holds O times its value in column j and 0
        elsewhere, so the mean over every tree is each output's own forest's mean."""
        n_out = len(forests)
        column = [j for j, f in enumerate(forests) for _ in f.estimators_]

        def leaf_value(k, v):
            out = np.zeros((len(v), n_out))
            out[:, column[k]] = n_out * v[:, 0, 0]
            return out

        return cls._of([e for f in forests for e in f.estimators_], leaf_value)

    @classmethod
    def _of(cls, estimators, leaf_value) -> FlatForest:
        """leaf_value(k, value): the (nodes, O) leaf values of tree k from its sklearn values."""
        trees = [e.tree_ for e in estimators]
        values = [leaf_value(k, t.value) for k, t in enumerate(trees)]
        sizes = np.array([t.node_count for t in trees])
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])

        placed = list(zip(trees, offsets, strict=True))

        def children(side, offset):
            return np.where(side >= 0, side + offset, -1)

        return cls(
            roots=offsets.astype(np.int64),
            feature=np.concatenate([t.feature for t in trees]).astype(np.int64),
            threshold=np.concatenate([t.threshold for t in trees]).astype(np.float64),
            left=np.concatenate([children(t.children_left, o) for t, o in placed]),
            right=np.concatenate([children(t.children_right, o) for t, o in placed]),
            missing_left=np.concatenate([t.missing_go_to_left for t in trees]).astype(bool),
            value=np.ascontiguousarray(np.concatenate(values)),
            trees=tuple(trees),
        )

    def mean(self, Z: np.ndarray) -> np.ndarray:
        """The trees' mean leaf value (n, O) for normalized features Z (n, F)."""
        Z = np.ascontiguousarray(Z, dtype=np.float32)  # what the trees compare, as sklearn
        if _walk is None:
            return self._mean_by_tree(Z)
        return _walk(
            Z, self.roots, self.feature, self.threshold, self.left, self.right,
            self.missing_left, self.value,
        )  # fmt: skip

    def _mean_by_tree(self, Z: np.ndarray) -> np.ndarray:
        Z = np.ascontiguousarray(Z, dtype=np.float32)
        out = np.zeros((len(Z), self.value.shape[1]))
        for tree, root in zip(self.trees, self.roots, strict=True):
            out += self.value[tree.apply(Z) + root]
        return out / len(self.trees)


class Flattened:
    """For an estimator whose fitted scikit-learn ensembles are `ensembles_` (its `forest_`,
    unless it says otherwise): their trees as `flat_`, built on first use, built again after
    a refit, never pickled (the trees are)."""

    def _flatten(self) -> FlatForest:
        raise NotImplementedError

    @property
    def ensembles_(self) -> list:
        """Every fitted scikit-learn ensemble whose trees `flat_` holds."""
        return [self.forest_]

    def __getstate__(self) -> dict:
        state = super().__getstate__()
        state.pop("flat_", None)
        return state

    @property
    def flat_(self) -> FlatForest:
        flat = self.__dict__.get("flat_")
        if flat is None or flat.trees[0] is not self.ensembles_[0].estimators_[0].tree_:
            flat = self.__dict__["flat_"] = self._flatten()
        return flat


def _walk_python(Z, roots, feature, threshold, left, right, missing_left, value):
    out = np.zeros((Z.shape[0], value.shape[1]))
    for i in range(Z.shape[0]):
        for root in roots:
            node = root
            while left[node] >= 0:
                x = Z[i, feature[node]]
                if np.isnan(x):
                    node = left[node] if missing_left[node] else right[node]
                elif x <= threshold[node]:
                    node = left[node]
                else:
                    node = right[node]
            for o in range(value.shape[1]):
                out[i, o] += value[node, o]
    return out / len(roots)


def _compiled():
    if njit is None:
        return None
    try:  # compiled once per machine, cached beside the module or in the user's cache
        return njit(cache=True, nogil=True)(_walk_python)
    except RuntimeError:  # no writable cache anywhere: compiled at each start instead
        return njit(nogil=True)(_walk_python)


_walk = _compiled()
