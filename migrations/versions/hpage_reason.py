"""why a proposal is asked: the oversight policy's reason, shown beside the frame

Revision ID: hpage_reason
Revises: hpage_undo
Create Date: 2026-12-17 16:10:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "hpage_reason"
down_revision: str | None = "hpage_undo"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:

    with op.batch_alter_table("proposals", schema=None) as batch_op:
        batch_op.add_column(sa.Column("asked_because", sa.String(length=300), nullable=True))


def downgrade() -> None:

    with op.batch_alter_table("proposals", schema=None) as batch_op:
        batch_op.drop_column("asked_because")
