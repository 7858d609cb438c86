"""Accuracy of an approximate NMPC or a KPI monitor on held-out (test) runs."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from exampc.hull import dense_violation
from exampc.learning.dataset import Dataset, Normalizer
from exampc.spline import decode


def skill(mse: np.ndarray | float, mse_mean: np.ndarray | float) -> np.ndarray | float:
    """Skill against the mean predictor, 1 - MSE / MSE(mean), elementwise.

    mse_mean is the error of predicting the training runs' mean on the same
    instances. 1 is perfect, 0 is no better than that constant, < 0 is worse. An
    output the mean predicts exactly (mse_mean 0) has skill 1 if it is matched
    exactly and -inf otherwise.
    """
    mse, mse_mean = np.asarray(mse, dtype=float), np.asarray(mse_mean, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(
            mse_mean > 0,
            1.0 - mse / np.where(mse_mean > 0, mse_mean, 1.0),
            np.where(mse > 0, -np.inf, 1.0),
        )
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class TrajectoryMetrics:
    """How close predicted OL plans are to the NMPC's, and whether they keep the bounds.

    coef_mse: MSE of the coefficients normalized by the training normalizer.
    rmse: variable -> RMSE of the decoded trajectory over the horizon, in the
    variable's units. violating: instances whose decoded plan leaves a bound
    somewhere on dense samples; violation_max / violation_mean: largest and mean
    exceedance over violating instances and variables (units of each variable).
    nmpc_violating: the same count for the NMPC's own plans, for reference.
    """

    instances: int
    coef_mse: float
    rmse: dict[str, float]
    violating: int
    violation_max: float
    violation_mean: float
    nmpc_violating: int

    def to_dict(self) -> dict:
        return asdict(self)


def trajectory_metrics(
    data: Dataset, Y_pred: np.ndarray, y_norm: Normalizer, samples_per_section: int = 50
) -> TrajectoryMetrics:
    """Metrics of predicted outputs Y_pred (n, O) against data.Y, for a trajectory dataset."""
    Y_pred = np.asarray(Y_pred, dtype=float)
    coef_mse = float(np.mean((y_norm.transform(Y_pred) - y_norm.transform(data.Y)) ** 2))
    layout = data.layout
    pred, true = data.coefs(Y_pred), data.coefs()
    t = np.linspace(0.0, layout.horizon, samples_per_section * layout.n_sections + 1)
    err = decode(layout, pred, t) - decode(layout, true, t)  # (n, V, len(t))
    rmse = np.sqrt(np.mean(err**2, axis=(0, 2)))
    lo, hi = data.bound_arrays()
    viol = dense_violation(layout, pred, lo, hi, samples_per_section)
    ref = dense_violation(layout, true, lo, hi, samples_per_section)
    mags = viol.magnitude[viol.violated]
    return TrajectoryMetrics(
        instances=len(data),
        coef_mse=coef_mse,
        rmse={v: float(r) for v, r in zip(data.variables, rmse, strict=True)},
        violating=viol.count,
        violation_max=float(mags.max()) if mags.size else 0.0,
        violation_mean=float(mags.mean()) if mags.size else 0.0,
        nmpc_violating=ref.count,
    )


@dataclass(frozen=True)
class KpiMetrics:
    """Per KPI: MSE in the normalized [-1, 1] space of the training data, and RMSE in units."""

    instances: int
    normalized_mse: dict[str, float]
    rmse: dict[str, float]

    def to_dict(self) -> dict:
        return asdict(self)


def kpi_metrics(data: Dataset, Y_pred: np.ndarray, y_norm: Normalizer) -> KpiMetrics:
    """Metrics of predicted KPIs Y_pred (n, O) against data.Y."""
    Y_pred = np.asarray(Y_pred, dtype=float).reshape(len(data), -1)
    nerr = y_norm.transform(Y_pred) - y_norm.transform(data.Y)
    err = Y_pred - data.Y
    names = data.output_names
    return KpiMetrics(
        instances=len(data),
        normalized_mse={n: float(v) for n, v in zip(names, np.mean(nerr**2, axis=0), strict=True)},
        rmse={n: float(v) for n, v in zip(names, np.sqrt(np.mean(err**2, axis=0)), strict=True)},
    )
