"""The database layer: SQLite pragmas, immediate write transactions, and the migrations."""

from __future__ import annotations

from pathlib import Path

import psycopg
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.config import Config
from alembic.migration import MigrationContext
from sqlalchemy import event, inspect, text

from app.core.db import (
    MIGRATIONS_DIR,
    dispose_engine,
    get_engine,
    read_session,
    upgrade_database,
    write_session,
)
from app.core.notify import close_notifier, notify_run
from app.models import Base, ProposalRow, Run
from tests.support.postgres import PostgresServer


def test_sqlite_runs_in_wal_mode_with_a_busy_timeout(sqlite_url: str) -> None:
    with get_engine(sqlite_url).connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 10_000
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1


def test_writes_begin_immediate_and_reads_deferred(sqlite_url: str) -> None:
    db_url = sqlite_url
    statements: list[str] = []
    engine = get_engine(db_url)

    def record(conn, cursor, statement, *args) -> None:  # noqa: ANN001
        statements.append(statement)

    event.listen(engine, "before_cursor_execute", record)
    try:
        with write_session(db_url) as session:
            session.execute(text("SELECT 1"))
        with read_session(db_url) as session:
            session.execute(text("SELECT 2"))
    finally:
        event.remove(engine, "before_cursor_execute", record)
    assert statements == ["BEGIN IMMEDIATE", "SELECT 1", "BEGIN", "SELECT 2"]


def test_migrations_give_the_schema_the_models_describe(db_url: str) -> None:
    """`db_url` was migrated from empty: the same migrations give each engine the models' schema."""
    with get_engine(db_url).connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        tables = set(inspect(conn).get_table_names())
    assert diff == []
    assert {
        "runs", "proposals", "decisions", "episodes", "sessions", "overseers", "leases",
        "alembic_version",
    } <= tables  # fmt: skip


def test_keys_are_64_bit(db_url: str) -> None:
    """PostgreSQL's INTEGER is 32-bit: a run or proposal id past 2**31 must still fit."""
    big = 2**62
    with write_session(db_url) as session:
        session.add(
            Run(id=big, env="gridworld", condition="pg", seed=0, config={}, total_episodes=1,
                handover=1, created_by="t")
        )  # fmt: skip
    with write_session(db_url) as session:
        session.add(ProposalRow(id=big + 1, run_id=big, seq=0, episode=1, step=0, phase="random",
                             state=None, action=0))  # fmt: skip
    with read_session(db_url) as session:
        assert session.get(ProposalRow, big + 1).run_id == big


def test_upgrade_twice_is_a_no_op(db_url: str) -> None:
    upgrade_database(db_url)
    with get_engine(db_url).connect() as conn:
        version = conn.exec_driver_sql("SELECT version_num FROM alembic_version").scalar()
    assert version == "hagent_external_runs"


def test_upgrade_keeps_old_proposals_with_reset_seed_0_nothing_executed(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'old.sqlite'}"
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    config.set_main_option("sqlalchemy.url", url)
    command.upgrade(config, "0001")
    with get_engine(url).begin() as conn:
        conn.exec_driver_sql(
            "INSERT INTO runs (id, env, condition, seed, config, status, phase, episode, "
            "total_episodes, handover, human_labels, blocker_decisions, blocker_active, "
            "catastrophes, created_by, created_at, attempts) VALUES (1, 'island', 'pg', 0, '{}', "
            "'finished', 'done', 7, 7, 10, 0, 0, 0, 0, 'ada', '2026-12-01 00:00:00', 1)"
        )
        conn.exec_driver_sql(
            "INSERT INTO proposals (id, run_id, seq, episode, step, phase, state, action, "
            "created_at) VALUES (1, 1, 0, 1, 0, 'random', '[1, 4]', 2, '2026-12-01 00:00:00')"
        )
    upgrade_database(url)
    with get_engine(url).connect() as conn:
        row = conn.exec_driver_sql(
            "SELECT runs.env, state, reset_seed, executed FROM proposals "
            "JOIN runs ON run_id = runs.id"
        ).one()
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    # The runs table was rebuilt to widen `env`; its proposals survive it.
    assert tuple(row) == ("island", "[1, 4]", 0, "[]")


def _connections_to(postgres: PostgresServer, url: str) -> int:
    database = url.rsplit("/", 1)[1]
    with psycopg.connect(postgres._dsn(), autocommit=True) as conn:
        return conn.execute(
            "SELECT count(*) FROM pg_stat_activity WHERE datname = %s", (database,)
        ).fetchone()[0]


def test_a_released_database_holds_no_connections(postgres: PostgresServer) -> None:
    """What the fixtures do after each test: a process done with a database closes its pool and
    its notifier's connection (one test process once held 95 idle ones)."""
    url = postgres.new_database()
    upgrade_database(url)
    with read_session(url) as session:
        session.execute(text("SELECT 1"))
    notify_run(url, 1)
    assert _connections_to(postgres, url) == 2  # the pooled one and the notifier's
    dispose_engine(url)
    close_notifier(url)
    assert _connections_to(postgres, url) == 0
