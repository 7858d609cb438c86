"""Durable jobs: submit, claim (atomically), heartbeat, record finished parts, finish.

A job's holder is its `worker_id`; its lease lasts while `heartbeat_at` is newer
than the stale limit. Every write a holder makes is guarded by the lease, so a
worker that lost its job (it stalled and another took over) cannot write twice.
A finished part (a scenario of a campaign) is stored in the same transaction as
its `job_parts` row, so a resumed job skips exactly the parts already stored.
A write whose database connection drops (a PostgreSQL restart, a terminated
backend) was rolled back with it and is made again on a new connection.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import timedelta
from enum import StrEnum
from typing import Any, TypeVar

from exampc.store.db import Store
from exampc.store.models import Job, JobPart, utcnow
from sqlalchemy import and_, or_, select, update
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

log = logging.getLogger(__name__)
RECONNECTS = 3  # times a write is made again after its connection dropped
T = TypeVar("T")
P = TypeVar("P")


def reconnecting(write: Callable[[], T]) -> T:
    """write(), made again on a new connection when the database dropped the one it had.

    The dropped transaction was rolled back with its connection. Dropped while it
    committed, it may have been stored: then making it again breaks a unique row (a
    job part) and raises, so nothing is stored twice.
    """
    for _ in range(RECONNECTS):
        try:
            return write()
        except DBAPIError as exc:
            if not exc.connection_invalidated:
                raise
            log.warning("the database dropped the connection of a write; making it again")
    return write()  # the last attempt's failure is the caller's


class Status(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"  # stopped by a user; its worker loses the lease at its next write

    @property
    def ended(self) -> bool:
        return self in (Status.DONE, Status.FAILED, Status.CANCELLED)


class JobLost(RuntimeError):
    """This worker no longer holds the job (its lease went stale and another took it)."""


class JobError(ValueError):
    """A job that cannot run as submitted (unknown kind, bad parameters)."""


class JobEnded(JobError):
    """A job asked to stop after it had ended (done, failed or cancelled)."""


def job_params(cls: type[P], params: dict[str, Any], what: str) -> P:
    """A job's typed parameters (a dataclass, the schema of `what` jobs) from its stored
    ones; JobError naming what does not fit."""
    try:
        return cls(**params)
    except TypeError as exc:
        raise JobError(f"bad {what} parameters {params}: {exc}") from exc


@dataclass
class JobContext:
    """What a job kind's function gets: its job, and guarded ways to report and write."""

    store: Store
    job_id: int
    kind: str
    params: dict[str, Any]
    worker_id: str
    # the worker's: its Dask client ("dask"), its upload limit ("upload_max_bytes")
    resources: dict[str, Any] = field(default_factory=dict)

    def set_total(self, total: int) -> None:
        """Declare how many parts the job has."""

        def write() -> None:
            with self.store.write() as session:
                self._guard(session, total=total)

        reconnecting(write)

    def done_parts(self) -> dict[int, dict[str, Any]]:
        """Parts already finished (by any worker): part -> its result."""
        with self.store.read() as session:
            rows = session.execute(
                select(JobPart.part, JobPart.result).where(JobPart.job_id == self.job_id)
            )
            return {part: result for part, result in rows}

    def result(self) -> dict[str, Any]:
        with self.store.read() as session:
            return dict(session.get(Job, self.job_id).result)

    def write(self, fn: Callable[[Session, dict[str, Any]], Any], advance: int = 0) -> Any:
        """Run fn(session, job_result) in one transaction while this worker holds the job.

        fn may update job_result (a dict kept on the job, e.g. the dataset id); done
        grows by advance. Raises JobLost, writing nothing, if the job was taken over.
        fn is called again if the connection dropped (see `reconnecting`).
        """

        def write() -> Any:
            with self.store.write() as session:
                job = self._locked(session)
                job_result = dict(job.result)
                out = fn(session, job_result)
                job.result = job_result
                job.done += advance
                job.heartbeat_at = utcnow()
            return out

        return reconnecting(write)

    def record_part(
        self, part: int, write: Callable[[Session, dict[str, Any]], dict[str, Any]]
    ) -> dict[str, Any]:
        """Store one finished part and its job_parts row in one transaction; returns its result.

        write(session, job_result) does the part's writes and returns the part's result.
        """

        def with_part(session: Session, job_result: dict[str, Any]) -> dict[str, Any]:
            result = write(session, job_result)
            session.add(
                JobPart(job_id=self.job_id, part=part, result=result, worker_id=self.worker_id)
            )
            return result

        return self.write(with_part, advance=1)

    def _locked(self, session: Session) -> Job:
        job = session.scalars(
            select(Job).where(Job.id == self.job_id).with_for_update()
        ).one_or_none()
        if job is None or job.worker_id != self.worker_id or job.status != Status.RUNNING:
            raise JobLost(f"job {self.job_id} is no longer held by {self.worker_id}")
        return job

    def _guard(self, session: Session, **values: Any) -> None:
        done = session.execute(
            update(Job)
            .where(
                Job.id == self.job_id,
                Job.worker_id == self.worker_id,
                Job.status == Status.RUNNING,
            )
            .values(heartbeat_at=utcnow(), **values)
        )
        if done.rowcount != 1:
            raise JobLost(f"job {self.job_id} is no longer held by {self.worker_id}")


JobFunction = Callable[[JobContext], dict[str, Any] | None]
KINDS: dict[str, JobFunction] = {}


def job_kind(name: str) -> Callable[[JobFunction], JobFunction]:
    """Register fn(ctx) -> result dict as the function that runs jobs of kind `name`."""

    def register(fn: JobFunction) -> JobFunction:
        KINDS[name] = fn
        return fn

    return register


def queue(session: Session, kind: str, params: dict[str, Any]) -> Job:
    """Add a queued job to session's transaction; returns its row (id set)."""
    job = Job(kind=kind, params=params, status=Status.QUEUED, result={}, done=0, attempts=0)
    session.add(job)
    session.flush()
    return job


def submit(store: Store, kind: str, params: dict[str, Any]) -> int:
    """Queue a job; returns its id."""
    with store.write() as session:
        return queue(session, kind, params).id


def get_job(store: Store, job_id: int) -> Job:
    with store.read() as session:
        job = session.get(Job, job_id)
        if job is None:
            raise JobError(f"job {job_id} does not exist")
        return job


def cancel(session: Session, job: Job) -> None:
    """Stop a queued or running job in session's transaction; raises JobEnded if it ended.

    Its worker, if any, loses the lease at its next write (see `JobContext._guard`).
    """
    stopped = session.execute(
        update(Job)
        .where(Job.id == job.id, Job.status.in_([Status.QUEUED, Status.RUNNING]))
        .values(status=Status.CANCELLED, finished_at=utcnow(), error="cancelled by a user")
    )
    if stopped.rowcount != 1:
        raise JobEnded(f"job {job.id} is {job.status}; only queued or running jobs can stop")
    session.refresh(job)


def claim(store: Store, worker_id: str, stale_after_s: float) -> JobContext | None:
    """Take the oldest queued job, or a running one whose holder stopped heartbeating."""
    stale = utcnow() - timedelta(seconds=stale_after_s)
    claimable = or_(
        Job.status == Status.QUEUED,
        and_(Job.status == Status.RUNNING, Job.heartbeat_at < stale),
    )

    def take() -> JobContext | None:
        with store.write() as session:
            # PostgreSQL: SKIP LOCKED lets workers claim side by side; SQLite's write
            # transaction (BEGIN IMMEDIATE) already admits one claimer at a time.
            job = session.scalars(
                select(Job)
                .where(claimable)
                .order_by(Job.id)
                .limit(1)
                .with_for_update(skip_locked=True)
            ).first()
            if job is None:
                return None
            now = utcnow()
            job.status, job.worker_id, job.heartbeat_at = Status.RUNNING, worker_id, now
            job.started_at = job.started_at or now
            job.attempts += 1
            return JobContext(store, job.id, job.kind, dict(job.params), worker_id)

    # a claim committed as its connection dropped is found again once stale, like a dead
    # worker's job
    return reconnecting(take)


def heartbeat(ctx: JobContext) -> None:
    """Renew the lease; raises JobLost when another worker has taken the job."""
    with ctx.store.write() as session:
        ctx._guard(session)


def finish(ctx: JobContext, status: Status, result: dict[str, Any] | None, error: str | None):
    """Close the job as done or failed (only while this worker holds it)."""

    def write() -> None:
        with ctx.store.write() as session:
            job = ctx._locked(session)
            job.status, job.error, job.finished_at = status, error, utcnow()
            if result:
                job.result = {**job.result, **result}
            if status == Status.DONE and job.total is not None:
                job.done = max(job.done, job.total)

    reconnecting(write)
