"""many people, many workers: overseer accounts, session expiry, leases, 64-bit keys

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15 03:05:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

Id = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
UTCDateTime = lambda: sa.DateTime(timezone=True)  # noqa: E731 - as app.models stores it

KEYS = {
    "runs": ("id",),
    "proposals": ("id", "run_id"),
    "decisions": ("id", "proposal_id", "run_id"),
    "episodes": ("id", "run_id"),
}
"""The integer keys PostgreSQL made 32-bit (SQLite's are 64-bit already); and the seed."""


def _resize_keys(to: sa.types.TypeEngine) -> None:
    if op.get_bind().dialect.name == "sqlite":
        return
    for table, columns in KEYS.items():
        for column in columns:
            op.alter_column(table, column, type_=to, existing_nullable=False)
    op.alter_column("runs", "seed", type_=to, existing_nullable=False)  # seeds reach 2**32 - 1


def upgrade() -> None:
    _resize_keys(sa.BigInteger())
    op.create_table(
        "overseers",
        sa.Column("id", Id, primary_key=True),
        sa.Column("name", sa.String(64), nullable=False, unique=True),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("token_hash", sa.String(64), nullable=False, unique=True),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.Column("revoked_at", UTCDateTime(), nullable=True),
    )
    op.create_table(
        "leases",
        sa.Column("id", Id, primary_key=True),
        sa.Column("run_id", Id, sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("worker_id", sa.String(128), nullable=False),
        sa.Column("acquired_at", UTCDateTime(), nullable=False),
        sa.Column("expires_at", UTCDateTime(), nullable=False),
        sa.Column("ended_at", UTCDateTime(), nullable=True),
        sa.Column("outcome", sa.String(16), nullable=True),
    )
    op.create_index("ix_leases_run_id", "leases", ["run_id"])
    with op.batch_alter_table("runs") as batch_op:
        batch_op.add_column(sa.Column("lease_expires_at", UTCDateTime(), nullable=True))
        batch_op.add_column(sa.Column("cancelled_by", sa.String(64), nullable=True))
    # Sessions from before accounts were all opened with the one token, the admin's; they have no
    # expiry and so are signed out.
    with op.batch_alter_table("sessions") as batch_op:
        batch_op.add_column(
            sa.Column("role", sa.String(16), server_default="admin", nullable=False)
        )
        batch_op.add_column(sa.Column("expires_at", UTCDateTime(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("sessions") as batch_op:
        batch_op.drop_column("expires_at")
        batch_op.drop_column("role")
    with op.batch_alter_table("runs") as batch_op:
        batch_op.drop_column("cancelled_by")
        batch_op.drop_column("lease_expires_at")
    op.drop_index("ix_leases_run_id", "leases")
    op.drop_table("leases")
    op.drop_table("overseers")
    _resize_keys(sa.Integer())
