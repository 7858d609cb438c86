"""Repository functions: closed-loop logs in and out of the store.

A log is stored as a dataset in one transaction; runs of a campaign or of a
live run are added to a dataset as they come. Reading a dataset back gives the
same ClosedLoopLog (arrays are stored as float64, so exactly).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from exampc.ingest import Overrides, check_name, read_file, read_log_bytes
from exampc.logformat import ClosedLoopLog
from exampc.spline import SplineLayout
from store.db import Store
from store.models import Dataset, Instance, Run
from store.settings import get_settings

INSERT_CHUNK = 5000  # instances per INSERT batch


class StoreError(LookupError):
    """A dataset, run or instance that does not exist or does not fit."""


@dataclass(frozen=True)
class DatasetSchema:
    """What every run of a dataset shares; taken from a log."""

    layout: SplineLayout
    variables: tuple[str, ...]
    feature_names: tuple[str, ...]
    kpi_names: tuple[str, ...]
    extra_names: tuple[str, ...]
    has_coefs: bool

    @classmethod
    def of(cls, log: ClosedLoopLog) -> DatasetSchema:
        return cls(
            log.layout,
            tuple(log.variables),
            tuple(log.feature_names),
            tuple(log.kpis),
            tuple(log.extra),
            log.coefs is not None,
        )

    @classmethod
    def of_row(cls, row: Dataset) -> DatasetSchema:
        return cls(
            SplineLayout.from_dict(row.layout),
            tuple(row.variables),
            tuple(row.feature_names),
            tuple(row.kpi_names),
            tuple(row.extra_names),
            row.has_coefs,
        )


def _blob(values: np.ndarray) -> bytes:
    return np.ascontiguousarray(values, dtype="<f8").tobytes()


def _unblob(rows: list[bytes | None], width: int) -> np.ndarray:
    if not rows or width == 0:
        return np.empty((len(rows), width))
    return np.frombuffer(b"".join(rows), dtype="<f8").reshape(len(rows), width)


# -- writing -----------------------------------------------------------------
@dataclass(frozen=True)
class Upload:
    """A log validated whole, ready to be stored as a dataset named `name` from `source`."""

    log: ClosedLoopLog
    name: str
    source: str

    def store(self, session: Session) -> int:
        """Add it as a new dataset in session's transaction; returns the dataset id."""
        return add_dataset(session, self.log, self.name, self.source)


def validate_upload(
    data: bytes,
    filename: str,
    overrides: Overrides | None = None,
    name: str | None = None,
    sidecar: bytes | None = None,
    max_bytes: int | None = None,
) -> Upload:
    """The one validation of every way in (the API's upload, `exampc ingest`, the ingest
    job): the file name, the dataset name (default: the file's stem) and the whole log.
    A refusal raises exampc.ingest.LogError naming the file, row and column."""
    limit = max_bytes or get_settings().upload_max_bytes
    log = read_log_bytes(data, filename, sidecar, overrides, limit)
    name = check_name(name, "dataset name", filename) if name else Path(filename).stem
    return Upload(log, name, filename)


def validate_file(
    path: str | Path,
    overrides: Overrides | None = None,
    name: str | None = None,
    max_bytes: int | None = None,
) -> Upload:
    """validate_upload of the file at path and its sidecar `<path>.json`."""
    limit = max_bytes or get_settings().upload_max_bytes
    data, sidecar = read_file(path, limit)
    return validate_upload(data, Path(path).name, overrides, name, sidecar, limit)


def ingest_file(
    store: Store,
    path: str | Path,
    overrides: Overrides | None = None,
    name: str | None = None,
    max_bytes: int | None = None,
) -> int:
    """Validate the log file at path whole, then store it as a dataset; returns its id.

    A refused file raises exampc.ingest.LogError and leaves the store unchanged.
    """
    upload = validate_file(path, overrides, name, max_bytes)
    with store.write() as session:
        return upload.store(session)


def create_dataset(session: Session, log: ClosedLoopLog, name: str, source: str) -> Dataset:
    """A new empty dataset shaped like log (its layout, variables, features, KPIs, bounds)."""
    schema = DatasetSchema.of(log)
    row = Dataset(
        name=name,
        source=source,
        layout=schema.layout.to_dict(),
        variables=list(schema.variables),
        feature_names=list(schema.feature_names),
        kpi_names=list(schema.kpi_names),
        extra_names=list(schema.extra_names),
        has_coefs=schema.has_coefs,
        bounds={k: [float(lo), float(hi)] for k, (lo, hi) in log.bounds.items()},
        meta=log.meta,
        n_runs=0,
        n_instances=0,
    )
    session.add(row)
    session.flush()
    return row


def add_dataset(session: Session, log: ClosedLoopLog, name: str, source: str) -> int:
    """Store every run of log as a new dataset; returns its id. Commit is the caller's."""
    dataset = create_dataset(session, log, name, source)
    for label in log.runs:
        rows = np.flatnonzero(log.run == label)
        add_run(session, dataset.id, str(label), _select(log, rows))
    return dataset.id


def add_run(
    session: Session,
    dataset_id: int,
    label: str,
    log: ClosedLoopLog,
    scenario: dict | None = None,
    live: bool = False,
) -> int:
    """Add one run (all rows of log) to a dataset; returns the run id.

    scenario: what was simulated; the run's end reason is taken from
    log.meta["end_reasons"] where the closed loop wrote one.
    """
    end_reason = log.meta.get("end_reasons", {}).get(label)
    run = Run(
        dataset_id=dataset_id,
        label=label,
        scenario=scenario,
        end_reason=end_reason,
        live=live,
        n_instances=0,
    )
    session.add(run)
    session.flush()
    append_instances(session, run.id, log)
    session.get(Dataset, dataset_id).n_runs += 1
    return run.id


def append_instances(session: Session, run_id: int, log: ClosedLoopLog) -> int:
    """Append the rows of log to a run (a live one, or a new one); returns rows added."""
    run = session.get(Run, run_id)
    if run is None:
        raise StoreError(f"run {run_id} does not exist")
    dataset = session.get(Dataset, run.dataset_id)
    want, got = DatasetSchema.of_row(dataset), DatasetSchema.of(log)
    if want != got:
        raise StoreError(f"the log does not fit dataset {dataset.id}: it has {got}, not {want}")
    if len(log) == 0:
        return 0
    if run.t_end is not None and log.t[0] <= run.t_end:
        raise StoreError(f"run {run_id} ends at t={run.t_end} s; appended rows must come later")
    n = len(log)
    kpis = np.column_stack([log.kpis[k] for k in want.kpi_names])
    coefs = None if log.coefs is None else log.coefs.reshape(n, -1)
    extra = np.column_stack([log.extra[k] for k in want.extra_names]) if want.extra_names else None
    first = run.n_instances
    rows = [
        {
            "dataset_id": dataset.id,
            "run_id": run_id,
            "step": first + i,
            "t": float(log.t[i]),
            "cost": float(log.kpis["cost"][i]),
            "solve_time": float(log.kpis["solve_time"][i]),
            "features": _blob(log.features[i]),
            "kpis": _blob(kpis[i]),
            "coefs": None if coefs is None else _blob(coefs[i]),
            "extra": None if extra is None else _blob(extra[i]),
        }
        for i in range(n)
    ]
    for start in range(0, n, INSERT_CHUNK):
        session.execute(Instance.__table__.insert(), rows[start : start + INSERT_CHUNK])
    run.n_instances += n
    run.t_end = float(log.t[-1])
    dataset.n_instances += n
    return n


def finish_run(session: Session, run_id: int) -> None:
    """Mark a live run as complete."""
    session.get(Run, run_id).live = False


def _select(log: ClosedLoopLog, rows: np.ndarray) -> ClosedLoopLog:
    return ClosedLoopLog(
        run=log.run[rows],
        t=log.t[rows],
        features=log.features[rows],
        feature_names=log.feature_names,
        kpis={k: v[rows] for k, v in log.kpis.items()},
        layout=log.layout,
        variables=log.variables,
        coefs=None if log.coefs is None else log.coefs[rows],
        bounds=log.bounds,
        extra={k: v[rows] for k, v in log.extra.items()},
        meta=log.meta,
    )


# -- reading -----------------------------------------------------------------
def get_dataset(session: Session, dataset_id: int) -> Dataset:
    dataset = session.get(Dataset, dataset_id)
    if dataset is None:
        raise StoreError(f"dataset {dataset_id} does not exist")
    return dataset


def read_dataset(
    session: Session, dataset_id: int, run_ids: list[int] | None = None
) -> ClosedLoopLog:
    """The dataset (or some of its runs) as a ClosedLoopLog, runs in the order stored."""
    dataset = get_dataset(session, dataset_id)
    query = (
        select(*(getattr(Instance, c) for c in BLOB_COLUMNS), Run.label)
        .join(Run, Run.id == Instance.run_id)
        .where(Instance.dataset_id == dataset_id)
        .order_by(Instance.run_id, Instance.step)
    )
    if run_ids is not None:
        query = query.where(Instance.run_id.in_(run_ids))
    rows = session.execute(query).all()
    columns = (
        dict(zip([*BLOB_COLUMNS, "label"], zip(*rows, strict=True), strict=True)) if rows else {}
    )
    log = _assemble(dataset, columns)
    runs = [r for r in list_runs(session, dataset_id) if run_ids is None or r.id in run_ids]
    # Per-run metadata lives on the run rows; a log carries it as label -> value.
    for key, attribute in (("scenarios", "scenario"), ("end_reasons", "end_reason")):
        values = {r.label: getattr(r, attribute) for r in runs if getattr(r, attribute) is not None}
        if values:
            log.meta[key] = values
    return log


def instances_to_log(dataset: Dataset, instances: list[Instance], labels: list[str]):
    """Instance rows of one dataset as a ClosedLoopLog; labels: the run label of each."""
    columns = {c: [getattr(i, c) for i in instances] for c in BLOB_COLUMNS}
    return _assemble(dataset, {**columns, "label": labels})


BLOB_COLUMNS = ("t", "features", "kpis", "coefs", "extra")


def _assemble(dataset: Dataset, columns: dict[str, list]) -> ClosedLoopLog:
    schema = DatasetSchema.of_row(dataset)
    n = len(columns.get("t", ()))
    kpis = _unblob(columns.get("kpis", []), len(schema.kpi_names))
    extra = _unblob(columns.get("extra", []), len(schema.extra_names))
    coefs = None
    if schema.has_coefs:
        shape = (n, len(schema.variables), schema.layout.n_sections, schema.layout.order + 1)
        coefs = _unblob(columns.get("coefs", []), int(np.prod(shape[1:]))).reshape(shape)
    return ClosedLoopLog(
        run=_run_ids(list(columns.get("label", []))),
        t=np.array(columns.get("t", []), dtype=float),
        features=_unblob(columns.get("features", []), len(schema.feature_names)),
        feature_names=schema.feature_names,
        kpis={k: kpis[:, j].copy() for j, k in enumerate(schema.kpi_names)},
        layout=schema.layout,
        variables=schema.variables,
        coefs=coefs,
        bounds={k: (lo, hi) for k, (lo, hi) in dataset.bounds.items()},
        extra={k: extra[:, j].copy() for j, k in enumerate(schema.extra_names)},
        meta=dict(dataset.meta),
    )


def _run_ids(labels: list[str]) -> np.ndarray:
    """Run labels back as integers where they all are, else as text."""
    try:
        return np.array([int(s) for s in labels], dtype=np.int64)
    except ValueError:
        return np.array(labels, dtype=str)


def list_instances(
    session: Session,
    dataset_id: int,
    run_id: int | None = None,
    since_t: float | None = None,
    after_id: int | None = None,
    limit: int = 1000,
) -> list[Instance]:
    """Instances of a dataset (or of one run) in id order, paged by `after_id`.

    since_t: only those with t > since_t (s), "what is new since t" for a live run.
    """
    query = select(Instance).where(Instance.dataset_id == dataset_id)
    if run_id is not None:
        query = query.where(Instance.run_id == run_id)
    if since_t is not None:
        query = query.where(Instance.t > since_t)
    if after_id is not None:
        query = query.where(Instance.id > after_id)
    return list(session.scalars(query.order_by(Instance.id).limit(limit)))


def get_instance(session: Session, instance_id: int) -> Instance:
    instance = session.get(Instance, instance_id)
    if instance is None:
        raise StoreError(f"instance {instance_id} does not exist")
    return instance


def list_runs(session: Session, dataset_id: int) -> list[Run]:
    get_dataset(session, dataset_id)
    return list(session.scalars(select(Run).where(Run.dataset_id == dataset_id).order_by(Run.id)))


def row_counts(session: Session) -> dict[str, int]:
    """Rows per table of the log data (datasets, runs, instances)."""
    return {
        model.__tablename__: session.scalar(select(func.count()).select_from(model))
        for model in (Dataset, Run, Instance)
    }
