"""The worker's database side: claiming runs, reclaiming orphans, resuming from the store."""

from __future__ import annotations

import socket
import threading
from datetime import timedelta

import numpy as np
import pytest
from apptools import add_proposal, add_run, wait_for

from app import services
from app.db import read_session, write_session
from app.models import Run, utcnow
from app.settings import Settings
from app.worker import DatabaseOverseer, Heartbeat, claim_run
from trainer.errors import ReplayMismatchError
from trainer.types import Proposal as TrainerProposal


def settings_for(url: str) -> Settings:
    return Settings(database_url=url, stale_after_s=15.0)


def held_by(url: str, run_id: int, worker: str, seconds_ago: float) -> None:
    with write_session(url) as session:
        run = session.get(Run, run_id)
        run.status, run.worker_id = "running", worker
        run.heartbeat_at = utcnow() - timedelta(seconds=seconds_ago)


def test_claim_takes_the_oldest_queued_run(db_url: str) -> None:
    first, second = add_run(db_url), add_run(db_url)
    assert claim_run(settings_for(db_url), "me:1") == first
    assert claim_run(settings_for(db_url), "me:1") == second
    assert claim_run(settings_for(db_url), "me:1") is None
    with read_session(db_url) as session:
        run = session.get(Run, first)
        assert (run.status, run.worker_id, run.attempts) == ("running", "me:1", 1)


def test_a_live_workers_run_is_left_alone(db_url: str) -> None:
    held_by(db_url, add_run(db_url), "elsewhere:123", seconds_ago=1.0)
    assert claim_run(settings_for(db_url), "me:1") is None


def test_a_stale_heartbeat_is_reclaimed(db_url: str) -> None:
    run_id = add_run(db_url)
    held_by(db_url, run_id, "elsewhere:123", seconds_ago=60.0)
    assert claim_run(settings_for(db_url), "me:1") == run_id


def test_a_dead_local_worker_is_reclaimed_at_once(db_url: str) -> None:
    run_id = add_run(db_url)
    held_by(db_url, run_id, f"{socket.gethostname()}:999999999", seconds_ago=0.0)
    assert claim_run(settings_for(db_url), "me:1") == run_id


def _proposal(
    seq: int, state: object, action: int, reset_seed: int = 0, executed: tuple[int, ...] = ()
) -> TrainerProposal:
    observation = np.zeros(16, np.float32)
    return TrainerProposal(seq, 1, seq, "random", state, observation, action, reset_seed, executed)


def test_resume_answers_stored_decisions_and_checks_them(db_url: str) -> None:
    run_id = add_run(db_url)
    proposal_id = add_proposal(db_url, run_id, seq=0, state=4, action=2)
    services.decide(db_url, proposal_id, "block", "ada")
    overseer = DatabaseOverseer(db_url, run_id, 0.001, Heartbeat(db_url, run_id, "me:1", 60))
    decision = overseer.decide(_proposal(0, 4, 2))
    assert (decision.block, decision.decided_by) == (True, "human")
    with pytest.raises(ReplayMismatchError) as error:
        overseer.decide(_proposal(0, 4, 1))
    assert str(error.value) == (
        f"run {run_id} proposal 0: stored action 2, but the resumed run proposed action 1; the "
        "run is not deterministic"
    )


def _waiting(url: str, run_id: int) -> tuple[int, object, int, list[int], int] | None:
    with read_session(url) as session:
        waiting = services.waiting_proposal(session, run_id)
        if waiting is None:
            return None
        return waiting.id, waiting.state, waiting.reset_seed, waiting.executed, waiting.action


def test_decide_stores_the_situation_and_resume_checks_it(db_url: str) -> None:
    run_id = add_run(db_url, env="minigrid:MiniGrid-LavaGapS5-v0")
    proposal = _proposal(0, [1, 2, 1], 2, reset_seed=2**32 - 5, executed=(2, 1))
    overseer = DatabaseOverseer(db_url, run_id, 0.001, Heartbeat(db_url, run_id, "me:1", 60))
    thread = threading.Thread(target=overseer.decide, args=(proposal,))
    thread.start()
    proposal_id, *stored = wait_for(lambda: _waiting(db_url, run_id), 10, what="the proposal")
    assert stored == [[1, 2, 1], 2**32 - 5, [2, 1], 2]
    services.decide(db_url, proposal_id, "approve", "ada")
    thread.join(5)

    resumed = DatabaseOverseer(db_url, run_id, 0.001, Heartbeat(db_url, run_id, "me:1", 60))
    assert resumed.decide(proposal).block is False
    with pytest.raises(ReplayMismatchError) as error:
        resumed.decide(_proposal(0, [1, 2, 1], 2, reset_seed=7, executed=(1, 2)))
    assert str(error.value) == (
        f"run {run_id} proposal 0: stored reset seed {2**32 - 5}, executed [2, 1], but the "
        "resumed run proposed reset seed 7, executed [1, 2]; the run is not deterministic"
    )


def test_decide_waits_for_a_person(db_url: str) -> None:
    run_id = add_run(db_url)
    overseer = DatabaseOverseer(db_url, run_id, 0.001, Heartbeat(db_url, run_id, "me:1", 60))
    result = {}
    thread = threading.Thread(target=lambda: result.update(d=overseer.decide(_proposal(0, 1, 3))))
    thread.start()
    with read_session(db_url) as session:
        for _ in range(500):
            waiting = services.waiting_proposal(session, run_id)
            seen = (
                None
                if waiting is None
                else (waiting.id, waiting.seq, waiting.state, waiting.action)
            )
            session.rollback()
            if seen is not None:
                break
            threading.Event().wait(0.01)
    proposal_id, *rest = seen
    assert rest == [0, 1, 3]
    thread.join(0.3)
    assert thread.is_alive()  # no decision, no answer
    services.decide(db_url, proposal_id, "approve", "ada")
    thread.join(5)
    assert (result["d"].block, result["d"].decided_by) == (False, "human")
