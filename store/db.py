"""Engines and sessions. SQLite: WAL, busy timeout, foreign keys; PostgreSQL by URL."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from exampc.config import get_settings
from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

BUSY_TIMEOUT_S = 30.0
_WRITE = "exampc_write"  # execution option: this transaction will write


def make_engine(url: str) -> Engine:
    """An engine for url; SQLite files get WAL, a busy timeout and foreign keys."""
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite":
        return create_engine(url, pool_pre_ping=True)
    if parsed.database and parsed.database != ":memory:":
        Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(url, connect_args={"timeout": BUSY_TIMEOUT_S})

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection, _record):
        # Transactions are begun below, so that writers can take the write lock up front.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute(f"PRAGMA busy_timeout={int(BUSY_TIMEOUT_S * 1000)}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn):
        # A writer that began DEFERRED and read first could not upgrade its lock without failing.
        immediate = conn.get_execution_options().get(_WRITE, False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

    return engine


@dataclass
class Store:
    """An open store: `read()` and `write()` give sessions, one transaction each."""

    url: str
    engine: Engine

    def __post_init__(self) -> None:
        self._readers = sessionmaker(self.engine, expire_on_commit=False)
        self._writing = self.engine.execution_options(**{_WRITE: True})
        self._writers = sessionmaker(self._writing, expire_on_commit=False)

    @contextmanager
    def read(self) -> Iterator[Session]:
        """A session for reading; nothing it does is committed."""
        with self._readers() as session:
            yield session

    @contextmanager
    def write(self) -> Iterator[Session]:
        """A session whose work is committed as one transaction on leaving, or rolled back."""
        with self._writers() as session, session.begin():
            yield session

    @contextmanager
    def append(self) -> Iterator[Connection]:
        """A Core connection whose work is committed as one write transaction, or rolled
        back: for the write of every control step of a live run, which the ORM's session
        and unit of work made ten times slower than the statements themselves."""
        with self._writing.begin() as connection:
            yield connection

    def close(self) -> None:
        self.engine.dispose()


def open_store(url: str | None = None, upgrade: bool = True) -> Store:
    """Open the store at url (default: the settings'), upgrading its schema to the newest."""
    url = url or get_settings().url
    if upgrade:
        from exampc.store.migrate import upgrade as upgrade_schema

        upgrade_schema(url)
    return Store(url, make_engine(url))
