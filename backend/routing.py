"""The routes' class: request bodies parsed by orjson.

A page of the live monitor's forecasts carries a few hundred instances of a few hundred
features; the json module took 8 ms to parse them, holding the interpreter while live
appends waited. orjson takes a fifth of that. A body it refuses (NaN or Infinity, which
the json module reads and the checks then name) is read by the json module as before.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import orjson
from fastapi import Request, Response
from fastapi.routing import APIRoute


class _Request(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            try:
                self._json = orjson.loads(body)
            except orjson.JSONDecodeError:
                self._json = json.loads(body)  # NaN, Infinity; or the json module's error
        return self._json


class Route(APIRoute):
    def get_route_handler(self) -> Callable:
        handler = super().get_route_handler()

        async def handle(request: Request) -> Response:
            return await handler(_Request(request.scope, request.receive))

        return handle
