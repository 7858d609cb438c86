"""The request-body limit of the JSON endpoints: 413 past `Settings.json_max_bytes`.

Uploads (multipart) are left to their own, larger limit (backend/routers/uploads.py). A
declared Content-Length over the limit is refused before the body is read; a body sent
without one (chunked) is counted as it streams in and refused once past the limit.
"""

from __future__ import annotations

from exampc.backend.errors import error_response
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send


def _too_large(limit: int) -> str:
    return f"the request body exceeds the limit of {limit} bytes (EXAMPC_JSON_MAX_BYTES)"


class JsonBodyLimit:
    """ASGI middleware: no request body other than a multipart upload over `limit` bytes."""

    def __init__(self, app: ASGIApp, limit: int):
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope["headers"])
        if headers.get(b"content-type", b"").startswith(b"multipart/form-data"):
            return await self.app(scope, receive, send)
        declared = headers.get(b"content-length", b"")
        if declared.isdigit() and int(declared) > self.limit:
            response = error_response(413, _too_large(self.limit))
            return await response(scope, receive, send)
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    # FastAPI passes an HTTPException raised while it reads the body on to
                    # the app's handler, which answers in the one error shape
                    raise HTTPException(413, _too_large(self.limit))
            return message

        return await self.app(scope, counted, send)
