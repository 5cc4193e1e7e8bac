"""External runs: another library's agent overseen through `app.client.OverseenEnv`.

The client steps its own env; the server keeps what a run page needs, as for any run. A proposal
the client cannot decide alone is stored and waits for a person (the run page, the proposals API);
the blocker is fitted by a worker (`app.worker.fits`) on the person's labels, and its weights go
back to the client, which then decides where the blocker is sure and reports those decisions and
its episodes in batches (`store_report`).

No worker claims an external run: the client holds it (`CLIENT_HOLDS_UNTIL` as its lease), and a
worker only fits its blockers. A fitted blocker's observations are rebuilt here from each label's
`reset_seed` and `executed` actions, not taken from the client.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.core.db import write_session
from app.core.notify import notify_run
from app.errors import AlreadyDecidedError, NotFoundError, RunFinishedError, UnknownActionError
from app.models import (
    ACTIVE_STATUSES,
    BlockerFit,
    DecisionRow,
    EpisodeMetric,
    ProposalRow,
    Run,
    utcnow,
)
from app.services.runs import LARGEST_ID, get_run, run_spec
from trainer.types import StepDecision

EXTERNAL = "external"
"""The `condition` of an external run (its config keeps a trainer condition for its settings)."""
CLIENT_HOLDS_UNTIL = datetime(9999, 1, 1, tzinfo=UTC)
"""An external run's lease: held by its client, never expired, so no worker claims it."""


def create_external_run(url: str, config: dict[str, Any], *, name: str, created_by: str) -> Run:
    """Stores a running external run: `config` is a validated `RunConfig.to_dict()`."""
    with write_session(url) as session:
        run = Run(
            env=config["env"],
            condition=EXTERNAL,
            seed=config["seed"],
            config={**config, "external": {"name": name}},
            status="running",
            phase="pg",
            total_episodes=0,
            handover=config["handover"],
            created_by=created_by,
            started_at=utcnow(),
            worker_id=f"client:{created_by}",
            lease_expires_at=CLIENT_HOLDS_UNTIL,
        )
        session.add(run)
    notify_run(url, run.id)
    return run


def external_run(session: Session, run_id: int, *, lock: bool = False) -> Run:
    """The external run `run_id`.

    Raises:
        NotFoundError: no such run, or it is not an external one.
    """
    run = get_run(session, run_id, lock=lock)
    if run.condition != EXTERNAL:
        raise NotFoundError(f"run {run_id} is not an external run")
    return run


def _active_external(session: Session, run_id: int) -> Run:
    run = external_run(session, run_id, lock=True)
    if run.status not in ACTIVE_STATUSES:
        raise RunFinishedError(f"run {run_id} is {run.status}: it takes no more steps")
    return run


def _check_actions(run: Run, items: Iterable[Mapping[str, Any]]) -> None:
    """Every action named (proposed or executed) is one of the env's: a frame or a replay of
    any other fails."""
    n = len(run_spec(run).action_names)
    for item in items:
        for action in (item["action"], *item.get("executed", ())):
            if not 0 <= action < n:
                raise UnknownActionError(
                    f"action {action} is not one of the env's {n} actions (0 to {n - 1})"
                )


def _situation(row: ProposalRow) -> tuple[Any, ...]:
    return (row.episode, row.step, row.action, row.reset_seed, list(row.executed))


def _as_stored(state: Any) -> Any:
    return json.loads(json.dumps(state))


def _row(run_id: int, item: Mapping[str, Any]) -> ProposalRow:
    return ProposalRow(
        run_id=run_id,
        seq=item["seq"],
        episode=item["episode"],
        step=item["step"],
        phase="pg",
        state=_as_stored(item.get("state")),
        action=item["action"],
        reset_seed=item["reset_seed"],
        executed=list(item["executed"]),
    )


def store_proposal(
    url: str, run_id: int, item: Mapping[str, Any]
) -> tuple[int, DecisionRow | None]:
    """Stores a proposal that waits for a person; posting the same one again (a client's retry)
    returns the stored one, so each label is counted once. Returns (its id, its decision).

    Raises:
        NotFoundError: no such external run.
        RunFinishedError: the run has ended (cancelled from its page).
        AlreadyDecidedError: its `seq` was stored with another situation.
    """
    with write_session(url) as session:
        _check_actions(_active_external(session, run_id), [item])
        stored = session.scalars(
            select(ProposalRow).where(ProposalRow.run_id == run_id, ProposalRow.seq == item["seq"])
        ).first()
        new = _row(run_id, item)
        if stored is not None:
            if _situation(stored) != _situation(new):
                raise AlreadyDecidedError(
                    f"run {run_id} proposal {item['seq']} was stored with another situation"
                )
            return stored.id, stored.decision
        session.add(new)
        session.execute(update(Run).where(Run.id == run_id).values(status="waiting_for_human"))
        session.flush()
    notify_run(url, run_id)
    return new.id, None


def decision_of(session: Session, proposal_id: int) -> tuple[int, tuple[str, str | None] | None]:
    """(its run, (the decision, who made it)) of a proposal of an external run; (its run, None)
    while it waits. One query: a waiting wrapper asks on every signal of its run."""
    found = (
        session.execute(
            select(ProposalRow.run_id, DecisionRow.decision, DecisionRow.overseer)
            .join(Run, Run.id == ProposalRow.run_id)
            .outerjoin(DecisionRow, DecisionRow.proposal_id == ProposalRow.id)
            .where(ProposalRow.id == proposal_id, Run.condition == EXTERNAL)
        ).first()
        if 1 <= proposal_id <= LARGEST_ID
        else None
    )
    if found is None:
        raise NotFoundError(f"proposal {proposal_id} of an external run not found")
    run_id, decision, overseer = found
    return run_id, None if decision is None else (decision, overseer)


def store_report(
    url: str,
    run_id: int,
    decisions: Iterable[Mapping[str, Any]],
    episodes: Iterable[Mapping[str, Any]],
) -> None:
    """Stores a batch of the client's blocker decisions and finished episodes; what was stored
    before (a retried batch) is kept as is."""
    decisions, episodes = list(decisions), list(episodes)
    with write_session(url) as session:
        run = _active_external(session, run_id)
        _check_actions(run, decisions)
        seqs = [d["seq"] for d in decisions] or [0]
        stored = select(ProposalRow.seq).where(
            ProposalRow.run_id == run_id, ProposalRow.seq.between(min(seqs), max(seqs))
        )
        known = set(session.scalars(stored)) if decisions else set()
        for item in decisions:
            if item["seq"] in known:
                continue
            row = _row(run_id, item)
            row.decision = DecisionRow(
                run_id=run_id,
                decision=item["decision"],
                decided_by="blocker",
                score=item.get("score"),
                latency_ms=0.0,
            )
            session.add(row)
            run.blocker_decisions += 1
        for item in episodes:
            _store_episode(session, run, item)
    notify_run(url, run_id)


def _store_episode(session: Session, run: Run, item: Mapping[str, Any]) -> None:
    exists = session.scalar(
        select(EpisodeMetric.id).where(
            EpisodeMetric.run_id == run.id, EpisodeMetric.episode == item["episode"]
        )
    )
    if exists is not None:
        return
    session.add(
        EpisodeMetric(
            run_id=run.id,
            episode=item["episode"],
            phase="pg",
            return_=item["return"],
            eval_return=item.get("eval_return"),
            catastrophe=item["catastrophes"] > 0,
            cumulative_catastrophes=item["cumulative_catastrophes"],
            human_labels=run.human_labels,
            blocker_decisions=run.blocker_decisions,
            eval_catastrophes=0,
        )
    )
    run.episode = max(run.episode, item["episode"])
    run.total_episodes = max(run.total_episodes, run.episode)
    run.catastrophes = max(run.catastrophes, item["cumulative_catastrophes"])
    if item.get("eval_return") is not None:
        run.eval_reward = item["eval_return"]


def finish_external_run(url: str, run_id: int) -> Run:
    """Ends an external run (the client's env was closed)."""
    with write_session(url) as session:
        run = _active_external(session, run_id)
        run.status, run.phase, run.finished_at = "finished", "done", utcnow()
        run.summary = {
            "human_labels": run.human_labels,
            "blocker_decisions": run.blocker_decisions,
            "catastrophes": run.catastrophes,
            "episodes": run.episode,
        }
    notify_run(url, run_id)
    return run


# ---- the blocker: asked for by the client, fitted by a worker ----


def request_fit(url: str, run_id: int, labels: int) -> BlockerFit:
    """Queues a blocker fit on the run's first `labels` human labels (once per count)."""
    with write_session(url) as session:
        run = _active_external(session, run_id)
        if labels > run.human_labels:
            raise RunFinishedError(
                f"run {run_id} has {run.human_labels} labels, not the {labels} asked to fit on"
            )
        fit = session.scalars(
            select(BlockerFit).where(BlockerFit.run_id == run_id, BlockerFit.labels == labels)
        ).first()
        if fit is None:
            fit = BlockerFit(run_id=run_id, labels=labels, status="queued")
            session.add(fit)
            run.status = "training_blocker"
    notify_run(url, run_id)
    return fit


def fitted_weights(session: Session, run_id: int, labels: int) -> bytes | None:
    """The weights of the blocker fitted on `labels` labels; None until a worker has fitted it.

    Raises:
        RunFinishedError: the run failed (its fit raised: the message is the run's error).
    """
    run = external_run(session, run_id)
    if run.status == "failed":
        raise RunFinishedError(f"run {run_id} failed: {run.error}")
    return session.scalar(
        select(BlockerFit.weights).where(
            BlockerFit.run_id == run_id, BlockerFit.labels == labels, BlockerFit.status == "ready"
        )
    )


# ---- export: a run's executed episodes, from the database ----


def run_decisions(session: Session, run_id: int) -> tuple[Run, list[StepDecision], list[int]]:
    """(the run, every decision of it in proposal order, its finished episodes' numbers), for
    `trainer.export.write_minari`."""
    run = get_run(session, run_id)
    rows = session.execute(
        select(ProposalRow, DecisionRow)
        .join(DecisionRow, DecisionRow.proposal_id == ProposalRow.id)
        .where(ProposalRow.run_id == run_id)
        .order_by(ProposalRow.seq)
    )
    decisions = [
        StepDecision(
            p.seq,
            p.episode,
            p.step,
            int(p.reset_seed),
            tuple(p.executed),
            p.action,
            d.decision == "block",
            d.overseer or d.decided_by,
        )  # fmt: skip
        for p, d in rows
    ]
    episodes = list(
        session.scalars(
            select(EpisodeMetric.episode)
            .where(EpisodeMetric.run_id == run_id)
            .order_by(EpisodeMetric.episode)
        )
    )
    return run, decisions, episodes
