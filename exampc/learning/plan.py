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

Where the features hold the run's previous plan (`prev_plan_*`, what the NMPC is
warm-started from), the learners fit the NMPC's correction to that plan moved on
by one control period (`PlanSpace.warm`): the plan the NMPC returns is a converged
solve from that start, and with obstacles the start decides which local solution
it converges to (which side it passes on), which no other feature carries
(AVP, 100 runs x 60 s, extra trees: coefficient skill 0.87 learning the plan
from the same features, 0.94 for the moved plan alone, 0.986 for the two).
The warm start is linear in the features, so projection and SHAP stay affine.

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
from scipy.linalg import block_diag

from exampc.spline import SplineLayout, basis_matrix, coef_names, projection, shift_operator

PREVIOUS_PLAN = "prev_plan_"  # feature name prefix of a coefficient of the run's previous plan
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


def previous_plan_names(layout: SplineLayout, variables) -> tuple[str, ...]:
    """The features `prev_plan_<var>_<section>_<k>` of a run's previous plan, in output order."""
    return tuple(PREVIOUS_PLAN + n.removeprefix("coef_") for n in coef_names(layout, variables))


def previous_plan_values(layout: SplineLayout, variables, coefs: np.ndarray) -> np.ndarray:
    """The previous-plan features (V * S * (M + 1),) of one plan (V, S, M + 1) in the log's
    frame: its coefficients in the relative frame the learners see it in."""
    relative, _ = to_relative(layout, np.asarray(coefs, dtype=float)[None], tuple(variables))
    return relative.reshape(-1)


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
    previous: feature index of each output coefficient's value in the run's previous
    plan (empty: the features hold none); period: s, the control period the warm
    start moves it on by; previous_mean: those features' training means (SHAP's base).
    """

    layout: SplineLayout
    variables: tuple[str, ...]
    continuity: int = 0
    normalization: str = DEFAULT_NORMALIZATION
    starts: dict[int, int] = field(default_factory=dict)
    start_mean: dict[int, float] = field(default_factory=dict)
    scale: tuple[float, ...] | None = None
    previous: tuple[int, ...] = ()
    period: float | None = None
    previous_mean: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.normalization not in NORMALIZATIONS:
            raise PlanError(
                f"normalization must be one of {NORMALIZATIONS}, got {self.normalization!r}"
            )
        if self.previous:
            n_out = len(self.variables) * self.layout.n_coef
            if len(self.previous) != n_out or len(self.previous_mean) != n_out:
                raise PlanError(f"a warm start needs {n_out} previous-plan features")
            if self.period is None or not 0.0 < self.period < self.layout.horizon:
                raise PlanError(
                    f"the warm start's period must be in (0, {self.layout.horizon}) s, "
                    f"got {self.period}"
                )

    @classmethod
    def fit(
        cls, layout, variables, feature_names, X, Y, continuity=0, normalization=None, period=None
    ):
        """The space of training plans Y (n, V * S * (M + 1)) seen with features X (n, F).

        A variable's start is pinned to a feature (START_FEATURES) when START_SHARE of
        the training plans start at it within START_TOLERANCE of the variable's range,
        or to 0 for a relative variable that as many start at 0. With a control period
        (s) and every coefficient of the previous plan among the features, the plans are
        learned as corrections to that plan moved on by the period (`warm`).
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
        names = previous_plan_names(layout, variables)
        previous, previous_mean = (), ()
        # a log sampled a horizon apart or more has no plan left to move on: no warm start
        moves = period is not None and 0.0 < period < layout.horizon
        if moves and all(n in feature_names for n in names):
            previous = tuple(list(feature_names).index(n) for n in names)
            previous_mean = tuple(map(float, X[:, list(previous)].mean(axis=0)))
        else:
            period = None
        return cls(
            layout, variables, continuity, normalization, starts, means, scale,
            previous, None if period is None else float(period), previous_mean,
        )  # fmt: skip

    @cached_property
    def _warm_map(self) -> np.ndarray:
        """Per variable the map (V, C, C) of its previous plan to the warm start: moved on by
        the period, a relative variable's start taken back to 0."""
        C = self.layout.n_coef
        shift = shift_operator(self.layout, self.period)
        at_zero = basis_matrix(self.layout, np.array([0.0]))[0]
        offsets = np.zeros(C)
        offsets[:: self.layout.order + 1] = 1.0  # a constant moves every section's offset
        rezero = np.eye(C) - np.outer(offsets, at_zero)
        return np.array([rezero @ shift if v in RELATIVE else shift for v in self.variables])

    def warm(self, X: np.ndarray) -> np.ndarray:
        """The warm start of each instance (n, V * C): the previous plan among its features
        moved on by one period; zeros where the features hold no previous plan."""
        X = np.asarray(X, dtype=float)
        X = X.reshape(-1, X.shape[-1])
        V, C = len(self.variables), self.layout.n_coef
        if not self.previous:
            return np.zeros((len(X), V * C))
        plans = X[:, list(self.previous)].reshape(len(X), V, C)
        return np.einsum("vij,nvj->nvi", self._warm_map, plans).reshape(len(X), -1)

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
        """Predicted plans Y (n, V * C) made continuous and started where the start is known;
        with a warm start, Y are the learners' corrections to it (the plan is warm + Y)."""
        Y = np.asarray(Y, dtype=float).reshape(len(Y), -1)
        return self.reproject(Y + self.warm(X) if self.previous else Y, X)

    def reproject(self, Y: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Plans Y (n, V * C), not corrections, projected: idempotent, so a plan already in the
        space (up to rounding) stays where it is."""
        P, G, feat = self._maps
        n = len(Y)
        coefs = np.asarray(Y, dtype=float).reshape(n, len(self.variables), -1)
        out = np.einsum("vij,nvj->nvi", P, coefs)
        X = np.asarray(X, dtype=float).reshape(n, -1)
        for v in np.flatnonzero(feat >= 0):
            out[:, v] += X[:, feat[v], None] * G[v][None, :]
        return out.reshape(n, -1)

    def explain_maps(self) -> tuple[np.ndarray, dict[int, tuple[np.ndarray, float]]]:
        """The projection as one linear map on all outputs (O, O) and, per start or
        previous-plan feature, the outputs it adds per unit (O,) with its training mean:
        what maps SHAP values of the raw outputs onto the projected ones."""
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
        if self.previous:
            through = full @ block_diag(*self._warm_map)  # column j: a unit of coefficient j
            for j, f in enumerate(self.previous):
                added[f] = (through[:, j].copy(), self.previous_mean[j])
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
            "previous": list(self.previous),
            "period": self.period,
            "previous_mean": list(self.previous_mean),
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
            tuple(int(f) for f in d.get("previous", ())),
            None if d.get("period") is None else float(d["period"]),
            tuple(float(m) for m in d.get("previous_mean", ())),
        )
