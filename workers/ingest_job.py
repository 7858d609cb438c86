"""Job kind `ingest`: read an operational log file and store it as a dataset, through
the same validation as the API's upload and `exampc ingest` (store.repository.validate_file)."""

from __future__ import annotations

from pathlib import Path

from exampc.store.repository import validate_file
from exampc.workers.jobs import JobContext, job_kind

from exampc.ingest import Overrides


@job_kind("ingest")
def ingest(ctx: JobContext) -> dict:
    """params: path, optional name and the Overrides fields (ol_step, horizon, ...)."""
    params = dict(ctx.params)
    path = Path(params.pop("path"))
    name = params.pop("name", None)
    bounds = params.pop("bounds", None)
    overrides = Overrides(**params, bounds={k: tuple(v) for k, v in (bounds or {}).items()})
    ctx.set_total(1)
    done = ctx.done_parts()
    if 0 in done:
        return done[0]
    upload = validate_file(path, overrides, name)  # validated as the API and the CLI do

    def write(session, job_result):
        job_result["dataset_id"] = upload.store(session)
        return {"dataset_id": job_result["dataset_id"], "instances": len(upload.log)}

    return ctx.record_part(0, write)
