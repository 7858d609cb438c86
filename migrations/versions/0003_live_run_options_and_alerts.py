"""live runs: their monitoring options, and the alerts raised while they ran

A user's controller streams a run: the run keeps the monitor, approximate NMPC,
solve-time budget and webhook it is watched with; each alert (predicted deadline
miss, forecast out of domain, KPI far from its forecast) is stored once per
instance and kind, so a resent append raises none twice.

Revision ID: 0003
Revises: 0002
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("runs", sa.Column("options", sa.JSON(), nullable=True))
    op.create_table(
        "alerts",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("step", sa.Integer(), nullable=False),
        sa.Column("t", sa.Float(), nullable=False),
        sa.Column("kind", sa.String(length=50), nullable=False),
        sa.Column("message", sa.Text(), nullable=False),
        sa.Column("detail", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("run_id", "step", "kind"),
    )


def downgrade() -> None:
    op.drop_table("alerts")
    # in place, as 0002 does: a batch copy of runs would cascade to its instances
    op.execute("ALTER TABLE runs DROP COLUMN options")
