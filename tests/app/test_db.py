"""The database layer: SQLite pragmas, immediate write transactions, and the migrations."""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path

import httpx
import numpy as np
import psycopg
import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.config import Config
from alembic.migration import MigrationContext
from sqlalchemy import event, inspect, select, text
from sqlalchemy.exc import OperationalError

from app.api.deps import DATABASE_AWAY
from app.core import db
from app.core.db import (
    BUSY_TIMEOUT_MS,
    MIGRATIONS_DIR,
    dispose_engine,
    get_engine,
    read_session,
    upgrade_database,
    write_session,
)
from app.core.lease import Heartbeat, claim_run
from app.core.notify import close_notifier, notify_run
from app.models import Base, ProposalRow, Run
from app.worker.loop import DatabaseOverseer, DbHooks
from tests.support.factories import SHORT, TOKEN, add_proposal, add_run, wait_for
from tests.support.postgres import PostgresServer
from tests.support.servers import LiveServer
from tests.support.study import Study
from trainer.types import Decision as TrainerDecision
from trainer.types import Proposal as TrainerProposal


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


def _hold_write_lock(sqlite_url: str, seconds: float | threading.Event) -> threading.Thread:
    """Another connection holds SQLite's write lock, for `seconds` or until the event is set."""
    holder = sqlite3.connect(
        sqlite_url.removeprefix("sqlite:///"), isolation_level=None, check_same_thread=False
    )
    holder.execute("BEGIN IMMEDIATE")

    def release() -> None:
        if isinstance(seconds, threading.Event):
            seconds.wait(60)
        else:
            time.sleep(seconds)
        holder.execute("COMMIT")
        holder.close()

    thread = threading.Thread(target=release)
    thread.start()
    return thread


def test_a_writer_waits_for_a_held_write_lock_and_keeps_its_busy_timeout(sqlite_url: str) -> None:
    get_engine(sqlite_url)  # migrated already; the engine exists before the lock is taken
    holder = _hold_write_lock(sqlite_url, 0.3)
    with write_session(sqlite_url) as session:
        session.execute(text("CREATE TABLE IF NOT EXISTS lock_probe (x INTEGER)"))
        session.execute(text("INSERT INTO lock_probe VALUES (1)"))
        # SQLite's own busy handler is back on for everything after the BEGIN.
        assert session.execute(text("PRAGMA busy_timeout")).scalar() == BUSY_TIMEOUT_MS
    holder.join()
    with read_session(sqlite_url) as session:
        assert session.execute(text("SELECT count(*) FROM lock_probe")).scalar() == 1


def test_a_write_lock_held_past_the_busy_timeout_fails_as_locked(
    sqlite_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(db, "BUSY_TIMEOUT_MS", 200)
    get_engine(sqlite_url)
    done = threading.Event()  # held until the writer has failed, however slow the machine
    holder = _hold_write_lock(sqlite_url, done)
    try:
        with pytest.raises(OperationalError, match="database is locked"):
            with write_session(sqlite_url) as session:
                session.execute(text("SELECT 1"))
    finally:
        done.set()
        holder.join()


def _commit_rows(sqlite_url: str, n: int) -> None:
    for i in range(n):
        with write_session(sqlite_url) as session:
            session.execute(text("CREATE TABLE IF NOT EXISTS wal_probe (x TEXT)"))
            session.execute(text("INSERT INTO wal_probe VALUES (:x)"), {"x": f"{i:0500d}"})


def _rows_in_the_file(sqlite_url: str) -> int:
    """Rows of `wal_probe` in the database file itself, the write-ahead log unread: what a
    checkpoint has copied there; -1 while a checkpoint is copying pages in (an immutable read
    takes no lock, so it can see the file half written: "database disk image is malformed",
    once in a full suite under load)."""
    path = sqlite_url.removeprefix("sqlite:///")
    with closing(sqlite3.connect(f"file:{path}?immutable=1", uri=True)) as file_only:
        try:
            found = file_only.execute("SELECT name FROM sqlite_master WHERE name = 'wal_probe'")
            if found.fetchone() is None:
                return 0
            return file_only.execute("SELECT count(*) FROM wal_probe").fetchone()[0]
        except sqlite3.DatabaseError:
            return -1


def test_a_commit_never_runs_a_checkpoint_the_checkpointer_thread_does(sqlite_url: str) -> None:
    """SQLite's own checkpoint ran inside the commit that grew the log past 1 000 pages and
    synced the file there: 1 commit in about 200 took 15-20 ms longer (the round trip's p99)."""
    with write_session(sqlite_url) as session:
        assert session.execute(text("PRAGMA wal_autocheckpoint")).scalar() == 0
    # 1 200 commits of a page or two each: SQLite's default would have checkpointed in a commit.
    _commit_rows(sqlite_url, 1_200)
    wait_for(
        lambda: _rows_in_the_file(sqlite_url) == 1_200,
        timeout=10 * db.CHECKPOINT_EVERY_S,
        what="the checkpointer copied every commit into the file",
    )


def test_a_long_log_is_restarted_from_its_beginning(
    sqlite_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A log that never saw a moment without a commit during a checkpoint would grow for ever:
    past `RESTART_FRAMES` the checkpointer restarts it."""
    monkeypatch.setattr(db, "RESTART_FRAMES", 50)
    dispose_engine(sqlite_url)  # a checkpointer of its own, off for what follows
    checkpointer = db._cached(sqlite_url).checkpointer
    assert checkpointer is not None
    checkpointer.stop()
    _commit_rows(sqlite_url, 100)
    path = sqlite_url.removeprefix("sqlite:///")
    with closing(sqlite3.connect(path, timeout=0, isolation_level=None)) as probe:
        # A commit during the first checkpoint: SQLite would not restart the log after it.
        probe.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()
        _commit_rows(sqlite_url, 1)
        db._Checkpointer._checkpoint(probe)
        _commit_rows(sqlite_url, 1)
        _, frames, _ = probe.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()[0]
    assert frames <= 5, f"the log holds {frames} frames: it was not restarted"
    assert _rows_in_the_file(sqlite_url) == 102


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
    assert version == "s4safe_eval_catastrophes"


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


# ---- a database that drops its connections or goes away (PostgreSQL) ----


def test_a_commit_the_database_drops_is_tried_again_on_a_clean_session(
    postgres: PostgresServer,
) -> None:
    """The worker's read of a decision whose COMMIT meets a dropped connection reads again and
    succeeds. (Before: the failed commit left the reader half-committed, 'prepared'; the retry on
    it raised InvalidRequestError, which is no database error, and the run failed: 1 in 6 runs of
    the blip test below.)"""
    url = postgres.new_database()
    upgrade_database(url)
    run_id = add_run(url)
    lease = claim_run(url, "me:1", 60)
    assert lease is not None and lease.run_id == run_id
    overseer = DatabaseOverseer(lease, 0.001, Heartbeat(lease, 60))
    tries: list[int] = []

    def status_then_the_connection_drops(reader) -> str:  # noqa: ANN001 - a Session
        found = reader.scalar(select(Run.status).where(Run.id == run_id))
        tries.append(postgres.terminate_connections(url) if not tries else 0)
        return found

    try:
        assert overseer._read(status_then_the_connection_drops) == "running"
    finally:
        overseer.close()
    assert len(tries) == 2 and tries[0] >= 1  # the first commit met the dropped connection


BLIP_RUNS = [
    {"env": "gridworld", "condition": "hybrid-blocker", "seed": seed, "handover": 60, **SHORT}
    for seed in range(2)
]
"""Two runs a person oversees to the end, active as the blips begin."""


@pytest.fixture
def own_postgres() -> Iterator[PostgresServer]:
    """A PostgreSQL cluster of the test's own, which it may stop and start."""
    server = PostgresServer().start()
    try:
        yield server
    finally:
        server.stop()


def _served(tmp_path: Path, url: str, workers: int) -> LiveServer:
    upgrade_database(url)
    server = LiveServer(tmp_path, token=TOKEN, database_url=url)
    server.start_server()
    if workers:
        server.start_workers(workers)
    return server


def test_a_write_while_the_database_is_away_is_503_and_readyz_says_so(
    own_postgres: PostgresServer, tmp_path: Path
) -> None:
    """The guard looks an overseer's token up before the route runs: with the database away that
    was uvicorn's 500. It is the routes' 503, and `/readyz` (the compose healthcheck) says why."""
    url = own_postgres.new_database()
    server = _served(tmp_path, url, workers=0)
    try:
        person = server.token_of("ada")
        proposal = add_proposal(url, add_run(url), shown=True)
        own_postgres.pause()
        for token in (person, TOKEN):  # looked up by the guard; the admin's by no one
            answer = httpx.post(
                f"{server.url}/api/proposals/{proposal}/decision",
                json={"decision": "approve"},
                headers={"Authorization": f"Bearer {token}"},
                timeout=30,
            )
            assert (answer.status_code, answer.json()) == (503, {"detail": DATABASE_AWAY})
            assert answer.headers["retry-after"] == "1"
        ready = httpx.get(f"{server.url}/readyz", timeout=30)
        assert (ready.status_code, ready.json()) == (503, {"detail": DATABASE_AWAY})
        assert httpx.get(f"{server.url}/healthz", timeout=30).status_code == 200
        own_postgres.resume()
        assert httpx.get(f"{server.url}/readyz", timeout=30).json() == {
            "status": "ok",
            "database": "ok",
        }
        answer = httpx.post(
            f"{server.url}/api/proposals/{proposal}/decision",
            json={"decision": "approve"},
            headers={"Authorization": f"Bearer {person}"},
            timeout=30,
        )
        assert answer.status_code == 200
    finally:
        server.stop()


@pytest.mark.slow
def test_dropped_connections_fail_no_run_and_lose_no_label(
    postgres: PostgresServer, tmp_path: Path
) -> None:
    """Every connection of the app (server, two workers, their listeners) is ended by the server
    three times, 3 s apart, while two runs are overseen: each write is tried again, no run fails,
    and every acknowledged label is stored once. (Before: both runs `failed` with `server closed
    the connection unexpectedly`.)"""
    url = postgres.new_database()
    server = _served(tmp_path, url, workers=2)
    try:
        study = Study(server)
        study.start(BLIP_RUNS)
        wait_for(lambda: sum(map(len, study.acknowledged.values())) >= 5, what="5 labels")
        wait_for(lambda: len(study.holders()) == 2, what="both runs held")
        still_active = study.holders()  # as the blips begin
        ended = []
        for _ in range(3):
            ended.append(postgres.terminate_connections(url))
            time.sleep(3.0)
        study.wait(300)
        report = study.check()
    finally:
        server.stop()
    assert min(ended) >= 4  # at least the server's and each worker's pool and listener
    assert len(still_active) == 2  # the blips came while both runs were being driven
    assert report == {
        **report, "runs": 2, "finished": 2, "finished_exactly_once": 2, "labels_lost": 0,
        "labels_duplicated": 0, "errors": [], "not_finished": {},
    }  # fmt: skip
    assert report["labels_acknowledged"] == report["human_labels_stored"] == 2 * 60


@pytest.mark.slow
def test_database_away_fails_no_run_and_the_next_proposal_follows_its_return(
    own_postgres: PostgresServer, tmp_path: Path
) -> None:
    """PostgreSQL stopped for 8 s while two runs are overseen (benchmarks/db_outage.py: 60 s):
    the workers wait instead of exiting, no run fails, no label is lost, and each person sees
    their next proposal within 5 s of the database's return. (Before: workers crash-looped and
    the next proposal came ~23 s after a 17 s outage.)"""
    url = own_postgres.new_database()
    server = _served(tmp_path, url, workers=2)
    try:
        study = Study(server)
        study.start(BLIP_RUNS)
        wait_for(lambda: sum(map(len, study.acknowledged.values())) >= 5, what="5 labels")
        own_postgres.pause()
        time.sleep(8.0)
        own_postgres.resume()
        back = time.perf_counter()
        study.wait(300)
        report = study.check()
        workers_alive = [worker.poll() is None for worker in server.workers]
    finally:
        server.stop()
    assert workers_alive == [True, True]
    assert report == {
        **report, "runs": 2, "finished": 2, "finished_exactly_once": 2, "labels_lost": 0,
        "labels_duplicated": 0, "errors": [], "not_finished": {},
    }  # fmt: skip
    assert report["labels_acknowledged"] == report["human_labels_stored"] == 2 * 60
    next_after = [min(t for t in seen if t > back) - back for seen in study.visible.values()]
    assert max(next_after) <= 5.0, next_after


# ---- what a proposal stores ----


def test_an_episode_stores_each_executed_action_once(db_url: str) -> None:
    """793 steps (a CliffWalking episode that stored 339 010 ints, one whole history per
    proposal): each proposal stores what is new since the one before, and still reads back its
    whole history."""
    add_run(db_url)
    lease = claim_run(db_url, "me:1", 60)
    hooks = DbHooks(lease, Heartbeat(lease, 60))
    actions = [(7 * i) % 4 for i in range(793)]
    for step in range(793):
        executed = tuple(actions[:step])
        proposal = TrainerProposal(step, 1, step, "pg", 0, np.zeros(1), actions[step], 5, executed)
        hooks.on_decision(proposal, TrainerDecision(block=False, decided_by="blocker", score=0.1))
    hooks.flush()
    with read_session(db_url) as session:
        stored = session.execute(
            select(ProposalRow.executed_from, ProposalRow.executed_tail).order_by(ProposalRow.seq)
        ).all()
        assert sum(1 + len(tail) for _, tail in stored) == 793 + 792  # was 793 * 792 / 2
        by_seq = {p.seq: p for p in session.scalars(select(ProposalRow))}
        assert [by_seq[s].executed for s in (0, 1, 400, 792)] == [
            [], actions[:1], actions[:400], actions[:792],
        ]  # fmt: skip


def test_upgrade_stores_old_histories_once(tmp_path: Path) -> None:
    """Rows from before `hguard_executed_once` held whole histories; the upgrade keeps only what
    is new per proposal (other runs and episodes apart), and downgrading restores them."""
    url = f"sqlite:///{tmp_path / 'old.sqlite'}"
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    config.set_main_option("sqlalchemy.url", url)
    command.upgrade(config, "0004")
    histories = {  # (run, seq) -> (episode, executed)
        (1, 0): (1, []), (1, 1): (1, [2]), (1, 2): (1, [2]), (1, 3): (1, [2, 0]),
        (1, 4): (2, []), (1, 5): (2, [3]), (2, 0): (1, [1]), (2, 1): (1, [1, 1]),
    }  # fmt: skip
    with get_engine(url).begin() as conn:
        for run_id in (1, 2):
            conn.exec_driver_sql(
                "INSERT INTO runs (id, env, condition, seed, config, status, phase, episode, "
                "total_episodes, handover, human_labels, blocker_decisions, blocker_active, "
                f"catastrophes, created_by, created_at, attempts) VALUES ({run_id}, 'gridworld', "
                "'pg', 0, '{}', 'finished', 'done', 2, 2, 10, 0, 0, 0, 0, 'ada', "
                "'2026-12-01 00:00:00', 1)"
            )
        for (run_id, seq), (episode, executed) in histories.items():
            conn.exec_driver_sql(
                "INSERT INTO proposals (run_id, seq, episode, step, phase, state, action, "
                "reset_seed, executed, created_at) VALUES (?, ?, ?, 0, 'pg', '1', 0, 0, ?, "
                "'2026-12-01 00:00:00')",
                (run_id, seq, episode, str(executed)),
            )
    dispose_engine(url)
    upgrade_database(url)
    with read_session(url) as session:
        rows = session.scalars(select(ProposalRow).order_by(ProposalRow.run_id, ProposalRow.seq))
        stored = {(p.run_id, p.seq): (p.executed_from, p.executed_tail, p.executed) for p in rows}
    assert stored == {
        (1, 0): (0, [], []), (1, 1): (0, [2], [2]), (1, 2): (1, [], [2]),
        (1, 3): (1, [0], [2, 0]), (1, 4): (0, [], []), (1, 5): (0, [3], [3]),
        (2, 0): (0, [1], [1]), (2, 1): (1, [1], [1, 1]),
    }  # fmt: skip
    dispose_engine(url)
    command.downgrade(config, "0004")
    with get_engine(url).connect() as conn:
        old = conn.exec_driver_sql("SELECT run_id, seq, executed FROM proposals").all()
    assert {(r, s): json.loads(e) for r, s, e in old} == {k: v[1] for k, v in histories.items()}
