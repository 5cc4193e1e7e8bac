"""sweeps on the fleet: a run's sweep and who answers its proposals (the oracle for a sweep)

Revision ID: s3agent_sweeps
Revises: hagent_external_runs
Create Date: 2026-12-17 19:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "s3agent_sweeps"
down_revision: str | None = "hagent_external_runs"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.add_column(sa.Column("sweep", sa.String(length=64), nullable=True))
        batch_op.add_column(
            sa.Column("person", sa.String(length=16), nullable=False, server_default="browser")
        )
        batch_op.create_index("ix_runs_sweep", ["sweep"])


def downgrade() -> None:
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.drop_index("ix_runs_sweep")
        batch_op.drop_column("person")
        batch_op.drop_column("sweep")
