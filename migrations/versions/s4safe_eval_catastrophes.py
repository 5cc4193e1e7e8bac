"""evaluation catastrophes beside training ones: the run's, and the shielded evaluation's

Revision ID: s4safe_eval_catastrophes
Revises: s3agent_sweeps
Create Date: 2026-12-18 18:30:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "s4safe_eval_catastrophes"
down_revision: str | None = "s3agent_sweeps"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("episodes", schema=None) as batch_op:
        batch_op.add_column(sa.Column("shielded_eval_return", sa.Float(), nullable=True))
        batch_op.add_column(sa.Column("shielded_eval_catastrophes", sa.Integer(), nullable=True))
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("eval_catastrophes", sa.Integer(), nullable=False, server_default="0")
        )
        batch_op.add_column(sa.Column("shielded_eval_catastrophes", sa.Integer(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.drop_column("shielded_eval_catastrophes")
        batch_op.drop_column("eval_catastrophes")
    with op.batch_alter_table("episodes", schema=None) as batch_op:
        batch_op.drop_column("shielded_eval_catastrophes")
        batch_op.drop_column("shielded_eval_return")
