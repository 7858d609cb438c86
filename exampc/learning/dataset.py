"""Learning datasets from closed-loop logs: features, OL coefficients, KPIs, split by run.

A dataset row is one instance (one control step). Features X are the `input_*`
columns the NMPC saw; trajectory outputs Y are the flattened open-loop
coefficients (variables, sections, order + 1) in `coef_names` order; KPI
outputs are the `kpi_*` columns.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from exampc.learning.plan import from_relative, previous_plan_names, to_relative
from exampc.logformat import ClosedLoopLog, SolveStatus
from exampc.spline import SplineLayout, coef_names, decode

# what a KPI monitor forecasts by default: cost, wall and CPU solve time (s), SQP iterations
DEFAULT_KPIS = ("cost", "solve_time", "solve_cpu", "sqp_iter")


class DatasetError(ValueError):
    """A log or an array that cannot be turned into a learning dataset."""


@dataclass(frozen=True)
class Dataset:
    """Instances of one or more runs, ready for an estimator.

    X: (n, F) features. Y: (n, O) outputs in physical units. run: (n,) run ids.
    t: (n,) time in s. target: "trajectory" (Y = coefficients) or "kpi".
    layout, variables, bounds: the spline embedding of Y for trajectory targets.
    origin: (n, V) for trajectory targets, each plan's value at t = 0 taken off
    the relative variables (`exampc.learning.plan.to_relative`): Y is in the
    frame that repeats along a path, `absolute_coefs` undoes it.
    """

    X: np.ndarray
    Y: np.ndarray
    run: np.ndarray
    t: np.ndarray
    feature_names: tuple[str, ...]
    output_names: tuple[str, ...]
    target: str
    layout: SplineLayout | None = None
    variables: tuple[str, ...] = ()
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    origin: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.X)

    def subset(self, mask: np.ndarray) -> Dataset:
        """The instances selected by a boolean mask or index array, metadata kept."""
        return Dataset(
            X=self.X[mask],
            Y=self.Y[mask],
            run=self.run[mask],
            t=self.t[mask],
            feature_names=self.feature_names,
            output_names=self.output_names,
            target=self.target,
            layout=self.layout,
            variables=self.variables,
            bounds=self.bounds,
            origin=None if self.origin is None else self.origin[mask],
        )

    def select_features(self, names) -> Dataset:
        """The instances with only the named features, in that order."""
        missing = [f for f in names if f not in self.feature_names]
        if missing:
            raise DatasetError(f"no feature {missing[0]!r}; features are {self.feature_names}")
        keep = [self.feature_names.index(f) for f in names]
        return replace(self, X=self.X[:, keep], feature_names=tuple(names))

    def coefs(self, Y: np.ndarray | None = None) -> np.ndarray:
        """Outputs (n, O) reshaped to coefficient arrays (n, V, S, M + 1)."""
        if self.target != "trajectory" or self.layout is None:
            raise DatasetError("coefficient arrays exist only for trajectory targets")
        Y = self.Y if Y is None else np.asarray(Y)
        shape = (len(self.variables), self.layout.n_sections, self.layout.order + 1)
        return Y.reshape(len(Y), *shape)

    def absolute_coefs(self, Y: np.ndarray | None = None) -> np.ndarray:
        """Coefficient arrays (n, V, S, M + 1) of Y (default: the NMPC's) back in the log's
        frame: the relative variables moved to where each instance's plan starts."""
        coefs = self.coefs(Y)
        return coefs if self.origin is None else from_relative(coefs, self.origin)

    def plan(self, variable: str, t) -> np.ndarray:
        """The planned `variable` at times t (s) of the horizon, decoded from Y: (n, len(t)).

        For explaining a plan where the OCP pins it, e.g. its start: a target of its own.
        """
        if variable not in self.variables:
            raise DatasetError(f"no planned variable {variable!r}; variables are {self.variables}")
        coefs = self.coefs()[:, self.variables.index(variable)]
        return decode(self.layout, coefs, np.atleast_1d(np.asarray(t, dtype=float)))

    def bound_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bound per variable (+-inf where a variable has none)."""
        lo = np.array([self.bounds.get(v, (-np.inf, np.inf))[0] for v in self.variables])
        hi = np.array([self.bounds.get(v, (-np.inf, np.inf))[1] for v in self.variables])
        return lo.astype(float), hi.astype(float)


def from_log(
    log: ClosedLoopLog,
    target: str = "trajectory",
    kpis=None,
    solved_only: bool = True,
    previous_plan: bool = False,
) -> Dataset:
    """Dataset of a log: target "trajectory" (all OL coefficients) or "kpi".

    previous_plan: trajectory targets, the run's previous plan (its coefficients in the
    relative frame) added as features `prev_plan_<var>_<section>_<k>`: what the NMPC
    is warm-started from, known before the solve (`previous_plan_features`).

    kpis: names (without kpi_) of the KPI outputs; default DEFAULT_KPIS where
    the log has them. solved_only: for trajectory targets, keep
    only instances whose kpi_status is SOLVED or ITERATION_LIMIT (after a failed
    solve the logged plan is the previous one shifted, not a solution to imitate).
    KPI targets keep every row: the monitor must learn the slow and failed solves too.
    Trajectory outputs are in the relative frame (see Dataset.origin).
    """
    origin = None
    if target == "trajectory":
        if log.coefs is None:
            raise DatasetError("the log holds no OL coefficients (coef_* columns)")
        coefs, origin = to_relative(log.layout, np.asarray(log.coefs), log.variables)
        Y = coefs.reshape(len(log), -1)
        names = tuple(coef_names(log.layout, log.variables))
    elif target == "kpi":
        # an optional KPI some steps lack (NaN: kpi_solve_cpu of a log that timed only some)
        # is left out of the default rather than refused
        wanted = kpis or [
            k for k in DEFAULT_KPIS if k in log.kpis and np.isfinite(log.kpis[k]).all()
        ]
        missing = [k for k in wanted if k not in log.kpis]
        if missing:
            have = list(log.kpis)
            raise DatasetError(f"the log has no KPI column kpi_{missing[0]}; it has {have}")
        gaps = [k for k in wanted if not np.isfinite(np.asarray(log.kpis[k], dtype=float)).all()]
        if gaps:
            raise DatasetError(f"the KPI column kpi_{gaps[0]} holds NaN or inf values")
        Y = np.column_stack([np.asarray(log.kpis[k], dtype=float) for k in wanted])
        names = tuple(f"kpi_{k}" for k in wanted)
    else:
        raise DatasetError(f"target must be 'trajectory' or 'kpi', got {target!r}")
    if not np.all(np.isfinite(log.features)):
        raise DatasetError("features hold NaN or inf values; clean the log first")
    X, feature_names = np.asarray(log.features, dtype=float), tuple(log.feature_names)
    if previous_plan:
        if target != "trajectory":
            raise DatasetError("previous plans are features of approximate NMPCs (trajectory)")
        X, feature_names = previous_plan_features(log, X, feature_names, Y)
    data = Dataset(
        X=X,
        Y=np.asarray(Y, dtype=float),
        run=np.asarray(log.run),
        t=np.asarray(log.t, dtype=float),
        feature_names=feature_names,
        output_names=names,
        target=target,
        layout=log.layout,
        variables=tuple(log.variables),
        bounds=dict(log.bounds),
        origin=origin,
    )
    if target == "trajectory" and solved_only and "status" in log.kpis:
        solved = np.isin(log.kpis["status"], (SolveStatus.SOLVED, SolveStatus.ITERATION_LIMIT))
        if not solved.any():
            raise DatasetError("no instance of the log was solved (kpi_status); nothing to imitate")
        data = data.subset(solved)
    return data


def previous_rows(run: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the row of its run's previous step (itself for a run's first), and whether
    it is a run's first step."""
    order = np.lexsort((t, run))
    first = np.ones(len(run), dtype=bool)
    first[order[1:]] = run[order[1:]] != run[order[:-1]]
    previous = np.empty(len(run), dtype=int)
    previous[order[1:]] = order[:-1]
    previous[order[0]] = order[0]
    previous[first] = np.flatnonzero(first)
    return previous, first


def previous_plan_features(
    log: ClosedLoopLog, X: np.ndarray, feature_names: tuple[str, ...], plans: np.ndarray
) -> tuple[np.ndarray, tuple[str, ...]]:
    """X with each row's previous plan of its run (plans: the log's rows, flattened, in the
    relative frame) appended, named `prev_plan_<var>_<section>_<k>`. A run's first step
    has none (the NMPC starts cold) and takes the mean of the other steps' previous plans;
    a client serving the model passes the plan of its own last step."""
    previous, first = previous_rows(np.asarray(log.run), np.asarray(log.t, dtype=float))
    columns = plans[previous].copy()
    columns[first] = plans[previous[~first]].mean(axis=0) if (~first).any() else plans.mean(0)
    names = previous_plan_names(log.layout, log.variables)
    return np.hstack([X, columns]), (*feature_names, *names)


@dataclass(frozen=True)
class Split:
    """Train / validation / test datasets with disjoint runs."""

    train: Dataset
    validation: Dataset
    test: Dataset


def split_by_run(data: Dataset, fractions=(0.64, 0.16, 0.20), seed: int = 0) -> Split:
    """Split 64/16/20 by run, never by instance (instances of one run are near copies).

    Needs at least three runs; each part gets at least one run.
    """
    runs = np.unique(data.run)
    if len(runs) < 3:
        raise DatasetError(f"a split by run needs at least 3 runs, the dataset has {len(runs)}")
    order = np.random.default_rng(seed).permutation(runs)
    n_train = max(1, round(fractions[0] * len(runs)))
    n_val = max(1, round(fractions[1] * len(runs)))
    n_train = min(n_train, len(runs) - 1 - n_val)
    parts = np.split(order, [n_train, n_train + n_val])
    return Split(*(data.subset(np.isin(data.run, p)) for p in parts))


class Normalizer:
    """Per-column affine map to [-1, 1] fitted on training data (scikit-learn transformer).

    A constant column maps to 0 (its scale is taken as 1). groups: optional
    label per column; columns of one group share the largest of their scales
    (each keeps its own center), so that within a group a column weighs by its size.
    """

    def __init__(self, groups=None):
        self.groups = groups

    def fit(self, A, y=None) -> Normalizer:
        A = np.asarray(A, dtype=float)
        lo, hi = A.min(axis=0), A.max(axis=0)
        self.center_ = 0.5 * (hi + lo)
        half = 0.5 * (hi - lo)
        if self.groups is not None:
            groups = np.asarray(self.groups)
            if groups.shape != half.shape:
                raise DatasetError(f"{groups.size} normalization groups for {half.size} columns")
            half = np.array([half[groups == g].max() for g in groups])
        self.scale_ = np.where(half > 1e-12 * np.maximum(1.0, np.abs(self.center_)), half, 1.0)
        return self

    def transform(self, A) -> np.ndarray:
        return (np.asarray(A, dtype=float) - self.center_) / self.scale_

    def inverse_transform(self, A) -> np.ndarray:
        return np.asarray(A, dtype=float) * self.scale_ + self.center_

    def fit_transform(self, A, y=None) -> np.ndarray:
        return self.fit(A).transform(A)
