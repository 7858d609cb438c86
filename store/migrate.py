"""Alembic, configured in code: `upgrade(url)` and `downgrade(url)` over `migrations/`;
`check_current(url)` for a process that must find the schema upgraded already."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

from exampc import migrations

SCRIPT_LOCATION = Path(migrations.__file__).parent


def alembic_config(url: str) -> Config:
    config = Config()
    config.set_main_option("script_location", str(SCRIPT_LOCATION))
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def upgrade(url: str, revision: str = "head") -> None:
    """Bring the schema at url up to revision (default: the newest)."""
    command.upgrade(alembic_config(url), revision)


class SchemaNotCurrent(RuntimeError):
    """A store whose schema is not at the newest revision, opened by a process that must not
    upgrade it (a server process of `exampc api`, started after the upgrade)."""


def head_revision() -> str:
    """The newest revision in `migrations/`."""
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config("")).get_current_head()


def check_current(url: str) -> None:
    """Raise SchemaNotCurrent unless the schema at url is at the newest revision."""
    revision, head = current(url), head_revision()
    if revision != head:
        raise SchemaNotCurrent(
            f"schema at {revision}, newest is {head}: `exampc api` upgrades it before serving"
        )


def downgrade(url: str, revision: str = "base") -> None:
    """Take the schema at url down to revision (default: empty)."""
    command.downgrade(alembic_config(url), revision)


def current(url: str) -> str | None:
    """The revision the schema at url is at, or None for an empty database."""
    from alembic.runtime.migration import MigrationContext
    from exampc.store.db import make_engine

    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return MigrationContext.configure(conn).get_current_revision()
    finally:
        engine.dispose()
