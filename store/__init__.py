"""The relational store: settings, schema, sessions, migrations and repository functions.

Open it with `open_store()`; it upgrades its schema to the newest Alembic revision.
"""

from exampc.store.db import Store, open_store
from exampc.store.settings import Settings, get_settings

__all__ = ["Settings", "Store", "get_settings", "open_store"]
