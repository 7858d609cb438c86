"""Job kind `ingest`: read an operational log file and store it as a dataset."""

from __future__ import annotations

from pathlib import Path

from exampc.ingest import Overrides, read_log
from store.repository import add_dataset
from store.settings import get_settings
from workers.jobs import JobContext, job_kind


@job_kind("ingest")
def ingest(ctx: JobContext) -> dict:
    """params: path, optional name and the Overrides fields (ol_step, horizon, ...)."""
    params = dict(ctx.params)
    path = Path(params.pop("path"))
    name = params.pop("name", path.stem)
    bounds = params.pop("bounds", None)
    overrides = Overrides(**params, bounds={k: tuple(v) for k, v in (bounds or {}).items()})
    ctx.set_total(1)
    done = ctx.done_parts()
    if 0 in done:
        return done[0]
    log = read_log(path, overrides, get_settings().upload_max_bytes)

    def write(session, job_result):
        job_result["dataset_id"] = add_dataset(session, log, name, path.name)
        return {"dataset_id": job_result["dataset_id"], "instances": len(log)}

    return ctx.record_part(0, write)
