"""Engines and sessions. SQLite: WAL, busy timeout, foreign keys; PostgreSQL by URL."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exampc.config import get_settings
from sqlalchemy import Engine, Executable, create_engine, event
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
        self._compiled: dict[tuple, Compiled] = {}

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
    def append(self) -> Iterator[Appending]:
        """One write transaction on a pooled DBAPI connection, committed on leaving or rolled
        back: for the write of every control step of a live run. The ORM's unit of work
        cost ten times the statements, and Core's execution ~40 us a statement and as much
        a transaction; the statements here are compiled once (`Appending`)."""
        raw = self.engine.raw_connection()
        sqlite = self.engine.dialect.name == "sqlite"
        try:
            cursor = raw.cursor()
            if sqlite:  # autocommit mode (see make_engine): the write lock taken up front
                cursor.execute("BEGIN IMMEDIATE")
            yield Appending(cursor, self.engine.dialect, self._compiled)
            if sqlite:
                cursor.execute("COMMIT")
            else:
                raw.commit()
        except BaseException:
            if sqlite:
                if raw.driver_connection.in_transaction:
                    raw.driver_connection.execute("ROLLBACK")
            else:
                raw.rollback()
            raise
        finally:
            raw.close()  # back to the pool

    def close(self) -> None:
        self.engine.dispose()


@dataclass(frozen=True)
class Compiled:
    """A Core statement compiled for a dialect: its SQL, the order of its parameters for a
    positional paramstyle (SQLite's ?; None: by name), and the types' bind processors
    (JSON to text, datetimes to SQLite's text), as Core would apply them."""

    sql: str
    names: tuple[str, ...] | None
    processors: dict[str, Any]

    @classmethod
    def of(cls, statement: Executable, dialect, columns: tuple[str, ...] | None = None):
        compiled = statement.compile(dialect=dialect, column_keys=columns)
        names = compiled.positiontup
        processors = {}
        for name, bind in compiled.binds.items():
            processor = bind.type.bind_processor(dialect)
            if processor is not None:
                processors[name] = processor
        return cls(compiled.string, None if names is None else tuple(names), processors)

    def args(self, params: dict[str, Any]) -> tuple | dict[str, Any]:
        if self.processors:
            params = {
                **params,
                **{k: f(params[k]) for k, f in self.processors.items() if k in params},
            }
        return params if self.names is None else tuple(params[n] for n in self.names)


class Appending:
    """The statements of one `Store.append` transaction, run on its DBAPI cursor. Each is
    compiled on its first use in the store and kept (the live append's are module-level)."""

    def __init__(self, cursor, dialect, compiled: dict[Executable, Compiled]):
        self.cursor, self._dialect, self._compiled = cursor, dialect, compiled

    def _sql(self, statement: Executable, columns: tuple[str, ...] | None) -> Compiled:
        key = (statement, columns)
        compiled = self._compiled.get(key)
        if compiled is None:
            compiled = self._compiled[key] = Compiled.of(statement, self._dialect, columns)
        return compiled

    def execute(self, statement: Executable, params: dict[str, Any]) -> list[tuple]:
        """Run a statement; the rows it returns (none for a write)."""
        compiled = self._sql(statement, None)
        self.cursor.execute(compiled.sql, compiled.args(params))
        return self.cursor.fetchall() if self.cursor.description else []

    def insert(self, statement: Executable, rows: list[dict[str, Any]]) -> None:
        """INSERT rows, all with the same keys: the columns given."""
        compiled = self._sql(statement, tuple(rows[0]))
        self.cursor.executemany(compiled.sql, [compiled.args(r) for r in rows])


def open_store(url: str | None = None, upgrade: bool = True) -> Store:
    """Open the store at url (default: the settings'), upgrading its schema to the newest."""
    url = url or get_settings().url
    if upgrade:
        from exampc.store.migrate import upgrade as upgrade_schema

        upgrade_schema(url)
    return Store(url, make_engine(url))
