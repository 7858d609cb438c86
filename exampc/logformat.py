"""The operational log: closed-loop runs, one row per control step.

This is the contract between whatever produces closed-loop data (the built-in
simulations, a user's own NMPC) and whatever learns from it. As a table the
columns are: `run`, `t` (s), `input_*` features, `kpi_*` KPIs, the open-loop
plan as `coef_<var>_<section>_<order>`, and any further numeric columns kept
as they are (`plant_x`, ...). The spline layout, variable names and bounds
travel beside the rows as metadata.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from exampc.spline import SplineLayout, coef_names

FEATURE_PREFIX = "input_"
KPI_PREFIX = "kpi_"
COEF_PREFIX = "coef_"
SAMPLE_PREFIX = "ol_"
METADATA_KEY = "exampc"
REQUIRED_KPIS = ("cost", "solve_time")
# The features that measure the NMPC's own states, with the planned variable each follows
# along a plan and the gain (input_refv_error = vx - v_ref moves with vx, the reference held).
STATE_FEATURES: dict[str, tuple[str, float]] = {
    "input_vx": ("vx", 1.0),
    "input_vy": ("vy", 1.0),
    "input_yawrate": ("r", 1.0),
    "input_w": ("w", 1.0),
    "input_theta": ("theta", 1.0),
    "input_steer": ("delta", 1.0),
    "input_throttle": ("t_r", 1.0),
    "input_refv_error": ("vx", 1.0),
}


def control_period(run: np.ndarray, t: np.ndarray) -> float | None:
    """The median step of t (s) between consecutive rows of the same run: the control
    period a log shows; None where no run has two rows."""
    _, inverse = np.unique(run, return_inverse=True)
    order = np.argsort(inverse, kind="stable")  # each run's rows together, in their order
    steps = np.diff(t[order])[inverse[order][1:] == inverse[order][:-1]]
    return float(np.round(np.median(steps), 12)) if steps.size else None  # 0.1, not 0.1000..09


def moved_features(
    feature_names: tuple[str, ...], variables: tuple[str, ...]
) -> dict[str, tuple[str, float]]:
    """The STATE_FEATURES among feature_names whose variable is planned: what moves along a plan."""
    return {f: m for f, m in STATE_FEATURES.items() if f in feature_names and m[0] in variables}


class SolveStatus(IntEnum):
    """Codes of the `kpi_status` column."""

    SOLVED = 0  # converged to tolerance
    ITERATION_LIMIT = 1  # stopped at the iteration cap; the plan is the last iterate
    INFEASIBLE = 2  # the solver reported infeasibility; the previous plan was shifted
    FAILED = 3  # any other solver failure; the previous plan was shifted


@dataclass
class ClosedLoopLog:
    """Arrays of one or more closed-loop runs, n rows in all.

    run: (n,) run ids. t: (n,) time in s, increasing within a run.
    features: (n, F) what the NMPC saw, named by feature_names (full column
    names, input_*). kpis: name (without kpi_) ->
    (n,) array; cost and solve_time (s) at least. coefs: (n, V, S, M + 1) open-loop
    plan on `layout`, variables named by `variables`, or None. bounds: variable ->
    (lower, upper) for the hull checks. extra: further numeric columns.
    meta: free metadata (scenario kind, tuning, control period in s, ...).
    """

    run: np.ndarray
    t: np.ndarray
    features: np.ndarray
    feature_names: tuple[str, ...]
    kpis: dict[str, np.ndarray]
    layout: SplineLayout
    variables: tuple[str, ...]
    coefs: np.ndarray | None = None
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def runs(self) -> np.ndarray:
        """Distinct run ids in order of first appearance."""
        _, first = np.unique(self.run, return_index=True)
        return self.run[np.sort(first)]

    def metadata(self) -> dict[str, Any]:
        """The JSON-able metadata that travels beside the rows."""
        return {
            "layout": self.layout.to_dict(),
            "variables": list(self.variables),
            "bounds": {k: [float(lo), float(hi)] for k, (lo, hi) in self.bounds.items()},
            **self.meta,
        }

    def to_frame(self):
        """The log as a pandas DataFrame in the upload column format."""
        import pandas as pd

        cols: dict[str, np.ndarray] = {"run": np.asarray(self.run), "t": np.asarray(self.t)}
        for j, name in enumerate(self.feature_names):
            cols[name] = self.features[:, j]
        for name, values in self.kpis.items():
            cols[KPI_PREFIX + name] = np.asarray(values)
        if self.coefs is not None:
            flat = self.coefs.reshape(len(self), -1)
            for j, name in enumerate(coef_names(self.layout, self.variables)):
                cols[name] = flat[:, j]
        cols.update(self.extra)
        return pd.DataFrame(cols)

    def write_parquet(self, path) -> None:
        """Write the upload format: rows plus metadata in Parquet's key-value metadata, each
        page with its CRC so that corrupted bytes are found when the file is read."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pandas(self.to_frame(), preserve_index=False)
        meta = dict(table.schema.metadata or {})
        meta[METADATA_KEY.encode()] = json.dumps(self.metadata()).encode()
        pq.write_table(table.replace_schema_metadata(meta), path, write_page_checksum=True)

    @staticmethod
    def concat(logs: list[ClosedLoopLog]) -> ClosedLoopLog:
        """Stack logs that share layout, variables and features (e.g. runs of a campaign)."""
        if not logs:
            raise ValueError("no logs to concatenate")
        head = logs[0]
        for other in logs[1:]:
            if (other.layout, other.variables, other.feature_names) != (
                head.layout,
                head.variables,
                head.feature_names,
            ):
                raise ValueError("logs differ in layout, variables or features")
        cat = np.concatenate
        return ClosedLoopLog(
            run=cat([g.run for g in logs]),
            t=cat([g.t for g in logs]),
            features=cat([g.features for g in logs]),
            feature_names=head.feature_names,
            kpis={k: cat([g.kpis[k] for g in logs]) for k in head.kpis},
            layout=head.layout,
            variables=head.variables,
            coefs=None if head.coefs is None else cat([g.coefs for g in logs]),
            bounds=head.bounds,
            extra={k: cat([g.extra[k] for g in logs]) for k in head.extra},
            meta=head.meta,
        )
