"""model artifacts in a table of their own

Kept in the models row, a forest's pickled bytes (megabytes) sat before the row's
later columns, and SQLite walked their overflow pages on every list of models.

Revision ID: 0002
Revises: 0001
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "model_artifacts",
        sa.Column("model_id", sa.Integer(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(["model_id"], ["models.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("model_id"),
    )
    op.execute(
        "INSERT INTO model_artifacts (model_id, data) "
        "SELECT id, artifact FROM models WHERE artifact IS NOT NULL"
    )
    # ALTER TABLE ... DROP COLUMN in place (SQLite >= 3.35, PostgreSQL): a batch copy of the
    # table would drop the old one, and with foreign keys on, that cascades to its formulas,
    # explanations and artifacts
    op.execute("ALTER TABLE models DROP COLUMN artifact")


def downgrade() -> None:
    op.add_column("models", sa.Column("artifact", sa.LargeBinary(), nullable=True))
    op.execute(
        "UPDATE models SET artifact = "
        "(SELECT data FROM model_artifacts WHERE model_artifacts.model_id = models.id)"
    )
    op.drop_table("model_artifacts")
