"""Liveness (the process answers) and readiness (store reachable, schema at the newest revision)."""

from __future__ import annotations

from alembic.runtime.migration import MigrationContext
from exampc.backend.deps import StoreDep
from exampc.backend.routing import Route
from exampc.store.migrate import head_revision
from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy.exc import SQLAlchemyError

router = APIRouter(tags=["health"], route_class=Route)


class Liveness(BaseModel):
    status: str


class Readiness(BaseModel):
    """ready: the store answers and its schema revision is the newest (head)."""

    ready: bool
    revision: str | None
    head: str | None
    message: str


@router.get("/health", response_model=Liveness)
def liveness():
    return {"status": "ok"}


@router.get("/health/ready", response_model=Readiness, responses={503: {"model": Readiness}})
def readiness(store: StoreDep):
    """200 when ready, 503 (same body) when not."""
    head = head_revision()
    try:
        with store.engine.connect() as conn:
            revision = MigrationContext.configure(conn).get_current_revision()
    except SQLAlchemyError as exc:
        body = Readiness(
            ready=False,
            revision=None,
            head=head,
            message=f"store unreachable ({type(exc).__name__})",
        )
        return JSONResponse(body.model_dump(), 503)
    if revision != head:
        message = f"schema at {revision}, newest is {head}: restart to upgrade"
        return JSONResponse(
            Readiness(ready=False, revision=revision, head=head, message=message).model_dump(), 503
        )
    return Readiness(ready=True, revision=revision, head=head, message="ok")
