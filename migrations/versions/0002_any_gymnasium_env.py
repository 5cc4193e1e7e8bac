"""any gymnasium env: a proposal's reset seed and executed actions, any JSON state

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-20 10:12:03.518204
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:

    # A proposal stored before this revision keeps reset seed 0 and no executed actions: its state
    # is still right, but rebuilding it shows the episode's start.
    with op.batch_alter_table("proposals", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("reset_seed", sa.BigInteger(), server_default="0", nullable=False)
        )
        batch_op.add_column(sa.Column("executed", sa.JSON(), server_default="[]", nullable=False))
        batch_op.alter_column("state", existing_type=sa.JSON(), nullable=True)

    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.alter_column(
            "env",
            existing_type=sa.String(length=32),
            type_=sa.String(length=200),
            existing_nullable=False,
        )


def downgrade() -> None:

    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.alter_column(
            "env",
            existing_type=sa.String(length=200),
            type_=sa.String(length=32),
            existing_nullable=False,
        )

    with op.batch_alter_table("proposals", schema=None) as batch_op:
        batch_op.alter_column("state", existing_type=sa.JSON(), nullable=False)
        batch_op.drop_column("executed")
        batch_op.drop_column("reset_seed")
