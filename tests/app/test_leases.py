"""Leases: a run is held by at most one worker, and only its holder's writes land."""

from __future__ import annotations

import threading

import pytest
from sqlalchemy import update

from app.core.db import db_time, read_session, write_session
from app.core.lease import Heartbeat, RunLostError, ShuttingDown, claim_run
from app.models import EpisodeMetric, LeaseRow, ProposalRow, Run
from app.settings import Settings
from app.worker.loop import DbHooks, process_run
from tests.support.factories import SHORT, add_run, wait_for
from trainer.schedule import EpisodeRecord
from trainer.settings import RunConfig


def expire(url: str, run_id: int) -> None:
    """The holder's lease ran out (as if it had been killed a while ago)."""
    with write_session(url) as session:
        session.execute(update(Run).where(Run.id == run_id).values(lease_expires_at=db_time(-1)))
        session.execute(
            update(LeaseRow)
            .where(LeaseRow.run_id == run_id, LeaseRow.ended_at.is_(None))
            .values(expires_at=db_time(-1))
        )


def test_claim_takes_the_oldest_queued_run(db_url: str) -> None:
    first, second = add_run(db_url), add_run(db_url)
    assert claim_run(db_url, "me", 15).run_id == first
    assert claim_run(db_url, "me", 15).run_id == second
    assert claim_run(db_url, "me", 15) is None
    with read_session(db_url) as session:
        run = session.get(Run, first)
        assert (run.status, run.worker_id, run.attempts) == ("running", "me", 1)
        assert run.lease_expires_at > run.heartbeat_at


def test_a_held_run_is_left_alone_until_its_lease_runs_out(db_url: str) -> None:
    run_id = add_run(db_url)
    claim_run(db_url, "elsewhere", 15)
    assert claim_run(db_url, "me", 15) is None
    expire(db_url, run_id)
    taken = claim_run(db_url, "me", 15)
    assert taken is not None and taken.run_id == run_id
    with read_session(db_url) as session:
        assert session.get(Run, run_id).attempts == 2


def test_an_orphan_is_resumed_before_a_queued_run(db_url: str) -> None:
    orphan = add_run(db_url)
    claim_run(db_url, "dead", 15)
    add_run(db_url)
    expire(db_url, orphan)
    assert claim_run(db_url, "me", 15).run_id == orphan


def test_racing_workers_never_claim_the_same_run(db_url: str) -> None:
    """Twelve workers claim at once, three times over: each of the six runs goes to exactly one.
    (On PostgreSQL a plain SELECT then UPDATE lets two workers take one run.)"""
    runs = {add_run(db_url) for _ in range(6)}
    claims: list[int] = []
    start = threading.Barrier(12)

    def claim(me: str) -> None:
        start.wait()
        for _ in range(3):
            lease = claim_run(db_url, me, 15)
            if lease is not None:
                claims.append(lease.run_id)

    threads = [threading.Thread(target=claim, args=(f"w{i}",)) for i in range(12)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(claims) == sorted(runs)


def _record(episode: int) -> EpisodeRecord:
    return EpisodeRecord(
        episode=episode, phase="random", return_=0.0, eval_return=None, catastrophe=False,
        cumulative_catastrophes=0, human_labels=0, blocker_decisions=0, eval_catastrophes=0,
    )  # fmt: skip


def test_a_worker_that_lost_its_lease_writes_nothing(db_url: str) -> None:
    run_id = add_run(db_url)
    old = claim_run(db_url, "old", 15)
    old_hooks = DbHooks(old, Heartbeat(old, 60))
    old_hooks.on_episode(_record(1))
    expire(db_url, run_id)
    new = claim_run(db_url, "new", 15)
    with pytest.raises(RunLostError, match="no longer held by old"):
        old_hooks.on_episode(_record(2))
    DbHooks(new, Heartbeat(new, 60)).on_episode(_record(2))
    with read_session(db_url) as session:
        assert session.query(EpisodeMetric).count() == 2
        assert session.get(Run, run_id).worker_id == "new"


def test_the_lease_history_shows_each_hold(db_url: str) -> None:
    run_id = add_run(db_url)
    first = claim_run(db_url, "first", 15)
    first.renew()
    expire(db_url, run_id)
    second = claim_run(db_url, "second", 15)
    with second.write() as session:
        second.end(session, "finished", status="finished")
    with read_session(db_url) as session:
        leases = session.query(LeaseRow).order_by(LeaseRow.id).all()
    assert [(lease.worker_id, lease.outcome) for lease in leases] == [
        ("first", "expired"), ("second", "finished"),
    ]  # fmt: skip
    assert leases[0].ended_at <= leases[1].acquired_at
    assert leases[1].acquired_at <= leases[1].ended_at


def test_a_heartbeat_notices_it_lost_the_run(db_url: str) -> None:
    run_id = add_run(db_url)
    lease = claim_run(db_url, "me", 15)
    heartbeat = Heartbeat(lease, 0.01)
    expire(db_url, run_id)
    claim_run(db_url, "other", 15)
    heartbeat.start()
    assert heartbeat.lost.wait(5)
    with pytest.raises(RunLostError):
        heartbeat.check()


def test_a_heartbeat_check_is_where_a_stopping_worker_stops(db_url: str) -> None:
    add_run(db_url)
    shutdown = threading.Event()
    heartbeat = Heartbeat(claim_run(db_url, "me", 15), 60, shutdown)
    heartbeat.check()
    shutdown.set()
    with pytest.raises(ShuttingDown):
        heartbeat.check()


def test_a_stopping_worker_hands_its_run_back_at_the_next_safe_point(db_url: str) -> None:
    """Asked to stop while it waits for a person (SIGTERM sets `stop`), the worker returns the
    run to the queue itself: not failed, not left held until its lease runs out."""
    config = RunConfig(env="gridworld", condition="hybrid-blocker", handover=50, **SHORT)
    run_id = add_run(db_url, config=config.to_dict())
    lease = claim_run(db_url, "me", 15)
    stop = threading.Event()

    def stop_once_a_person_is_asked() -> None:
        def asked() -> bool:
            with read_session(db_url) as session:
                return session.query(ProposalRow).filter_by(run_id=run_id).count() > 0

        wait_for(asked, timeout=60, what="the first proposal")
        stop.set()

    threading.Thread(target=stop_once_a_person_is_asked, daemon=True).start()
    settings = Settings(database_url=db_url, token="t" * 24)
    assert process_run(settings, lease, stop) == "released"
    with read_session(db_url) as session:
        run = session.get(Run, run_id)
        assert (run.status, run.error, run.lease_expires_at) == ("queued", None, None)
        holds = session.query(LeaseRow).filter_by(run_id=run_id).all()
        assert [hold.outcome for hold in holds] == ["released"]
    assert claim_run(db_url, "next", 15).run_id == run_id  # at once, no lease to wait out
