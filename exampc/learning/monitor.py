"""KPI monitors around the forests: the in-domain indicator and lookahead forecasts.

A KPI monitor is a `Forest` fitted on a KPI dataset (cost, solve_time, sqp_iter).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from exampc.learning.dataset import Dataset, Normalizer
from exampc.spline import SplineLayout, decode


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
