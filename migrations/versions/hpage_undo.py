"""undo: a person's decision taken back, asked again or its label corrected

Revision ID: hpage_undo
Revises: hguard_executed_once
Create Date: 2026-12-17 16:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "hpage_undo"
down_revision: str | None = "hguard_executed_once"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:

    # A decision stored before this revision counts as taken by the worker (it was, long ago):
    # taking it back corrects its label.
    with op.batch_alter_table("decisions", schema=None) as batch_op:
        batch_op.add_column(sa.Column("taken_at", sa.DateTime(timezone=True), nullable=True))
        batch_op.add_column(sa.Column("corrected_to", sa.String(length=8), nullable=True))
        batch_op.add_column(sa.Column("corrected_by", sa.String(length=64), nullable=True))
        batch_op.add_column(sa.Column("corrected_at", sa.DateTime(timezone=True), nullable=True))
        batch_op.add_column(sa.Column("correction_seq", sa.Integer(), nullable=True))
    op.execute("UPDATE decisions SET taken_at = decided_at WHERE decided_by = 'human'")


def downgrade() -> None:

    with op.batch_alter_table("decisions", schema=None) as batch_op:
        for name in ("correction_seq", "corrected_at", "corrected_by", "corrected_to", "taken_at"):
            batch_op.drop_column(name)
