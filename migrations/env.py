"""Alembic environment: runs revisions on the URL set by store.migrate."""

from alembic import context
from exampc.store.db import make_engine
from exampc.store.models import Base

config = context.config
engine = make_engine(config.get_main_option("sqlalchemy.url"))
try:
    with engine.connect() as connection:
        context.configure(
            connection=connection,
            target_metadata=Base.metadata,
            render_as_batch=connection.dialect.name == "sqlite",
        )
        with context.begin_transaction():
            context.run_migrations()
        connection.commit()
finally:
    engine.dispose()
