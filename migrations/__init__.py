"""Alembic revisions of the store; run them with `store.migrate.upgrade(url)`."""
