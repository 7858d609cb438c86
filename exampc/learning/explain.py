"""SHAP explanations of forests (approximate NMPC per coefficient, KPI monitor per KPI).

Values are in the outputs' physical units: TreeExplainer runs on the forest's
normalized space and the affine output map is applied to values and base
values, so base value + sum of SHAP values = prediction still holds. A KPI
monitor's heavy-tailed KPIs (`MonitorForest.log_outputs`) are learned, and so
explained, as log(kpi + s): their SHAP values add up to that log, and a value
phi multiplies kpi + s by exp(phi). `Explanation.log_outputs` names them.
One TreeExplainer is cached per model; a per-instance request is one fast call.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import shap

from exampc.learning.forest import Forest
from exampc.spline import SplineLayout, basis_matrix

_EXPLAINERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class ExplainError(ValueError):
    """A model or output that cannot be explained."""


def tree_explainer(model: Forest) -> tuple[shap.TreeExplainer, ...]:
    """The cached TreeExplainers of a fitted Forest: one, or one per output for a forest per
    output (`Forest.per_output`)."""
    if not isinstance(model, Forest) or not hasattr(model, "forest_"):
        raise ExplainError(f"SHAP TreeExplainer needs a fitted Forest, got {type(model).__name__}")
    explainers = _EXPLAINERS.get(model)
    if explainers is None:
        explainers = tuple(shap.TreeExplainer(f) for f in model.ensembles_)
        _EXPLAINERS[model] = explainers
    return explainers


@dataclass(frozen=True)
class Explanation:
    """SHAP values of instances (n, F, O), base values (O,), features (n, F), predictions (n, O)."""

    values: np.ndarray
    base_values: np.ndarray
    data: np.ndarray
    prediction: np.ndarray
    feature_names: tuple[str, ...]
    output_names: tuple[str, ...]
    log_outputs: tuple[str, ...] = ()  # explained as log(kpi + s), prediction in that space

    def output_index(self, output: str | int) -> int:
        if isinstance(output, int):
            return output
        try:
            return self.output_names.index(output)
        except ValueError:
            raise ExplainError(f"no output {output!r}; outputs are {self.output_names}") from None

    def mean_abs(self) -> np.ndarray:
        """Global importance: mean |SHAP| per feature and output, (F, O)."""
        return np.abs(self.values).mean(axis=0)

    def importance(self, output: str | int) -> list[tuple[str, float]]:
        """Features ranked by mean |SHAP| for one output, most important first."""
        col = self.mean_abs()[:, self.output_index(output)]
        order = np.argsort(-col)
        return [(self.feature_names[i], float(col[i])) for i in order]

    def share(self, output: str | int) -> dict[str, float]:
        """Each feature's fraction of the total mean |SHAP| of one output (sums to 1)."""
        col = self.mean_abs()[:, self.output_index(output)]
        frac = col / col.sum() if col.sum() > 0 else np.zeros_like(col)
        return {f: float(v) for f, v in zip(self.feature_names, frac, strict=True)}

    def beeswarm(self, output: str | int) -> dict[str, np.ndarray]:
        """The values behind a beeswarm of one output: SHAP (n, F) and feature values (n, F)."""
        return {"shap": self.values[:, :, self.output_index(output)], "feature": self.data}

    def additivity_error(self) -> float:
        """Largest |base value + sum of SHAP - prediction| over instances and outputs."""
        total = self.base_values[None, :] + self.values.sum(axis=1)
        return float(np.max(np.abs(total - self.prediction)))


def explain(
    model: Forest, X, feature_names=None, output_names=None, max_instances: int | None = None
) -> Explanation:
    """SHAP values of a fitted Forest on instances X (n, F) for every output.

    max_instances: explain an evenly spaced subset of at most this many rows
    (enough for a global ranking and a beeswarm).
    """
    explainers = tree_explainer(model)
    X = np.asarray(X, dtype=float).reshape(-1, model.n_features_in_)
    if max_instances is not None and len(X) > max_instances:
        X = X[np.linspace(0, len(X) - 1, max_instances).astype(int)]
    Z, n_out = model.x_norm_.transform(X), model.n_outputs_
    per = n_out // len(explainers)  # outputs of each explainer's forest: all, or one
    raw = np.concatenate(
        [
            np.asarray(e.shap_values(Z, check_additivity=False)).reshape(
                len(X), model.n_features_in_, per
            )
            for e in explainers
        ],
        axis=2,
    )
    scale, center = model.y_norm_.scale_, model.y_norm_.center_
    base = np.concatenate(
        [np.asarray(e.expected_value, dtype=float).reshape(per) for e in explainers]
    )
    names = tuple(output_names or (f"y{j}" for j in range(n_out)))
    logged = getattr(model, "logged_", np.zeros(n_out, dtype=bool))
    values, base = raw * scale[None, None, :], base * scale + center
    if model.plan is not None:
        # the projection is affine: SHAP values map through it, a start feature adds its
        # linear part (x - mean) exactly, and base + sum of values = prediction still holds
        full, added = model.plan.explain_maps()
        values, base = values @ full.T, base @ full.T
        for f, (vector, mean) in added.items():
            values[:, f, :] += (X[:, f] - mean)[:, None] * vector[None, :]
            base = base + mean * vector
    # the space the forest learned: units, or log(kpi + s) for a monitor's logged KPIs
    prediction = model.predict_raw(X)
    if model.plan is not None:
        prediction = model.plan.project(prediction, X)
    return Explanation(
        values=values,
        base_values=base,
        data=X,
        prediction=prediction,
        feature_names=tuple(feature_names or (f"x{i}" for i in range(X.shape[1]))),
        output_names=names,
        log_outputs=tuple(n for n, lg in zip(names, logged, strict=True) if lg),
    )


def along_plan(exp: Explanation, layout: SplineLayout, variables, variable: str, t) -> Explanation:
    """SHAP of a planned variable's decoded value at times t (s) in the horizon.

    SHAP values are linear in the model output and x(t) = A(t) @ alpha, so the
    coefficient explanations map through the basis matrix. Needs the outputs in
    `coef_names` order; outputs of the result are named <variable>@<t>.
    """
    v = list(variables).index(variable)
    cols = slice(v * layout.n_coef, (v + 1) * layout.n_coef)
    basis = basis_matrix(layout, np.asarray(t, dtype=float)).T  # (n_coef, len(t))
    return Explanation(
        values=exp.values[:, :, cols] @ basis,
        base_values=exp.base_values[cols] @ basis,
        data=exp.data,
        prediction=exp.prediction[:, cols] @ basis,
        feature_names=exp.feature_names,
        output_names=tuple(f"{variable}@{ti:g}" for ti in np.asarray(t, dtype=float)),
    )
