"""The worker's database side: asking a person through the store, resuming from it."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from app.core.db import read_session
from app.core.lease import Heartbeat, Lease, claim_run
from app.models import ORACLE
from app.services import decisions, undo
from app.services.runs import episode_metrics
from app.settings import Settings
from app.worker.loop import DatabaseOverseer, process_run
from tests.support.factories import add_proposal, add_run, show, wait_for
from tests.trainer.test_export import KEYS
from trainer.errors import ReplayMismatchError
from trainer.settings import RunConfig
from trainer.types import Proposal as TrainerProposal


def held(url: str, run_id: int) -> tuple[Lease, Heartbeat]:
    """This test's worker holds the run (its heartbeat is not started: nothing renews it)."""
    lease = claim_run(url, "me:1", 60)
    assert lease is not None and lease.run_id == run_id
    return lease, Heartbeat(lease, 60)


def _proposal(
    seq: int, state: object, action: int, reset_seed: int = 0, executed: tuple[int, ...] = ()
) -> TrainerProposal:
    observation = np.zeros(16, np.float32)
    return TrainerProposal(seq, 1, seq, "random", state, observation, action, reset_seed, executed)


def test_resume_answers_stored_decisions_and_checks_them(db_url: str) -> None:
    run_id = add_run(db_url)
    proposal_id = add_proposal(db_url, run_id, seq=0, state=4, action=2, shown=True)
    decisions.decide(db_url, proposal_id, decision="block", overseer="ada")
    lease, heartbeat = held(db_url, run_id)
    overseer = DatabaseOverseer(lease, 0.001, heartbeat)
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
        waiting = decisions.waiting_proposal(session, run_id)
        if waiting is None:
            return None
        return waiting.id, waiting.state, waiting.reset_seed, waiting.executed, waiting.action


def test_decide_stores_the_situation_and_resume_checks_it(db_url: str) -> None:
    run_id = add_run(db_url, env="minigrid:MiniGrid-LavaGapS5-v0")
    proposal = _proposal(0, [1, 2, 1], 2, reset_seed=2**32 - 5, executed=(2, 1))
    lease, heartbeat = held(db_url, run_id)
    overseer = DatabaseOverseer(lease, 0.001, heartbeat)
    thread = threading.Thread(target=overseer.decide, args=(proposal,))
    thread.start()
    proposal_id, *stored = wait_for(lambda: _waiting(db_url, run_id), 10, what="the proposal")
    assert stored == [[1, 2, 1], 2**32 - 5, [2, 1], 2]
    show(db_url, proposal_id)
    decisions.decide(db_url, proposal_id, decision="approve", overseer="ada")
    thread.join(5)

    resumed = DatabaseOverseer(lease, 0.001, heartbeat)
    assert resumed.decide(proposal).block is False
    with pytest.raises(ReplayMismatchError) as error:
        resumed.decide(_proposal(0, [1, 2, 1], 2, reset_seed=7, executed=(1, 2)))
    assert str(error.value) == (
        f"run {run_id} proposal 0: stored reset seed {2**32 - 5}, executed [2, 1], but the "
        "resumed run proposed reset seed 7, executed [1, 2]; the run is not deterministic"
    )


def test_decide_waits_for_a_person(db_url: str) -> None:
    run_id = add_run(db_url)
    lease, heartbeat = held(db_url, run_id)
    overseer = DatabaseOverseer(lease, 0.001, heartbeat)
    result = {}
    thread = threading.Thread(target=lambda: result.update(d=overseer.decide(_proposal(0, 1, 3))))
    thread.start()
    with read_session(db_url) as session:
        for _ in range(500):
            waiting = decisions.waiting_proposal(session, run_id)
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
    show(db_url, proposal_id)
    decisions.decide(db_url, proposal_id, decision="approve", overseer="ada")
    thread.join(5)
    assert (result["d"].block, result["d"].decided_by) == (False, "human")


def _observed(seq: int, value: float, action: int) -> TrainerProposal:
    observation = np.full(16, value, np.float32)
    return TrainerProposal(seq, 1, seq, "random", seq, observation, action)


def test_a_corrected_label_reaches_the_agent_with_the_next_decision(db_url: str) -> None:
    """Taken back after the worker took it: the next decision the worker takes carries the
    correction, with the observation and action it corrects; a resumed run carries it again at
    the same proposal."""
    run_id = add_run(db_url, handover=10)
    lease, heartbeat = held(db_url, run_id)
    overseer = DatabaseOverseer(lease, 0.001, heartbeat)
    answers: list = []

    def ask(proposal: TrainerProposal) -> None:
        thread = threading.Thread(target=lambda: answers.append(overseer.decide(proposal)))
        thread.start()
        proposal_id = wait_for(lambda: _waiting(db_url, run_id), 10, what="the proposal")[0]
        show(db_url, proposal_id)
        decisions.decide(db_url, proposal_id, decision="approve", overseer="ada")
        thread.join(5)

    ask(_observed(0, 0.5, 2))
    assert answers[0].corrections == ()
    taken = undo.take_back(db_url, run_id, overseer="ada")
    assert (taken.outcome, taken.label) == ("corrected", "block")
    ask(_observed(1, 0.25, 1))
    [correction] = answers[1].corrections
    assert (correction.observation.tolist(), correction.action, correction.block) == (
        [0.5] * 16, 2, True,
    )  # fmt: skip
    assert answers[1].block is False

    resumed = DatabaseOverseer(lease, 0.001, heartbeat)
    assert resumed.decide(_observed(0, 0.5, 2)).corrections == ()
    assert [c.action for c in resumed.decide(_observed(1, 0.25, 1)).corrections] == [2]


def test_a_decision_taken_back_before_the_worker_took_it_is_waited_for_again(
    db_url: str,
) -> None:
    """The person's decision and its removal both land before the worker looks: it waits on."""
    run_id = add_run(db_url)
    lease, heartbeat = held(db_url, run_id)
    overseer = DatabaseOverseer(lease, 0.001, heartbeat)
    proposal_id = add_proposal(db_url, run_id, seq=0, state=1, action=3, shown=True)
    decisions.decide(db_url, proposal_id, decision="block", overseer="ada")
    assert undo.take_back(db_url, run_id, overseer="ada").outcome == "asked_again"
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(d=overseer.decide(_proposal(0, 1, 3))))
    thread.start()
    thread.join(0.3)
    assert thread.is_alive()  # the decision was taken back: nothing to answer with
    decisions.decide(db_url, proposal_id, decision="approve", overseer="ada")
    thread.join(5)
    assert (result["d"].block, result["d"].decided_by) == (False, "human")


TINY_RUN = RunConfig(
    env="gridworld", condition="hybrid-blocker", random_episodes=2, mpc_episodes=2, pg_episodes=2,
    handover=10, eval_every=2, model_epochs=5, model_steps=20, refit_epochs=2, bc_epochs=5,
    blocker_epochs=5,
)  # fmt: skip
"""Every phase, the handover and the blocker in a second or two."""


def oracle_run(url: str, config: RunConfig = TINY_RUN) -> int:
    """A queued run of `config` that the oracle oversees, as a sweep enqueues it."""
    return add_run(
        url, config=config.to_dict(), total_episodes=config.total_episodes(),
        handover=config.handover, person=ORACLE,
    )  # fmt: skip


def test_the_worker_logs_each_run_to_tensorboard(db_url: str, tmp_path: Path) -> None:
    """With `tensorboard_dir`, a run's episodes are in `run-<id>` under the eight keys, with the
    numbers the worker stored."""
    accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    run_id = oracle_run(db_url)
    lease = claim_run(db_url, "me:1", 60)
    settings = Settings(database_url=db_url, tensorboard_dir=str(tmp_path / "tb"))
    assert process_run(settings, lease) == "finished"

    events = accumulator.EventAccumulator(str(tmp_path / "tb" / f"run-{run_id}"))
    events.Reload()
    assert set(events.Tags()["scalars"]) == KEYS
    with read_session(db_url) as session:
        stored = episode_metrics(session, run_id)
    assert [(e.step, e.value) for e in events.Scalars("charts/episodic_return")] == [
        (m.episode, pytest.approx(m.return_)) for m in stored
    ]
    labels = [e.value for e in events.Scalars("oversight/labels")]
    assert labels == [m.human_labels for m in stored]
    assert labels[-1] == TINY_RUN.handover
    left = [e.value for e in events.Scalars("oversight/budget_left")]
    assert left == [max(TINY_RUN.handover - m.human_labels, 0) for m in stored]
    evaluated = [m.episode for m in stored if m.eval_return is not None]
    assert [e.step for e in events.Scalars("eval/return")] == evaluated


def test_without_the_setting_the_worker_logs_nothing(
    db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # where a SummaryWriter with no folder would write (`runs/`)
    oracle_run(db_url)
    lease = claim_run(db_url, "me:1", 60)
    assert process_run(Settings(database_url=db_url), lease) == "finished"
    assert list(tmp_path.rglob("events.out.tfevents*")) == []
