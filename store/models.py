"""The schema as SQLAlchemy 2 models. Only Alembic revisions create or change tables.

Per-instance arrays (features, KPIs, OL coefficients, extra columns) are stored
as little-endian float64 bytes, in the order named on the dataset row; time and
the cost and solve-time KPIs are also plain columns, for filtering and paging.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    BigInteger,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

# SQLite only autoincrements an INTEGER PRIMARY KEY.
BigId = BigInteger().with_variant(Integer, "sqlite")


def utcnow() -> datetime:
    """Naive UTC, the same on SQLite and PostgreSQL."""
    return datetime.now(UTC).replace(tzinfo=None)


class Base(DeclarativeBase):
    type_annotation_map: ClassVar = {dict[str, Any]: JSON, list[Any]: JSON}


class Dataset(Base):
    """A set of closed-loop runs sharing features, KPIs and the spline layout."""

    __tablename__ = "datasets"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    source: Mapped[str] = mapped_column(String(500))  # upload file name or "job <id>"
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    layout: Mapped[dict[str, Any]]
    variables: Mapped[list[Any]]
    feature_names: Mapped[list[Any]]
    kpi_names: Mapped[list[Any]]
    extra_names: Mapped[list[Any]]
    has_coefs: Mapped[bool]
    bounds: Mapped[dict[str, Any]]
    meta: Mapped[dict[str, Any]]
    n_runs: Mapped[int] = mapped_column(default=0)
    n_instances: Mapped[int] = mapped_column(BigInteger, default=0)


class Run(Base):
    """One closed-loop run; `live` while a live job still appends to it."""

    __tablename__ = "runs"
    __table_args__ = (UniqueConstraint("dataset_id", "label"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"))
    label: Mapped[str] = mapped_column(String(200))  # the log's run id, as text
    scenario: Mapped[dict[str, Any] | None]  # the scenario simulated, for built-in runs
    end_reason: Mapped[str | None] = mapped_column(String(200))  # why the closed loop stopped
    live: Mapped[bool] = mapped_column(default=False)
    n_instances: Mapped[int] = mapped_column(default=0)
    t_end: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    # how a streamed run is watched: monitor_id, approx_id, budget (s), webhook_url, tolerance
    options: Mapped[dict[str, Any] | None]


class Alert(Base):
    """A warning raised on an instance of a live run, once per instance and kind."""

    __tablename__ = "alerts"
    __table_args__ = (UniqueConstraint("run_id", "step", "kind"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    step: Mapped[int]  # the instance's sequence number (for a forecast: the solve to come)
    t: Mapped[float] = mapped_column(Float)  # s
    kind: Mapped[str] = mapped_column(String(50))  # deadline | out_of_domain | kpi_far
    message: Mapped[str] = mapped_column(Text)
    detail: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Instance(Base):
    """One control step of a run: what the NMPC saw, what it planned, what it cost."""

    __tablename__ = "instances"
    __table_args__ = (
        UniqueConstraint("run_id", "step"),
        Index("ix_instances_dataset_id", "dataset_id", "id"),
        Index("ix_instances_run_t", "run_id", "t"),
    )
    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"))
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    step: Mapped[int]  # index within the run
    t: Mapped[float] = mapped_column(Float)  # s
    cost: Mapped[float] = mapped_column(Float)
    solve_time: Mapped[float] = mapped_column(Float)  # s
    features: Mapped[bytes] = mapped_column(LargeBinary)
    kpis: Mapped[bytes] = mapped_column(LargeBinary)
    coefs: Mapped[bytes | None] = mapped_column(LargeBinary)
    extra: Mapped[bytes | None] = mapped_column(LargeBinary)


class ModelArtifact(Base):
    """A model's pickled estimator, megabytes for a forest, in a table of its own: kept in
    the models row, SQLite walked its overflow pages whenever a list read the row's later
    columns, and listing 25 models took 80 ms."""

    __tablename__ = "model_artifacts"
    model_id: Mapped[int] = mapped_column(
        ForeignKey("models.id", ondelete="CASCADE"), primary_key=True
    )
    data: Mapped[bytes] = mapped_column(LargeBinary)


class Model(Base):
    """A trained estimator; the artifact is written by the service only, never uploaded."""

    __tablename__ = "models"
    id: Mapped[int] = mapped_column(primary_key=True)
    dataset_id: Mapped[int | None] = mapped_column(ForeignKey("datasets.id", ondelete="SET NULL"))
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    kind: Mapped[str] = mapped_column(String(100))  # e.g. approx_forest, monitor_symbolic
    name: Mapped[str] = mapped_column(String(200))
    params: Mapped[dict[str, Any]]
    metrics: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    stored: Mapped[ModelArtifact | None] = relationship(
        cascade="all, delete-orphan", passive_deletes=True
    )

    @property
    def artifact(self) -> bytes | None:
        """The pickled estimator (read from model_artifacts when asked for), or None."""
        return None if self.stored is None else self.stored.data

    @artifact.setter
    def artifact(self, data: bytes | None) -> None:
        self.stored = None if data is None else ModelArtifact(data=data)


class Formula(Base):
    """An explicit KPI formula found by symbolic regression."""

    __tablename__ = "formulas"
    id: Mapped[int] = mapped_column(primary_key=True)
    model_id: Mapped[int] = mapped_column(ForeignKey("models.id", ondelete="CASCADE"))
    kpi: Mapped[str] = mapped_column(String(100))
    expression: Mapped[str] = mapped_column(Text)
    complexity: Mapped[int | None]
    metrics: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Explanation(Base):
    """SHAP values of a model: global (instance_id None) or for one instance."""

    __tablename__ = "explanations"
    id: Mapped[int] = mapped_column(primary_key=True)
    model_id: Mapped[int] = mapped_column(ForeignKey("models.id", ondelete="CASCADE"))
    instance_id: Mapped[int | None] = mapped_column(
        BigId, ForeignKey("instances.id", ondelete="CASCADE")
    )
    target: Mapped[str] = mapped_column(String(200))  # KPI or coefficient explained
    payload: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Job(Base):
    """A durable unit of work; `worker_id` and `heartbeat_at` are the holder's lease."""

    __tablename__ = "jobs"
    __table_args__ = (Index("ix_jobs_status", "status", "id"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[str] = mapped_column(String(100))
    params: Mapped[dict[str, Any]]
    status: Mapped[str] = mapped_column(String(20), default="queued")  # see workers.jobs.Status
    done: Mapped[int] = mapped_column(default=0)
    total: Mapped[int | None]
    error: Mapped[str | None] = mapped_column(Text)
    result: Mapped[dict[str, Any]] = mapped_column(default=dict)
    attempts: Mapped[int] = mapped_column(default=0)
    worker_id: Mapped[str | None] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime)
    heartbeat_at: Mapped[datetime | None] = mapped_column(DateTime)


class JobPart(Base):
    """A finished part of a job (a scenario of a campaign); stored once, never redone."""

    __tablename__ = "job_parts"
    __table_args__ = (UniqueConstraint("job_id", "part"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    part: Mapped[int]
    result: Mapped[dict[str, Any]]
    worker_id: Mapped[str] = mapped_column(String(200))
    finished_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
