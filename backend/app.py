"""The FastAPI application: `create_app(settings)` opens (and upgrades) the store and
mounts one router per resource under /api/v1. OpenAPI at /docs and /openapi.json.

`served_app` is the factory of `exampc api`'s server processes: the command upgraded
the store once before starting them, so each of them only checks the schema."""

from __future__ import annotations

import sys
from contextlib import asynccontextmanager

from exampc.backend import errors
from exampc.backend.deps import require_read
from exampc.backend.limits import JsonBodyLimit
from exampc.backend.live import LiveRuns
from exampc.backend.routers import (
    datasets,
    explanations,
    formulas,
    health,
    jobs,
    live,
    models,
    predictions,
    simulations,
    uploads,
)
from exampc.backend.served import ModelCache, settle_heap
from exampc.config import Settings, get_settings
from exampc.store.db import open_store
from exampc.store.migrate import check_current
from fastapi import Depends, FastAPI

from exampc import API_PREFIX

# s a thread holds the GIL before another may run (Python's default 5 ms): a live append
# arriving while a thread reads instances for the live page waited that long. In
# bench_live.py (3 x 3000 appends each way, interleaved) p99 6.0-7.3 -> 4.6-5.5 ms
GIL_SWITCH_S = 0.0005
RESOURCES = (
    datasets,
    live,
    uploads,
    simulations,
    jobs,
    models,
    predictions,
    explanations,
    formulas,
)


def create_app(settings: Settings | None = None, upgrade: bool = True) -> FastAPI:
    """The API on the store of settings (default: from EXAMPC_* environment variables).

    upgrade: bring the schema to the newest revision first (an app built outside the
    CLI: tests, `uvicorn --factory`); False: raise SchemaNotCurrent unless it is there.
    """
    settings = settings or get_settings()
    if not upgrade:
        check_current(settings.url)
    store = open_store(settings.url, upgrade=upgrade)

    @asynccontextmanager
    async def lifespan(_: FastAPI):
        settle_heap()
        yield
        store.close()

    app = FastAPI(
        title="ExAMPC",
        version="1",
        summary="Explainable and approximate NMPC: predictions, forecasts, formulas, explanations",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.store = store
    app.state.models = ModelCache(store, settings.model_cache_size, settings.explanations_kept)
    app.state.live = LiveRuns(store, app.state.models)
    errors.install(app)
    app.add_middleware(JsonBodyLimit, limit=settings.json_max_bytes)
    app.include_router(health.router, prefix=API_PREFIX)
    # each resource mounted on the app itself: a router nested in a router is matched level
    # by level on every request, which cost a few tenths of a millisecond per request
    for resource in RESOURCES:
        app.include_router(
            resource.router,
            prefix=API_PREFIX,
            dependencies=[Depends(require_read)],
            responses=errors.ERROR_RESPONSES,
        )
    return app


def served_app() -> FastAPI:
    """The app of a server process of `exampc api`, which upgraded the store before."""
    sys.setswitchinterval(GIL_SWITCH_S)
    return create_app(upgrade=False)
