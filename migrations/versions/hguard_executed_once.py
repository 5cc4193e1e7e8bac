"""each executed action stored once: a proposal keeps what is new since the episode's previous one

Revision ID: hguard_executed_once
Revises: 0004
Create Date: 2026-12-17 16:00:00.000000

`proposals.executed` held the episode's whole history before each proposal, so an episode of n
steps stored about n^2 / 2 ints (one 793-step CliffWalking episode: 339 010). It now holds the
actions executed since the episode's previous proposal, and `executed_from` how many of that
proposal's actions come first (`app.models.ProposalRow.executed` puts them together).
"""

from collections.abc import Iterator, Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "hguard_executed_once"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

BATCH = 5000

proposals = sa.table(
    "proposals",
    sa.column("id", sa.BigInteger),
    sa.column("run_id", sa.BigInteger),
    sa.column("episode", sa.Integer),
    sa.column("seq", sa.Integer),
    sa.column("executed", sa.JSON),
    sa.column("executed_from", sa.Integer),
)


def _runs(conn: sa.Connection) -> Iterator[list[tuple[int, int, list[int]]]]:
    """Per run, (id, episode, executed) of its proposals in (episode, seq) order: one run in
    memory at a time."""
    run_id = -1
    while True:
        run_id = conn.scalar(
            sa.select(sa.func.min(proposals.c.run_id)).where(proposals.c.run_id > run_id)
        )
        if run_id is None:
            return
        rows = conn.execute(
            sa.select(proposals.c.id, proposals.c.episode, proposals.c.executed)
            .where(proposals.c.run_id == run_id)
            .order_by(proposals.c.episode, proposals.c.seq)
        ).all()
        yield [(pid, episode, list(executed or [])) for pid, episode, executed in rows]


def upgrade() -> None:
    with op.batch_alter_table("proposals", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("executed_from", sa.Integer(), nullable=False, server_default="0")
        )
    conn = op.get_bind()
    for rows in _runs(conn):
        changes = []
        previous: tuple[int | None, list[int]] = (None, [])
        for proposal_id, episode, executed in rows:
            before = previous[1] if previous[0] == episode else []
            if before and executed[: len(before)] == before:
                changes.append(
                    {"pid": proposal_id, "tail": executed[len(before) :], "start": len(before)}
                )
            previous = (episode, executed)
        _store(conn, changes)


def downgrade() -> None:
    conn = op.get_bind()
    starts = dict(conn.execute(sa.select(proposals.c.id, proposals.c.executed_from)).all())
    for rows in _runs(conn):
        changes = []
        previous: tuple[int | None, list[int]] = (None, [])
        for proposal_id, episode, tail in rows:
            before = previous[1] if previous[0] == episode else []
            whole = before[: starts[proposal_id]] + tail
            if starts[proposal_id]:
                changes.append({"pid": proposal_id, "tail": whole, "start": 0})
            previous = (episode, whole)
        _store(conn, changes)
    with op.batch_alter_table("proposals", schema=None) as batch_op:
        batch_op.drop_column("executed_from")


def _store(conn: sa.Connection, changes: list[dict]) -> None:
    for start in range(0, len(changes), BATCH):
        conn.execute(
            proposals.update()
            .where(proposals.c.id == sa.bindparam("pid"))
            .values(executed=sa.bindparam("tail"), executed_from=sa.bindparam("start")),
            changes[start : start + BATCH],
        )
