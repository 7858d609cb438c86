"""Repository functions: closed-loop logs in and out of the store.

A log is stored as a dataset in one transaction; runs of a campaign or of a
live run are added to a dataset as they come. Reading a dataset back gives the
same ClosedLoopLog (arrays are stored as float64, so exactly).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from exampc.store.db import Appending, Store
from exampc.store.models import Alert, Dataset, Instance, Model, Run, utcnow
from sqlalchemy import Connection, bindparam, func, select
from sqlalchemy.orm import Session

from exampc.ingest import (
    DEFAULT_MAX_BYTES,
    LogError,
    Overrides,
    RecordReader,
    base_name,
    check_name,
    read_file,
    read_log_bytes,
    read_records,
)
from exampc.logformat import KPI_PREFIX, ClosedLoopLog
from exampc.logformat import control_period as log_control_period
from exampc.spline import SplineLayout, coef_names

INSERT_CHUNK = 5000  # instances per INSERT batch


class StoreError(LookupError):
    """A dataset, run or instance that does not exist or does not fit."""


class RowsDoNotFit(StoreError):
    """Rows whose columns or plan layout are not their dataset's."""


class SequenceConflict(StoreError):
    """An append whose sequence numbers do not follow what its run holds, or a finished run."""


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


# An instance's arrays are stored as little-endian float64 blobs: exact, and read without parsing.
def to_blob(values: np.ndarray) -> bytes:
    """The stored form of one instance's array (features, KPIs, extra or coefficients)."""
    return np.ascontiguousarray(values, dtype="<f8").tobytes()


def from_blob(blob: bytes) -> np.ndarray:
    """One stored array back, flat (n,)."""
    return np.frombuffer(blob, dtype="<f8")


def from_blobs(rows: list[bytes | None], width: int) -> np.ndarray:
    """Stored arrays of `width` values each, one per row, as (rows, width)."""
    if not rows or width == 0:
        return np.empty((len(rows), width))
    return np.frombuffer(b"".join(rows), dtype="<f8").reshape(len(rows), width)


class InstanceArrays(NamedTuple):
    """A stored instance's arrays, in its dataset's name order."""

    features: np.ndarray  # (F,)
    kpis: np.ndarray  # (K,)
    extra: np.ndarray | None  # (E,), None when the dataset logs no extra columns
    coefs: np.ndarray | None  # (V, S, M + 1), None when the dataset holds no plans


def instance_arrays(dataset: Dataset, instance: Instance) -> InstanceArrays:
    """Decode an instance row of `dataset`."""
    coefs = None
    if instance.coefs is not None:
        order = _order(_hashable(dataset.layout))
        coefs = from_blob(instance.coefs).reshape(len(dataset.variables), -1, order + 1)
    return InstanceArrays(
        from_blob(instance.features),
        from_blob(instance.kpis),
        None if instance.extra is None else from_blob(instance.extra),
        coefs,
    )


def _hashable(layout: dict) -> tuple:
    """A stored layout's items, lists (a layout's uneven section bounds) as tuples."""
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in layout.items()))


@functools.lru_cache(maxsize=64)
def _order(layout: tuple) -> int:
    """The spline order of a stored layout (its items): a page of instances asked it of each."""
    return SplineLayout.from_dict(dict(layout)).order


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
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> Upload:
    """The one validation of every way in (the API's upload, `exampc ingest`, the ingest
    job): the file name, the dataset name (default: the file's stem) and the whole log.
    max_bytes: the largest file the caller lets in (the service's `upload_max_bytes`
    setting; left out, the core's limit of a file read on this machine).
    A refusal raises exampc.ingest.LogError naming the file, row and column."""
    filename = base_name(filename)  # what a client calls its file: never a path here
    log = read_log_bytes(data, filename, sidecar, overrides, max_bytes)
    name = check_name(name, "dataset name", filename) if name else Path(filename).stem
    return Upload(log, name, filename)


def validate_file(
    path: str | Path,
    overrides: Overrides | None = None,
    name: str | None = None,
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> Upload:
    """validate_upload of the file at path and its sidecar `<path>.json`."""
    data, sidecar = read_file(path, max_bytes)
    return validate_upload(data, Path(path).name, overrides, name, sidecar, max_bytes=max_bytes)


def ingest_file(
    store: Store,
    path: str | Path,
    overrides: Overrides | None = None,
    name: str | None = None,
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> int:
    """Validate the log file at path whole (at most max_bytes), then store it as a
    dataset; returns its id. A refused file raises exampc.ingest.LogError and leaves the
    store unchanged.
    """
    upload = validate_file(path, overrides, name, max_bytes=max_bytes)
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
        raise RowsDoNotFit(f"the log does not fit dataset {dataset.id}: it has {got}, not {want}")
    if len(log) == 0:
        return 0
    if run.t_end is not None and log.t[0] <= run.t_end:
        raise StoreError(f"run {run_id} ends at t={run.t_end} s; appended rows must come later")
    _insert(session, dataset.id, run_id, run.n_instances, log, want)
    run.n_instances += len(log)
    run.t_end = float(log.t[-1])
    dataset.n_instances += len(log)
    return len(log)


def _insert(
    session: Session | Connection,
    dataset_id: int,
    run_id: int,
    first: int,
    log: ClosedLoopLog,
    schema: DatasetSchema,
) -> None:
    """INSERT log's rows as steps first, first + 1, ... of a run (the caller counts them)."""
    rows = _instance_rows(dataset_id, run_id, first, log, schema)
    for start in range(0, len(rows), INSERT_CHUNK):
        session.execute(Instance.__table__.insert(), rows[start : start + INSERT_CHUNK])


def _instance_rows(
    dataset_id: int, run_id: int, first: int, log: ClosedLoopLog, schema: DatasetSchema
) -> list[dict]:
    """The rows of the instances table that hold log's rows as steps first, first + 1, ..."""
    n = len(log)
    kpis = np.column_stack([log.kpis[k] for k in schema.kpi_names])
    coefs = None if log.coefs is None else log.coefs.reshape(n, -1)
    extra = (
        np.column_stack([log.extra[k] for k in schema.extra_names]) if schema.extra_names else None
    )
    return [
        {
            "dataset_id": dataset_id,
            "run_id": run_id,
            "step": first + i,
            "t": float(log.t[i]),
            "cost": float(log.kpis["cost"][i]),
            "solve_time": float(log.kpis["solve_time"][i]),
            "features": to_blob(log.features[i]),
            "kpis": to_blob(kpis[i]),
            "coefs": None if coefs is None else to_blob(coefs[i]),
            "extra": None if extra is None else to_blob(extra[i]),
        }
        for i in range(n)
    ]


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
    kpis = from_blobs(columns.get("kpis", []), len(schema.kpi_names))
    extra = from_blobs(columns.get("extra", []), len(schema.extra_names))
    coefs = None
    if schema.has_coefs:
        shape = (n, len(schema.variables), schema.layout.n_sections, schema.layout.order + 1)
        coefs = from_blobs(columns.get("coefs", []), int(np.prod(shape[1:]))).reshape(shape)
    return ClosedLoopLog(
        run=_run_ids(list(columns.get("label", []))),
        t=np.array(columns.get("t", []), dtype=float),
        features=from_blobs(columns.get("features", []), len(schema.feature_names)),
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


# -- live runs: a user's controller streaming its instances ---------------------
DECLARED = "declared"  # the source of a dataset declared by its schema, not uploaded
MAX_DECLARED_COLUMNS = 20_000  # columns of a declared dataset's rows, its plan's included


def declare_dataset(
    session: Session,
    name: str,
    features: list[str],
    kpis: list[str],
    variables: list[str],
    layout: dict,
    extra: list[str] = (),
    bounds: dict[str, list[float]] | None = None,
    meta: dict | None = None,
) -> tuple[Dataset, bool]:
    """A new empty dataset declared by its schema, for live runs to stream into (created
    True), or the declared dataset of that name and the same schema (created False: a
    client declaring again joins it).

    The schema is checked as the header of an upload is (feature and KPI names, the
    layout, bounds naming variables): a log with one row of zeros in those columns must
    read; the first fault raises LogError naming the column. kpis: without kpi_.
    """
    columns = ["t", *features, *(KPI_PREFIX + k for k in kpis), *extra]
    if variables:
        columns += coef_names(SplineLayout.from_dict(layout), variables)
    if len(columns) > MAX_DECLARED_COLUMNS:
        raise LogError(
            f"dataset {name!r}",
            f"{len(columns)} columns (with the plan's coefficients); at most "
            f"{MAX_DECLARED_COLUMNS} are taken",
        )
    duplicated = sorted({c for c in columns if columns.count(c) > 1})
    if duplicated:
        raise LogError(f"dataset {name!r}", "the column is named twice", column=duplicated[0])
    sidecar = {"layout": layout, "variables": list(variables), "bounds": bounds or {}}
    log = read_records([dict.fromkeys(columns, 0.0)], f"dataset {name!r}", sidecar)
    log.meta = dict(meta or {})
    declared = select(Dataset).where(Dataset.source == DECLARED, Dataset.name == name)
    for row in session.scalars(declared.order_by(Dataset.id)):
        same = (row.bounds, row.meta) == ({k: list(v) for k, v in log.bounds.items()}, log.meta)
        if same and DatasetSchema.of_row(row) == DatasetSchema.of(log):
            return row, False
    return create_dataset(session, log, name, DECLARED), True


KEY_ORDERS_KEPT = 64  # column orders of records a LiveRows remembers as checked


class LiveRows:
    """Reads the records appended to a dataset's live runs as upload rows (`RecordReader`),
    in the dataset's columns: t, its features, kpi_*, its extra columns, and its plan
    (coef_* or ol_* columns, read by name). Built once per dataset, kept by the API."""

    def __init__(self, dataset: Dataset) -> None:
        self.dataset_id = dataset.id
        self.schema = DatasetSchema.of_row(dataset)
        self.kpi_names = tuple(dataset.kpi_names)
        kpis = [KPI_PREFIX + k for k in dataset.kpi_names]
        self.columns = ("t", *dataset.feature_names, *kpis, *dataset.extra_names)
        self.wanted = frozenset(self.columns)
        meta = {"layout": dataset.layout, "variables": dataset.variables, "bounds": dataset.bounds}
        if "ol_step" in dataset.meta:
            meta["ol_step"] = dataset.meta["ol_step"]
        self.reader = RecordReader("instances", meta)
        self._groups = (dataset.feature_names, kpis, dataset.extra_names)
        # column orders of records seen: True where they are the dataset's (within each group)
        self._checked: dict[tuple[str, ...], bool] = {}

    def read(self, records: list[dict], first_seq: int) -> ClosedLoopLog:
        """The records as a log of the dataset's schema; LogError names the sequence number
        (first_seq + the row of the batch) and the column at fault."""
        try:
            return self._read(records)
        except LogError as exc:
            seq = "" if exc.row is None else f"seq {first_seq + exc.row - 1} (row {exc.row}), "
            column = f"column {exc.column!r}: " if exc.column else ""
            raise LogError("instances", f"{seq}{column}{exc.problem}") from None

    def _read(self, records: list[dict]) -> ClosedLoopLog:
        ordered = []
        for row, record in enumerate(records, start=1):
            keys = tuple(record)
            fits = self._checked.get(keys)
            if fits is None:
                self._ordered(record, row)  # raises for a column missing or unknown
                fits = self._in_order(keys)
                if len(self._checked) < KEY_ORDERS_KEPT:
                    self._checked[keys] = fits
            ordered.append(record if fits else self._ordered(record, row))
        log = self.reader.read(ordered)
        got = DatasetSchema.of(log)
        if got != self.schema:
            raise LogError("instances", self._misfit(got))
        return log

    def _ordered(self, record: dict, row: int) -> dict:
        """The record with the dataset's columns first, in its order (the order of a log's
        features and KPIs is its schema's), after checking it has them all and no other."""
        plan = {c for c in record if c not in self.wanted and c.startswith(("coef_", "ol_"))}
        given = set(record) - plan
        if given != self.wanted:
            missing, unknown = sorted(self.wanted - given), sorted(given - self.wanted)
            if missing:
                raise LogError("instances", "the column is missing", row, missing[0])
            raise LogError(
                "instances", f"not a column of dataset {self.dataset_id}", row, unknown[0]
            )
        return {**{c: record[c] for c in self.columns}, **{c: record[c] for c in plan}}

    def _in_order(self, keys: tuple[str, ...]) -> bool:
        """Whether the features, the KPIs and the extra columns each come in the dataset's
        order among keys: what a log's schema takes from the order of its columns."""
        return all([k for k in keys if k in set(group)] == list(group) for group in self._groups)

    def _misfit(self, got: DatasetSchema) -> str:
        want = self.schema
        if want.has_coefs and not got.has_coefs:
            variables = list(want.variables)
            return f"the plan is missing: dataset {self.dataset_id} has plans of {variables}"
        if got.has_coefs and not want.has_coefs:
            return f"dataset {self.dataset_id} holds no plans; leave out the coef_* / ol_* columns"
        return (
            f"the plan does not fit dataset {self.dataset_id}: variables {list(got.variables)} "
            f"on {got.layout.to_dict()}, not {list(want.variables)} on {want.layout.to_dict()}"
        )


def open_live_run(session: Session, dataset_id: int, label: str, options: dict) -> tuple[Run, bool]:
    """The live run `label` of a dataset, opened now with options (created True), or the
    one already open under that label (a client joining again; created False)."""
    get_dataset(session, dataset_id)
    run = session.scalar(select(Run).where(Run.dataset_id == dataset_id, Run.label == label))
    if run is not None:
        if not run.live:
            raise SequenceConflict(f"run {label!r} of dataset {dataset_id} is finished")
        return run, False
    run = Run(dataset_id=dataset_id, label=label, live=True, n_instances=0, options=options)
    session.add(run)
    session.flush()
    session.get(Dataset, dataset_id).n_runs += 1
    return run, True


@dataclass(frozen=True)
class Appended:
    """What an append stored: new rows, rows already stored (resent), the next sequence number."""

    stored: int
    duplicates: int
    next_seq: int


_runs, _datasets, _instances, _alerts = (m.__table__ for m in (Run, Dataset, Instance, Alert))
# built once: constructing a statement cost more than running it; run by `Store.append`'s
# Appending, compiled once
_HELD = (
    select(_runs.c.dataset_id, _runs.c.live, _runs.c.n_instances, _runs.c.t_end)
    .where(_runs.c.id == bindparam("run"))
    .with_for_update()
)
_RESENT = (
    select(_instances.c.step, _instances.c.t, _instances.c.features)
    .where(_instances.c.run_id == bindparam("run"))
    .where(_instances.c.step.between(bindparam("first"), bindparam("last")))
    .order_by(_instances.c.step)
)
_GROW_RUN = (
    _runs.update()
    .where(_runs.c.id == bindparam("run"))
    .values(n_instances=_runs.c.n_instances + bindparam("n"), t_end=bindparam("end"))
)
_GROW_DATASET = (
    _datasets.update()
    .where(_datasets.c.id == bindparam("dataset"))
    .values(n_instances=_datasets.c.n_instances + bindparam("n"))
)
_HELD_ALERTS = select(_alerts.c.step, _alerts.c.kind).where(
    _alerts.c.run_id == bindparam("run"),
    _alerts.c.step.between(bindparam("first"), bindparam("last")),
)
_INSERT_INSTANCES, _INSERT_ALERTS = _instances.insert(), _alerts.insert()
_KPIS_AT = select(_instances.c.kpis).where(
    _instances.c.run_id == bindparam("run"), _instances.c.step == bindparam("step")
)


def kpis_at(session: Session, run_id: int, step: int) -> np.ndarray | None:
    """The KPIs (K,) stored for one step of a run, in its dataset's order; None if it holds none."""
    blob = session.execute(_KPIS_AT, {"run": run_id, "step": step}).scalar()
    return None if blob is None else from_blob(blob)


def append_live(
    connection: Appending, run_id: int, first_seq: int, log: ClosedLoopLog, rows: LiveRows
) -> Appended:
    """Append log's rows (read by rows, the LiveRows of the run's dataset) as sequence
    numbers first_seq, first_seq + 1, ... of a live run, in `Store.append`'s transaction.

    Rows whose number the run holds already are a resend: checked to be the same (t and
    features) and skipped. A gap, a different resend or a finished run raises
    SequenceConflict and stores nothing; (run, step) is unique in the store besides.
    """
    found = connection.execute(_HELD, {"run": run_id})
    if not found or found[0][0] != rows.dataset_id:
        raise StoreError(f"run {run_id} of dataset {rows.dataset_id} does not exist")
    _, live, n_instances, t_end = found[0]
    if not live:
        raise SequenceConflict(f"run {run_id} is finished; open a new run to append")
    if first_seq > n_instances:
        raise SequenceConflict(
            f"seq {first_seq} would leave a gap: run {run_id} holds seq 0 to "
            f"{n_instances - 1}; send seq {n_instances} next"
        )
    resent = min(n_instances - first_seq, len(log))
    if resent:
        bounds = {"run": run_id, "first": first_seq, "last": first_seq + resent - 1}
        for i, (step, t, features) in enumerate(connection.execute(_RESENT, bounds)):
            if t != log.t[i] or features != to_blob(log.features[i]):
                raise SequenceConflict(
                    f"seq {step} of run {run_id} is stored with t={t:g} s and other values; "
                    f"the resend has t={log.t[i]:g} s"
                )
    new = _select(log, np.arange(resent, len(log))) if resent else log
    n = len(new)
    if n and t_end is not None and new.t[0] <= t_end:
        raise LogError(
            "instances",
            f"seq {first_seq + resent} (row {resent + 1}), column 't': time {new.t[0]:g} s "
            f"does not increase; run {run_id} is at t={t_end:g} s",
        )
    if n:
        instances = _instance_rows(rows.dataset_id, run_id, n_instances, new, rows.schema)
        connection.insert(_INSERT_INSTANCES, instances)
        connection.execute(_GROW_RUN, {"run": run_id, "n": n, "end": float(new.t[-1])})
        connection.execute(_GROW_DATASET, {"dataset": rows.dataset_id, "n": n})
    return Appended(n, resent, n_instances + n)


def add_alerts(connection: Appending, run_id: int, alerts: list[dict]) -> list[dict]:
    """Store alerts ({step, t, kind, message, detail}) of a run in `Store.append`'s
    transaction, skipping those it holds (same step and kind); returns the new ones."""
    if not alerts:
        return []
    steps = [a["step"] for a in alerts]
    bounds = {"run": run_id, "first": min(steps), "last": max(steps)}
    held = {tuple(row) for row in connection.execute(_HELD_ALERTS, bounds)}
    new = [a for a in alerts if (a["step"], a["kind"]) not in held]
    if new:
        created = utcnow()
        connection.insert(
            _INSERT_ALERTS, [{**a, "run_id": run_id, "created_at": created} for a in new]
        )
    return new


def list_alerts(session: Session, run_id: int, after_step: int | None = None) -> list[Alert]:
    query = select(Alert).where(Alert.run_id == run_id)
    if after_step is not None:
        query = query.where(Alert.step > after_step)
    return list(session.scalars(query.order_by(Alert.step, Alert.id)))


def finish_run(session: Session, run_id: int, end_reason: str | None = None) -> Run:
    """Mark a live run as complete: it takes no more appends."""
    run = session.get(Run, run_id)
    if run is None:
        raise StoreError(f"run {run_id} does not exist")
    run.live, run.end_reason = False, end_reason or run.end_reason
    return run


def newest_model(session: Session, dataset_id: int, kind: str) -> Model | None:
    """The newest model of kind trained on a dataset, or None."""
    query = select(Model).where(Model.dataset_id == dataset_id, Model.kind == kind)
    return session.scalar(query.order_by(Model.id.desc()).limit(1))


PERIOD_SAMPLE = 2000  # instances the control period of a dataset is measured on


def control_period(session: Session, dataset: Dataset) -> float | None:
    """The dataset's control period (s): its metadata's, else the median step of t within
    its runs (over its first instances); None for a dataset without two steps in a run."""
    if dataset.meta.get("control_period"):
        return float(dataset.meta["control_period"])
    rows = session.execute(
        select(Instance.run_id, Instance.t)
        .where(Instance.dataset_id == dataset.id)
        .order_by(Instance.id)
        .limit(PERIOD_SAMPLE)
    ).all()
    if len(rows) < 2:
        return None
    run, t = (np.array(c) for c in zip(*rows, strict=True))
    return log_control_period(run, t)
