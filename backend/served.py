"""Trained models as the API serves them: loaded once from the store, kept in an LRU per id.

A model row's artifact is read with `exampc.learning.serialize.load_model`; its
in-domain indicator is the artifact of the row named by `params["domain_id"]`.
"""

from __future__ import annotations

import gc
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from exampc.backend.errors import NotFound, Unprocessable
from exampc.store.db import Store
from exampc.store.models import Model
from starlette.concurrency import run_in_threadpool

from exampc.learning.monitor import DomainIndicator, over_budget_probability, previous_kpi_inputs
from exampc.learning.serialize import load_model
from exampc.spline import SplineLayout, basis_matrix

MAX_BATCH = 1000  # instances per prediction request
BASES_KEPT = 32  # spline bases of time grids a client asked for, cached per model
INLINE_BATCH = 16  # instances a request computes on the event loop; larger batches go to a thread


def settle_heap() -> None:
    """Move what is loaded (libraries, models) out of the garbage collector's sight.

    A full collection walks every object of the process: with PyTorch, scikit-learn and
    a few models loaded, that is a pause of tens of milliseconds that some request waits
    through, the tail of the latency. What is loaded stays loaded, so it is frozen.
    """
    gc.unfreeze()  # what an evicted model left in reference cycles is collected first
    gc.collect()
    gc.freeze()


class Lru:
    """A small thread-safe least-recently-used map (cachetools' LRUCache behind a lock is
    slower on hits and misses: bench/bench_lru.py)."""

    def __init__(self, size: int):
        self.size = size
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: Hashable) -> bool:
        """Whether key is kept, without counting as a use."""
        return key in self._items

    def get(self, key: Hashable) -> Any | None:
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)
            return value

    def put(self, key: Hashable, value: Any) -> None:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)

    def get_or_make(self, key: Hashable, make: Callable[[], Any]) -> Any:
        """The value kept for key, or make()'s, then kept. make runs outside the lock (a slow
        one does not stall the hits); two threads missing together may both make it."""
        value = self.get(key)
        if value is None:
            value = make()
            self.put(key, value)
        return value


async def compute(work: Callable[[], Any], instances: int) -> Any:
    """Run work on the event loop when it is small (a thread hop costs more than the work),
    in the thread pool when a batch would hold the loop up."""
    return work() if instances <= INLINE_BATCH else await run_in_threadpool(work)


@dataclass
class Served:
    """A loaded model: the estimator, its metadata (names, layout, bounds) and its domain.

    Its SHAP results are kept in two LRUs of `explanations_kept` each: posted feature
    vectors (anyone can post new ones) apart from stored instances, so that a stream of
    posted vectors evicts only its own kind."""

    model_id: int
    kind: str
    estimator: Any
    meta: dict[str, Any]
    domain: DomainIndicator | None
    explanations_kept: int
    posted: Lru = field(init=False, repr=False)
    instances: Lru = field(init=False, repr=False)
    bases: Lru = field(default_factory=lambda: Lru(BASES_KEPT), repr=False)

    def __post_init__(self):
        self.posted = Lru(self.explanations_kept)
        self.instances = Lru(self.explanations_kept)

    @property
    def target(self) -> str:
        return self.meta["target"]

    @property
    def feature_names(self) -> tuple[str, ...]:
        return tuple(self.meta["feature_names"])

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(self.meta["output_names"])

    @cached_property
    def layout(self) -> SplineLayout:
        return SplineLayout.from_dict(self.meta["layout"])

    @property
    def variables(self) -> tuple[str, ...]:
        return tuple(self.meta["variables"])

    def decode(self, coefs: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Plans (..., sections, M + 1) at times (s): `spline.decode` with the basis of a time
        grid kept, as clients ask for the same grid again and again. LayoutError off the horizon."""
        basis = self.bases.get_or_make(times.tobytes(), lambda: basis_matrix(self.layout, times))
        flat = coefs.reshape(*coefs.shape[:-2], -1)
        return flat @ basis.T

    def previous_kpis(self, base_names) -> tuple[str, ...] | None:
        """The KPIs (without kpi_) this model takes from a run's previous step after the
        features base_names (`prev_kpi_*`): () for none, None when it takes other features."""
        return previous_kpi_inputs(self.feature_names, base_names)

    def with_previous_kpis(self, X: np.ndarray, previous: list[dict | None], base_names):
        """X (rows of the features base_names) with the previous-step KPIs this model takes:
        row i gets previous[i] (KPI -> value), a run's first step (None) the training fill."""
        wanted = self.previous_kpis(base_names) or ()
        if not wanted:
            return X
        fill = self.meta.get("previous_kpi_fill") or {}
        extra = [[(p if p is not None else fill).get(k, np.nan) for k in wanted] for p in previous]
        return np.hstack([X, np.array(extra, dtype=float).reshape(len(X), len(wanted))])

    def bound_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bound per variable, +-inf where a variable has none."""
        bounds = self.meta.get("bounds") or {}

        def side(v: str, i: int, default: float) -> float:
            value = (bounds.get(v) or [None, None])[i]
            return default if value is None else float(value)

        lo = np.array([side(v, 0, -np.inf) for v in self.variables])
        hi = np.array([side(v, 1, np.inf) for v in self.variables])
        return lo, hi

    @cached_property
    def first_step(self) -> dict[str, float]:
        """A warm-started approximate NMPC's previous-plan features at their training means:
        what an instance without a previous plan (a run's first step) takes, as in
        training; empty for other models."""
        plan = getattr(self.estimator, "plan", None)
        if plan is None or not getattr(plan, "previous", ()):
            return {}
        names = [self.feature_names[i] for i in plan.previous]
        return dict(zip(names, plan.previous_mean, strict=True))

    def warm_starts(self, instances: list[dict[str, float]]) -> list[str | None]:
        """Per instance, what a warm-started model starts from ("previous_plan" given, or
        "training_mean" where it gave none); None for other models."""
        first = self.first_step
        if not first:
            return [None] * len(instances)
        return [
            "training_mean" if first.keys().isdisjoint(row) else "previous_plan"
            for row in instances
        ]

    def matrix(self, instances: list[dict[str, float]]) -> np.ndarray:
        """Named feature values as the (n, F) matrix the estimator takes; a warm-started
        approximate NMPC's instance given none of the previous plan's features takes
        `first_step`'s."""
        names = self.feature_names
        wanted = frozenset(names)
        X = np.empty((len(instances), len(names)))
        first = self.first_step
        for i, row in enumerate(instances):
            if first and first.keys().isdisjoint(row):
                row = {**row, **first}
            if len(row) == len(names) and wanted.issuperset(row):
                X[i] = [row[n] for n in names]
                continue
            unknown = sorted(set(row) - wanted)
            missing = [n for n in names if n not in row]
            if unknown or missing:
                raise Unprocessable(
                    f"instance {i}: "
                    + (f"missing features {missing}; " if missing else "")
                    + (f"unknown features {unknown}; " if unknown else "")
                    + f"model {self.model_id} takes {list(names)}"
                )
            X[i] = [row[n] for n in names]
        return X

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Outputs (n, O) in physical units."""
        Y = np.asarray(self.estimator.predict(X), dtype=float).reshape(len(X), -1)
        if not np.isfinite(Y).all():
            bad = int(np.argmax(~np.isfinite(Y).all(axis=1)))
            raise Unprocessable(
                f"instance {bad}: model {self.model_id} gives no finite output for these "
                "features; they are far outside its training data"
            )
        return Y

    def forecasts(self, X: np.ndarray) -> list[dict[str, Any]]:
        """A KPI model's `Forecast` of each row of X: KPIs, domain, over-budget chance."""
        Y = self.predict(X)
        in_domain, ratio = self.in_domain(X)
        model = self.estimator
        chance = over_budget_probability(model, X)
        clipped = np.zeros(len(X), bool)
        if hasattr(model, "out_of_range"):  # a formula's inputs clipped to its training range
            clipped = model.out_of_range(X)
        names = self.output_names
        return [
            {
                "kpis": dict(zip(names, Y[i].tolist(), strict=True)),
                "in_domain": bool(in_domain[i] and not clipped[i]),
                "domain_ratio": float(ratio[i]) if np.isfinite(ratio[i]) else None,
                "over_budget_probability": None if chance is None else float(chance[i]),
                "inputs_clipped": bool(clipped[i]),
            }
            for i in range(len(X))
        ]

    def in_domain(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per instance: in the training domain, and distance / threshold (NaN: no indicator)."""
        if self.domain is None:
            return np.zeros(len(X), dtype=bool), np.full(len(X), np.nan)
        check = self.domain.check(X)
        return check.in_domain, check.ratio


class ModelCache:
    """Up to `size` loaded models, least recently used dropped first; safe across threads.
    Each keeps up to `explanations_kept` SHAP results of each kind (see `Served`)."""

    def __init__(self, store: Store, size: int, explanations_kept: int):
        self.store = store
        self.explanations_kept = explanations_kept
        self._loaded = Lru(size)

    def cached(self, model_id: int) -> Served | None:
        return self._loaded.get(model_id)

    async def aget(self, model_id: int) -> Served:
        """`get` for a coroutine: a hit on the loop, a load (store read, unpickling) in a thread."""
        served = self.cached(model_id)
        return served if served is not None else await run_in_threadpool(self.get, model_id)

    def get(self, model_id: int) -> Served:
        return self._loaded.get_or_make(model_id, lambda: self._load(model_id))

    def _load(self, model_id: int) -> Served:
        with self.store.read() as session:
            row = session.get(Model, model_id)
            if row is None:
                raise NotFound(f"model {model_id} does not exist")
            if row.artifact is None:
                raise Unprocessable(f"model {model_id} has no trained artifact")
            estimator, meta = load_model(row.artifact)
            domain = None
            domain_id = (row.params or {}).get("domain_id")
            if domain_id is not None:
                domain_row = session.get(Model, domain_id)
                if domain_row is not None and domain_row.artifact is not None:
                    domain = load_model(domain_row.artifact)[0]
        served = Served(model_id, row.kind, estimator, meta, domain, self.explanations_kept)
        settle_heap()  # the model's objects join what the collector no longer walks
        return served
