"""The worker process: claims jobs, heartbeats while running them, records the outcome."""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import traceback
import uuid
from dataclasses import dataclass, field
from typing import Any

from exampc.config import Settings
from exampc.store.db import Store
from exampc.workers.jobs import KINDS, JobContext, JobLost, Status, claim, finish, heartbeat

log = logging.getLogger(__name__)


def new_worker_id() -> str:
    return f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


@dataclass
class Worker:
    """Runs jobs from store. dask_workers: size of the local Dask cluster (None: one per core)."""

    store: Store
    settings: Settings
    worker_id: str = field(default_factory=new_worker_id)
    dask_workers: int | None = None
    _client: Any = field(default=None, init=False, repr=False)

    def run(self, once: bool = False) -> None:
        """Run jobs until stopped; with once, until no job is waiting."""
        import exampc.workers.kinds  # noqa: F401  registers the job kinds

        try:
            while True:
                if self.run_one() is None:
                    if once:
                        return
                    time.sleep(self.settings.poll_s)
        finally:
            self.close()

    def run_one(self) -> int | None:
        """Claim and run one job; returns its id, or None when none is waiting."""
        ctx = claim(self.store, self.worker_id, self.settings.stale_after_s)
        if ctx is None:
            return None
        self.run_job(ctx)
        return ctx.job_id

    def run_job(self, ctx: JobContext) -> None:
        """Run a job this worker has claimed, heartbeating, and record how it ended."""
        import exampc.workers.kinds  # noqa: F401  registers the job kinds

        ctx.resources["dask"] = self.dask
        ctx.resources["upload_max_bytes"] = self.settings.upload_max_bytes  # the ingest job's
        log.info("worker %s runs job %d (%s)", self.worker_id, ctx.job_id, ctx.kind)
        stop = threading.Event()
        beat = threading.Thread(target=self._beat, args=(ctx, stop), daemon=True)
        beat.start()
        try:
            fn = KINDS.get(ctx.kind)
            if fn is None:
                raise KeyError(f"no job kind {ctx.kind!r}; known: {sorted(KINDS)}")
            result = fn(ctx)
        except JobLost:
            log.warning("worker %s lost job %d to another worker", self.worker_id, ctx.job_id)
            return
        except Exception as exc:  # a failing job must not take the worker down
            log.error("job %d failed:\n%s", ctx.job_id, traceback.format_exc())
            self._close_job(ctx, Status.FAILED, None, f"{type(exc).__name__}: {exc}")
            return
        finally:
            stop.set()
            beat.join()
        self._close_job(ctx, Status.DONE, result, None)

    def dask(self):
        """The worker's Dask client, started on first use and kept for later jobs."""
        if self._client is None:
            from exampc.workers.cluster import dask_client

            self._client = dask_client(self.settings, self.dask_workers)
        return self._client

    def close(self) -> None:
        if self._client is not None:
            cluster = self._client.cluster
            self._client.close()
            if cluster is not None and self.settings.dask_address is None:
                cluster.close()
            self._client = None

    def _close_job(self, ctx: JobContext, status: Status, result, error) -> None:
        try:
            finish(ctx, status, result, error)
        except JobLost:
            log.warning("worker %s lost job %d before closing it", self.worker_id, ctx.job_id)

    def _beat(self, ctx: JobContext, stop: threading.Event) -> None:
        while not stop.wait(self.settings.heartbeat_s):
            try:
                heartbeat(ctx)
            except JobLost:
                return
            except Exception:  # a missed beat is retried; the stale limit allows several
                log.warning("heartbeat of job %d failed:\n%s", ctx.job_id, traceback.format_exc())
