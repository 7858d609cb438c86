"""The space an approximate NMPC's plans live in: continuity, known start, frame, weighting.

A plan the NMPC hands out joins continuously between sections and starts at
the state it was given. A learner predicts every coefficient on its own, so
neither holds; `PlanSpace.project` puts them back (through
`exampc.spline.projection`): the closest plan in the coefficients normalized
by their training ranges, the space the learners are fitted in. Closest in
the trajectory's L2 norm instead moved the small high-order terms by many
times their range (AVP, 32 x 30 s, extra trees: coefficient skill 0.86 raw,
0.86 projected so, -1.19 projected in L2). The start is
pinned only for variables whose training plans start at a feature's value
(checked, not assumed: an uploaded log's features may be measurements the plan
does not start at).

Relative variables (progress s) are learned from their value at t = 0 (the
frame repeats along a path); `to_relative` / `from_relative` are the one pair of
functions that take a plan into that frame and back.

normalization: how the learners weigh the coefficients. "coefficient" scales
each coefficient to [-1, 1] on its own (the offsets and the small high-order
terms weigh the same); "variable" scales all of a variable's coefficients by
the largest of their ranges, so a high-order term weighs by its size.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from exampc.spline import SplineLayout, basis_matrix, projection

NORMALIZATIONS = ("coefficient", "variable")
DEFAULT_NORMALIZATION = "coefficient"
RELATIVE = ("s",)  # variables learned relative to their value at t = 0
# a feature that may hold the plan's initial value of a variable (see PlanSpace.fit)
START_FEATURES: dict[str, str] = {
    "input_vx": "vx",
    "input_vy": "vy",
    "input_yawrate": "r",
    "input_w": "w",
    "input_theta": "theta",
    "input_steer": "delta",
    "input_throttle": "t_r",
}
START_TOLERANCE = 1e-6  # of a variable's range: a plan starts at a feature within this
# the share of training plans that must start there: the rest are steps the NMPC did not
# solve, which keep the previous plan shifted (AVP 200 x 60 s: 0.7 % of the steps)
START_SHARE = 0.99


class PlanError(ValueError):
    """Plan outputs that do not fit a layout, or an unknown normalization."""


def origin(layout: SplineLayout, coefs: np.ndarray) -> np.ndarray:
    """Value at t = 0 of plans (..., sections, order + 1): shape (...)."""
    return coefs.reshape(*coefs.shape[:-2], -1) @ basis_matrix(layout, np.array([0.0]))[0]


def to_relative(layout, coefs: np.ndarray, variables, relative=RELATIVE):
    """Plans (n, V, S, M + 1) with each relative variable measured from its value at t = 0.

    Returns the moved plans and the origins (n, V) taken off (0 for the others).
    A constant moves only the offsets (order 0) of every section.
    """
    shift = np.zeros(coefs.shape[:2])
    for v, name in enumerate(variables):
        if name in relative:
            shift[:, v] = origin(layout, coefs[:, v])
    return from_relative(coefs, -shift), shift


def from_relative(coefs: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Plans (n, V, S, M + 1) moved by shift (n, V) in value: back from the relative frame."""
    out = np.array(coefs, dtype=float, copy=True)
    out[..., 0] += shift[:, :, None]
    return out


def _share(held: np.ndarray) -> bool:
    return len(held) > 0 and float(np.mean(held)) >= START_SHARE


@dataclass(frozen=True)
class PlanSpace:
    """Continuity and known starts of plans with `layout` and `variables`, and the weighting.

    starts: variable index -> feature index whose value the plan starts at;
    relative variables start at 0 (index -1). start_mean: mean of those
    features on the training data (what SHAP's base value holds for them).
    scale: (V * C,) each coefficient's half range on the training data, the metric
    of the projection (None: the trajectory's L2 norm).
    """

    layout: SplineLayout
    variables: tuple[str, ...]
    continuity: int = 0
    normalization: str = DEFAULT_NORMALIZATION
    starts: dict[int, int] = field(default_factory=dict)
    start_mean: dict[int, float] = field(default_factory=dict)
    scale: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.normalization not in NORMALIZATIONS:
            raise PlanError(
                f"normalization must be one of {NORMALIZATIONS}, got {self.normalization!r}"
            )

    @classmethod
    def fit(cls, layout, variables, feature_names, X, Y, continuity=0, normalization=None):
        """The space of training plans Y (n, V * S * (M + 1)) seen with features X (n, F).

        A variable's start is pinned to a feature (START_FEATURES) when START_SHARE of
        the training plans start at it within START_TOLERANCE of the variable's range,
        or to 0 for a relative variable that as many start at 0.
        """
        variables = tuple(variables)
        coefs = np.asarray(Y, dtype=float).reshape(len(Y), len(variables), layout.n_sections, -1)
        if coefs.shape[-1] != layout.order + 1:
            raise PlanError(f"outputs do not match the layout's order {layout.order}")
        X = np.asarray(X, dtype=float)
        starts, means = {}, {}
        for v, name in enumerate(variables):
            x0 = origin(layout, coefs[:, v])
            spread = max(float(np.ptp(coefs[:, v, :, 0])), 1e-9)
            if name in RELATIVE and _share(np.abs(x0) <= START_TOLERANCE * spread):
                starts[v] = -1
                continue
            for feature, var in START_FEATURES.items():
                if var == name and feature in feature_names:
                    f = list(feature_names).index(feature)
                    if _share(np.abs(x0 - X[:, f]) <= START_TOLERANCE * spread):
                        starts[v], means[v] = f, float(X[:, f].mean())
                        break
        from exampc.learning.dataset import Normalizer  # here: dataset imports this module

        # the projection's metric is each coefficient's own spread whatever the learners'
        # weighting: per variable it moved the small high-order terms by many times their
        # range (AVP 32 x 30 s: w's coefficient skill 0.36 -> -11)
        scale = tuple(map(float, Normalizer().fit(np.asarray(Y, dtype=float)).scale_))
        normalization = normalization or DEFAULT_NORMALIZATION
        return cls(layout, variables, continuity, normalization, starts, means, scale)

    @cached_property
    def _maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per variable the projection P (V, C, C), start map g (V, C) and its feature (V,);
        built once (an SVD and a pseudo-inverse per variable), not on every prediction."""
        V, C = len(self.variables), self.layout.n_coef
        P, G, feat = np.empty((V, C, C)), np.zeros((V, C)), np.full(V, -1)
        for v in range(V):
            own = slice(v * C, (v + 1) * C)
            weights = None if self.scale is None else 1.0 / np.array(self.scale[own])
            start = v in self.starts
            P[v], g = projection(self.layout, self.continuity, start, weights)
            if start:
                feat[v] = self.starts[v]
                G[v] = g if self.starts[v] >= 0 else 0.0  # relative: starts at 0
        return P, G, feat

    def project(self, Y: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Predicted plans Y (n, V * C) made continuous and started where the start is known."""
        P, G, feat = self._maps
        n = len(Y)
        coefs = np.asarray(Y, dtype=float).reshape(n, len(self.variables), -1)
        out = np.einsum("vij,nvj->nvi", P, coefs)
        X = np.asarray(X, dtype=float).reshape(n, -1)
        for v in np.flatnonzero(feat >= 0):
            out[:, v] += X[:, feat[v], None] * G[v][None, :]
        return out.reshape(n, -1)

    def explain_maps(self) -> tuple[np.ndarray, dict[int, tuple[np.ndarray, float]]]:
        """The projection as one linear map on all outputs (O, O) and, per start feature, the
        outputs it adds per unit (O,) with its training mean: what maps SHAP values of the
        raw outputs onto the projected ones."""
        P, G, feat = self._maps
        V, C = P.shape[:2]
        full = np.zeros((V * C, V * C))
        added: dict[int, tuple[np.ndarray, float]] = {}
        for v in range(V):
            full[v * C : (v + 1) * C, v * C : (v + 1) * C] = P[v]
            if feat[v] >= 0:
                f = int(feat[v])
                vector = added.get(f, (np.zeros(V * C), self.start_mean[v]))[0]
                vector[v * C : (v + 1) * C] += G[v]
                added[f] = (vector, self.start_mean[v])
        return full, added

    def output_groups(self) -> np.ndarray | None:
        """Per output column, the group sharing one scale in the learners' normalization."""
        if self.normalization == "coefficient":
            return None
        return np.repeat(np.arange(len(self.variables)), self.layout.n_coef)

    def to_dict(self) -> dict:
        return {
            "layout": self.layout.to_dict(),
            "variables": list(self.variables),
            "continuity": self.continuity,
            "normalization": self.normalization,
            "starts": [[int(v), int(f)] for v, f in self.starts.items()],
            "start_mean": [[int(v), float(m)] for v, m in self.start_mean.items()],
            "scale": None if self.scale is None else list(self.scale),
        }

    @classmethod
    def from_dict(cls, d: dict) -> PlanSpace:
        return cls(
            SplineLayout.from_dict(d["layout"]),
            tuple(d["variables"]),
            int(d["continuity"]),
            d["normalization"],
            {int(v): int(f) for v, f in d["starts"]},
            {int(v): float(m) for v, m in d["start_mean"]},
            None if d.get("scale") is None else tuple(d["scale"]),
        )
