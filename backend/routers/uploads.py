"""Upload of an operational log (multipart) -> a new dataset, validated like `exampc ingest`
(both go through store.repository.validate_upload).

The body is counted while it streams in: past the limit the upload stops with
413 before the rest is read. Form fields override the file's own metadata.
"""

from __future__ import annotations

import json
from collections.abc import AsyncIterator

from exampc.backend.deps import SettingsDep, StoreDep, require_write
from exampc.backend.errors import ErrorBody, PayloadTooLarge, Unprocessable
from exampc.backend.routing import Route
from exampc.backend.schemas.datasets import DatasetOut
from exampc.store.models import Dataset
from exampc.store.repository import validate_upload
from fastapi import APIRouter, Depends, Request
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile
from starlette.formparsers import MultiPartException, MultiPartParser

from exampc.ingest import Overrides, parse_bounds

router = APIRouter(tags=["uploads"], route_class=Route)
FORM_OVERHEAD = 64 * 1024  # bytes of multipart framing and form fields allowed beyond the file


class UploadOptions(BaseModel):
    """Form fields beside the file. bounds: JSON object, variable -> [lower, upper]."""

    model_config = ConfigDict(extra="forbid")

    name: str | None = Field(None, max_length=200, description="dataset name (default: file stem)")
    ol_step: float | None = Field(None, gt=0, description="s between OL samples")
    horizon: float | None = Field(None, gt=0, description="OL horizon T_H in s")
    sections: int | None = Field(None, ge=1, le=100)
    order: int | None = Field(None, ge=0, le=30)
    regions: int | None = Field(None, ge=1, le=100)
    bounds: str | None = Field(None, max_length=10_000, description='e.g. {"vx": [0, 6]}')
    ol_steps: str | None = Field(None, max_length=10_000, description='s per variable: {"u": 0.1}')
    ol_times: str | None = Field(
        None, max_length=100_000, description='sample times (s) per variable: {"x": [0, 0.1]}'
    )
    held: str | None = Field(
        None, max_length=10_000, description='variables held over each interval: ["u"]; [] none'
    )

    def overrides(self) -> Overrides:
        return Overrides(
            ol_step=self.ol_step,
            horizon=self.horizon,
            sections=self.sections,
            order=self.order,
            regions=self.regions,
            bounds=_json("bounds", self.bounds, '{"vx": [0, 6]}', parse_bounds),
            ol_steps=_json("ol_steps", self.ol_steps, '{"u": 0.1}', dict),
            ol_times=_json("ol_times", self.ol_times, '{"x": [0, 0.05, 0.2]}', dict),
            held=_json("held", self.held, '["u"]', list),
        )


def _json(field: str, text: str | None, example: str, shape):
    """A JSON form field in the shape wanted; the values themselves are checked at ingest."""
    if text is None or text == "":
        return None
    try:
        value = json.loads(text)
        if not isinstance(value, dict if shape in (dict, parse_bounds) else list):
            raise TypeError(field)
        return shape(value)
    except (ValueError, TypeError, AttributeError):
        raise Unprocessable(f"{field} must be JSON such as {example}, got {text[:80]!r}") from None


def _request_body() -> dict:
    schema = UploadOptions.model_json_schema()
    properties = {"file": {"type": "string", "format": "binary"}, **schema["properties"]}
    form = {"type": "object", "required": ["file"], "properties": properties}
    return {"required": True, "content": {"multipart/form-data": {"schema": form}}}


async def _limited(stream: AsyncIterator[bytes], limit: int) -> AsyncIterator[bytes]:
    """The body's chunks; 413 once it is past the file limit plus the form's framing."""
    seen = 0
    async for chunk in stream:
        seen += len(chunk)
        if seen > limit + FORM_OVERHEAD:
            raise PayloadTooLarge(f"the upload exceeds the limit of {limit} bytes")
        yield chunk


@router.post(
    "/uploads",
    status_code=201,
    response_model=DatasetOut,
    dependencies=[Depends(require_write)],
    openapi_extra={"requestBody": _request_body()},
    responses={413: {"model": ErrorBody, "description": "the file is over the upload limit"}},
)
async def upload_log(request: Request, store: StoreDep, settings: SettingsDep):
    """Store a CSV, Parquet or JSON-lines log as a new dataset; 422 names the row and column."""
    limit = settings.upload_max_bytes
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > limit + FORM_OVERHEAD:
        raise PayloadTooLarge(f"the upload has {declared} bytes; the limit is {limit}")
    if not request.headers.get("content-type", "").startswith("multipart/form-data"):
        raise Unprocessable("send the log as multipart/form-data with the file in field 'file'")
    stream = _limited(request.stream(), limit)
    try:
        form = await MultiPartParser(request.headers, stream, max_files=1, max_fields=20).parse()
    except MultiPartException as exc:
        if "Too many files" in exc.message:
            raise Unprocessable("send one log file per upload, in field 'file'") from None
        raise Unprocessable(f"the multipart body cannot be read: {exc.message}") from None
    try:
        upload = form.get("file")
        if not isinstance(upload, UploadFile):
            raise Unprocessable("the form needs the log file in field 'file'")
        fields = {k: v for k, v in form.multi_items() if k != "file"}
        repeated = sorted({k for k, _ in form.multi_items() if len(form.getlist(k)) > 1})
        if repeated:
            raise Unprocessable(f"the form field {repeated[0]!r} is given more than once")
        try:
            options = UploadOptions.model_validate(fields)
        except ValidationError as exc:
            message = "; ".join(f"{e['loc'][0]}: {e['msg']}" for e in exc.errors())
            raise Unprocessable(message) from None
        data = await upload.read()
        if len(data) > limit:
            raise PayloadTooLarge(f"the file has {len(data)} bytes; the limit is {limit}")
        filename = upload.filename or ""  # cut to its base name where it is validated
        return await run_in_threadpool(_store_log, store, data, filename, options, limit)
    finally:
        await form.close()


def _store_log(store, data: bytes, filename: str, options: UploadOptions, limit: int):
    upload = validate_upload(data, filename, options.overrides(), options.name, max_bytes=limit)
    with store.write() as session:
        dataset_id = upload.store(session)
    with store.read() as session:
        return DatasetOut.model_validate(session.get(Dataset, dataset_id))
