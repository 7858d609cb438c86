"""Dependencies of the routers: the store, sessions, settings and the bearer-token checks."""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

from exampc.backend.errors import ApiError
from exampc.backend.served import ModelCache
from exampc.config import Settings
from exampc.store.db import Store
from fastapi import Depends, Path, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

_bearer = HTTPBearer(auto_error=False, description="EXAMPC_API_TOKEN")
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]


# The cheap dependencies are coroutines: FastAPI runs a plain function dependency in its
# thread pool, and those hops (and the GIL contention between the threads) were most of
# the latency of a prediction under load.
async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_models(request: Request) -> ModelCache:
    return request.app.state.models


StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
ModelsDep = Annotated[ModelCache, Depends(get_models)]


def get_db(store: StoreDep) -> Iterator[Session]:
    """A read session for the request; writers open `store.write()` themselves."""
    with store.read() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_db)]


def _check_token(settings: Settings, credentials: HTTPAuthorizationCredentials | None) -> None:
    """401 without a bearer token, 403 with a wrong one (or with none configured)."""
    if credentials is None:
        raise ApiError(
            "this needs a bearer token: send 'Authorization: Bearer <EXAMPC_API_TOKEN>'",
            401,
            {"WWW-Authenticate": "Bearer"},
        )
    if settings.api_token is None:
        raise ApiError("writes are disabled: the server has no EXAMPC_API_TOKEN", 403)
    given = credentials.credentials.encode()
    if not hmac.compare_digest(given, settings.api_token.get_secret_value().encode()):
        raise ApiError("the bearer token is not valid", 403)


async def require_write(settings: SettingsDep, credentials: Credentials) -> None:
    """Writes (uploads, simulations, training, cancel) always need the token."""
    _check_token(settings, credentials)


async def require_read(request: Request) -> None:
    """Reads need the token only when `api_private_reads` is set.

    One dependency on the request, not on the settings and the bearer scheme: each
    dependency FastAPI resolves costs every read, and most deployments keep reads open.
    The bearer scheme stays in the OpenAPI document through the writes."""
    settings: Settings = request.app.state.settings
    if settings.api_private_reads:
        _check_token(settings, await _bearer(request))


@dataclass(frozen=True)
class PageParams:
    """limit / offset of a list; every list answers with its total."""

    limit: int = 100
    offset: int = 0


async def page_params(
    limit: Annotated[int, Query(ge=1, le=1000, description="items per page")] = 100,
    offset: Annotated[int, Query(ge=0, le=2**40, description="items to skip")] = 0,
) -> PageParams:
    return PageParams(limit, offset)


PageDep = Annotated[PageParams, Depends(page_params)]
# Row ids as the store can hold them (SQLite integers are 64-bit signed).
RowId = Annotated[int, Path(ge=1, le=2**62)]
