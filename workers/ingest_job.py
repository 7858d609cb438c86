"""Job kind `ingest`: read an operational log file and store it as a dataset, through
the same validation as the API's upload and `exampc ingest` (store.repository.validate_file)."""

from __future__ import annotations

from pathlib import Path

from exampc.store.repository import validate_file
from exampc.workers.jobs import JobContext, JobError, job_kind

from exampc.ingest import Overrides, parse_bounds


@job_kind("ingest")
def ingest(ctx: JobContext) -> dict:
    """params: path, optional name and the Overrides fields (ol_step, horizon, ...).
    The file may be as large as the worker's upload limit (`resources["upload_max_bytes"]`)."""
    params = dict(ctx.params)
    path = Path(params.pop("path"))
    name = params.pop("name", None)
    try:
        bounds = parse_bounds(params.pop("bounds", None))
    except ValueError as exc:
        raise JobError(str(exc)) from None
    overrides = Overrides(**params, bounds=bounds)
    ctx.set_total(1)
    done = ctx.done_parts()
    if 0 in done:
        return done[0]
    limit = ctx.resources["upload_max_bytes"]
    upload = validate_file(path, overrides, name, max_bytes=limit)  # as the API and CLI do

    def write(session, job_result):
        job_result["dataset_id"] = upload.store(session)
        return {"dataset_id": job_result["dataset_id"], "instances": len(upload.log)}

    return ctx.record_part(0, write)
