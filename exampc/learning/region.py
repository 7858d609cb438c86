"""Operating region of a KPI formula: where the KPI stays within a budget."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OperatingRegion:
    """KPI on a grid of one or two features (others held) and where it is within budget.

    axes: feature -> grid values (1-d). kpi, within, out_of_domain: arrays of shape
    (len(axes[0]),) or (len(axes[0]), len(axes[1])), the first feature along axis 0;
    out_of_domain: a gridded or held feature is outside the model's training range.
    """

    axes: dict[str, np.ndarray]
    kpi: np.ndarray
    within: np.ndarray
    budget: float
    held: dict[str, float]
    out_of_domain: np.ndarray

    @property
    def fraction_within(self) -> float:
        return float(self.within.mean())


def out_of_range(X, lower, upper) -> np.ndarray:
    """(n,) True where any feature of an instance is outside the training range [lower, upper]."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    return ((X < np.asarray(lower)) | (X > np.asarray(upper))).any(axis=1)


def operating_region(
    predict,
    feature_names: tuple[str, ...],
    budget: float,
    ranges: dict[str, tuple[float, float]],
    held: dict[str, float],
    points: int = 101,
    lower=None,
    upper=None,
) -> OperatingRegion:
    """Grid the chosen features over their ranges; KPI = predict(X) <= budget is within.

    predict: any KPI model's predict (a formula, a forest) on (n, F) features.
    ranges: one or two features -> (low, high). held: values of all other features.
    lower, upper: (F,) the model's training range, for out_of_domain (None: all in).
    """
    if not 1 <= len(ranges) <= 2:
        raise ValueError(f"choose one or two features for the region, got {list(ranges)}")
    missing = [f for f in feature_names if f not in ranges and f not in held]
    if missing:
        raise ValueError(f"give held values for the features {missing}")
    unknown = [f for f in [*ranges, *held] if f not in feature_names]
    if unknown:
        raise ValueError(f"unknown features {unknown}; the model has {list(feature_names)}")
    axes = {f: np.linspace(lo, hi, points) for f, (lo, hi) in ranges.items()}
    mesh = np.meshgrid(*axes.values(), indexing="ij")
    X = np.empty((mesh[0].size, len(feature_names)))
    for j, f in enumerate(feature_names):
        X[:, j] = held[f] if f in held else mesh[list(axes).index(f)].ravel()
    kpi = np.asarray(predict(X), dtype=float).reshape(mesh[0].shape)
    kept = {f: float(v) for f, v in held.items() if f not in ranges}
    outside = np.zeros(len(X), dtype=bool)
    if lower is not None:
        outside = out_of_range(X, lower, upper)
    return OperatingRegion(
        axes=axes,
        kpi=kpi,
        within=kpi <= budget,
        budget=budget,
        held=kept,
        out_of_domain=outside.reshape(kpi.shape),
    )
