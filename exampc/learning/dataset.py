"""Learning datasets from closed-loop logs: features, OL coefficients, KPIs, split by run.

A dataset row is one instance (one control step). Features X are the `input_*`
columns the NMPC saw; trajectory outputs Y are the flattened open-loop
coefficients (variables, sections, order + 1) in `coef_names` order; KPI
outputs are the `kpi_*` columns.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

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
        )

    def coefs(self, Y: np.ndarray | None = None) -> np.ndarray:
        """Outputs (n, O) reshaped to coefficient arrays (n, V, S, M + 1)."""
        if self.target != "trajectory" or self.layout is None:
            raise DatasetError("coefficient arrays exist only for trajectory targets")
        Y = self.Y if Y is None else np.asarray(Y)
        shape = (len(self.variables), self.layout.n_sections, self.layout.order + 1)
        return Y.reshape(len(Y), *shape)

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
    log: ClosedLoopLog, target: str = "trajectory", kpis=None, solved_only: bool = True
) -> Dataset:
    """Dataset of a log: target "trajectory" (all OL coefficients) or "kpi".

    kpis: names (without kpi_) of the KPI outputs; default DEFAULT_KPIS where
    the log has them. solved_only: for trajectory targets, keep
    only instances whose kpi_status is SOLVED or ITERATION_LIMIT (after a failed
    solve the logged plan is the previous one shifted, not a solution to imitate).
    KPI targets keep every row: the monitor must learn the slow and failed solves too.
    """
    if target == "trajectory":
        if log.coefs is None:
            raise DatasetError("the log holds no OL coefficients (coef_* columns)")
        Y = log.coefs.reshape(len(log), -1)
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
    data = Dataset(
        X=np.asarray(log.features, dtype=float),
        Y=np.asarray(Y, dtype=float),
        run=np.asarray(log.run),
        t=np.asarray(log.t, dtype=float),
        feature_names=tuple(log.feature_names),
        output_names=names,
        target=target,
        layout=log.layout,
        variables=tuple(log.variables),
        bounds=dict(log.bounds),
    )
    if target == "trajectory" and solved_only and "status" in log.kpis:
        solved = np.isin(log.kpis["status"], (SolveStatus.SOLVED, SolveStatus.ITERATION_LIMIT))
        if not solved.any():
            raise DatasetError("no instance of the log was solved (kpi_status); nothing to imitate")
        data = data.subset(solved)
    return data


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

    A constant column maps to 0 (its scale is taken as 1).
    """

    def fit(self, A, y=None) -> Normalizer:
        A = np.asarray(A, dtype=float)
        lo, hi = A.min(axis=0), A.max(axis=0)
        self.center_ = 0.5 * (hi + lo)
        half = 0.5 * (hi - lo)
        self.scale_ = np.where(half > 1e-12 * np.maximum(1.0, np.abs(self.center_)), half, 1.0)
        return self

    def transform(self, A) -> np.ndarray:
        return (np.asarray(A, dtype=float) - self.center_) / self.scale_

    def inverse_transform(self, A) -> np.ndarray:
        return np.asarray(A, dtype=float) * self.scale_ + self.center_

    def fit_transform(self, A, y=None) -> np.ndarray:
        return self.fit(A).transform(A)
