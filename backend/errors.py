"""One JSON error shape for every failure: `{"error": {"status": 404, "message": "..."}}`.

The core's and the store's specific exceptions map to 4xx with their own
message; anything else is a 500 that is logged here and never shows a trace.
"""

from __future__ import annotations

import logging

from exampc.store.repository import RowsDoNotFit, SequenceConflict, StoreError
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException

from exampc.ingest import LogError
from exampc.learning.dataset import DatasetError
from exampc.learning.explain import ExplainError
from exampc.spline import LayoutError

log = logging.getLogger("exampc.api")


class ApiError(Exception):
    """A request the API refuses, with the status and a message a user can act on."""

    status = 400

    def __init__(self, message: str, status: int | None = None, headers: dict | None = None):
        super().__init__(message)
        self.message, self.headers = message, headers
        if status is not None:
            self.status = status


class NotFound(ApiError):
    status = 404


class Unprocessable(ApiError):
    status = 422


class PayloadTooLarge(ApiError):
    status = 413


class Conflict(ApiError):
    status = 409


class ErrorDetail(BaseModel):
    status: int
    message: str


class ErrorBody(BaseModel):
    """The body of every error response."""

    error: ErrorDetail


def error_response(status: int, message: str, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"error": {"status": status, "message": message}}, status, headers)


# Exceptions of the core and the store whose message is meant for the user.
USER_ERRORS: dict[type[Exception], int] = {
    StoreError: 404,
    RowsDoNotFit: 422,
    SequenceConflict: 409,
    LogError: 422,
    DatasetError: 422,
    ExplainError: 422,
    LayoutError: 422,
}


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err.get("loc", ()))
        parts.append(f"{where}: {err.get('msg', 'invalid')}")
    return "; ".join(parts) or "the request is not valid"


def install(app: FastAPI) -> None:
    """Register the handlers that give every error the one shape."""

    @app.exception_handler(ApiError)
    async def _api(_: Request, exc: ApiError):
        return error_response(exc.status, exc.message, exc.headers)

    for kind, status in USER_ERRORS.items():

        async def _user(_: Request, exc: Exception, status: int = status):
            return error_response(status, str(exc))

        app.add_exception_handler(kind, _user)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError):
        return error_response(422, _validation_message(exc))

    @app.exception_handler(HTTPException)
    async def _http(_: Request, exc: HTTPException):
        # FastAPI's only 400 is a body it cannot parse: a bad body, hence 422
        status = 422 if exc.status_code == 400 else exc.status_code
        return error_response(status, str(exc.detail), getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _crash(request: Request, exc: Exception):
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return error_response(500, "internal error; the server log has the details")


ERROR_RESPONSES = {
    status: {"model": ErrorBody, "description": text}
    for status, text in (
        (401, "no bearer token"),
        (403, "wrong bearer token, or writes disabled"),
        (404, "unknown id"),
        (413, "request body over the size limit"),
        (422, "bad request body or parameters"),
    )
}
