"""external runs: the blockers a worker fits for a client's run (app.client.OverseenEnv)

Revision ID: hagent_external_runs
Revises: hpage_reason
Create Date: 2026-12-17 16:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "hagent_external_runs"
down_revision: str | None = "hpage_reason"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "blocker_fits",
        sa.Column("id", sa.BigInteger().with_variant(sa.Integer(), "sqlite"), nullable=False),
        sa.Column("run_id", sa.BigInteger().with_variant(sa.Integer(), "sqlite"), nullable=False),
        sa.Column("labels", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("worker_id", sa.String(length=128), nullable=True),
        sa.Column("claimed_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("weights", sa.LargeBinary(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("run_id", "labels", name="uq_blocker_fits_run_labels"),
    )
    op.create_index("ix_blocker_fits_run_id", "blocker_fits", ["run_id"])
    op.create_index("ix_blocker_fits_status", "blocker_fits", ["status"])


def downgrade() -> None:
    op.drop_index("ix_blocker_fits_status", table_name="blocker_fits")
    op.drop_index("ix_blocker_fits_run_id", table_name="blocker_fits")
    op.drop_table("blocker_fits")
