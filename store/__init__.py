"""The relational store: schema, sessions, migrations and repository functions.

Open it with `open_store()`; it upgrades its schema to the newest Alembic revision.
"""

from exampc.store.db import Store, open_store

__all__ = ["Store", "open_store"]
