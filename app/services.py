"""What the routes do to the database, shared by the JSON API and the pages."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from sqlalchemy import case, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db import elapsed_ms, write_session
from app.errors import AlreadyDecidedError, NotFoundError, RunFinishedError
from app.models import ACTIVE_STATUSES, Decision, EpisodeMetric, Proposal, Run, utcnow
from app.notify import notify_run
from app.run_checks import check_new_run  # issue 16 hook
from app.schemas import ProposalOut, RunCreate
from app.settings import Settings  # issue 16 hook
from trainer.envs import EnvSpec, resolve_env
from trainer.schedule import RunConfig


def build_config(body: RunCreate, settings: Settings) -> RunConfig:  # issue 16 hook
    """The trainer config of a new run.

    Raises:
        EnvRefusedError: the env cannot be run (the message says why and what is accepted).
        UnknownChoiceError, OverseerError: another setting is out of range.
    """
    given = body.model_dump(exclude_none=True)
    known = {f.name for f in fields(RunConfig)}
    config = RunConfig(**{k: v for k, v in given.items() if k in known})
    check_new_run(config, settings)  # issue 16 hook: was config.validate()
    return config


# issue 16 hook: `settings` (the allowed env modules, the probe's limits) is new
def create_run(url: str, body: RunCreate, created_by: str, settings: Settings) -> Run:
    config = build_config(body, settings)  # issue 16 hook
    with write_session(url) as session:
        run = Run(
            env=config.env,
            condition=config.condition,
            seed=config.seed,
            config=config.to_dict(),
            total_episodes=config.total_episodes(),
            handover=config.handover,
            created_by=created_by,
        )
        session.add(run)
    return run


def stored_spec(env: str, config: Mapping[str, Any]) -> EnvSpec:
    """The env spec of a stored run, from its `env` and its `config` (`RunConfig.to_dict()`)."""
    return resolve_env(
        env, config.get("env_kwargs"), config.get("catastrophe"), config.get("max_steps") or None
    )


def run_spec(run: Run) -> EnvSpec:
    return stored_spec(run.env, run.config)


LARGEST_ID = 2**63 - 1
"""Ids are 64-bit signed integers (SQLite's INTEGER, PostgreSQL's BIGINT): a larger one names no
row, and SQLite's driver would raise OverflowError (a 500) on it."""


def get_run(session: Session, run_id: int, lock: bool = False) -> Run:
    """The run, its row locked for this transaction when `lock` (PostgreSQL)."""
    run = session.get(Run, run_id, with_for_update=lock) if 1 <= run_id <= LARGEST_ID else None
    if run is None:
        raise NotFoundError(f"run {run_id} not found")
    return run


def get_proposal(session: Session, proposal_id: int, lock: bool = False) -> Proposal:
    """The proposal, its row locked for this transaction when `lock` (PostgreSQL)."""
    proposal = (
        session.get(Proposal, proposal_id, with_for_update=lock)
        if 1 <= proposal_id <= LARGEST_ID
        else None
    )
    if proposal is None:
        raise NotFoundError(f"proposal {proposal_id} not found")
    return proposal


def list_runs(session: Session) -> list[Run]:
    return list(session.scalars(select(Run).order_by(Run.id.desc())))


def waiting_proposal(session: Session, run_id: int) -> Proposal | None:
    """The run's proposal that has no decision yet.

    The worker waits on one proposal at a time, so only the newest can be undecided.
    """
    proposal = latest_proposal(session, run_id)
    if proposal is None or proposal.decision is not None:
        return None
    return proposal


def latest_proposal(session: Session, run_id: int) -> Proposal | None:
    return session.scalars(
        select(Proposal).where(Proposal.run_id == run_id).order_by(Proposal.seq.desc()).limit(1)
    ).first()


def verdict_key(decision: Decision | None) -> str:
    """What a frame shows beside the proposal: `pending`, `approve` or `block`."""
    return "pending" if decision is None else decision.decision


def frame_url(proposal: Proposal, decision: Decision | None) -> str:
    # The verdict in the query string makes each (proposal, verdict) its own immutable image.
    return f"/api/proposals/{proposal.id}/frame.png?v={verdict_key(decision)}"


def proposal_out(proposal: Proposal, spec: EnvSpec) -> ProposalOut:
    return ProposalOut(
        id=proposal.id,
        run_id=proposal.run_id,
        seq=proposal.seq,
        state=proposal.state,
        reset_seed=proposal.reset_seed,
        executed=proposal.executed,
        action=proposal.action,
        action_name=spec.action_names[proposal.action],
        episode=proposal.episode,
        step=proposal.step,
        phase=proposal.phase,
        frame_url=frame_url(proposal, None),
    )


def mark_shown(url: str, proposal: Proposal) -> None:
    """Records when a waiting proposal was first shown to a person (the start of their time)."""
    if proposal.shown_at is not None:
        return
    with write_session(url) as session:
        session.execute(
            update(Proposal)
            .where(Proposal.id == proposal.id, Proposal.shown_at.is_(None))
            .values(shown_at=utcnow())
        )


def lead_ms(proposal: Proposal, decision: Decision) -> float:
    """A person's time on a decision: from being shown the proposal (else its being stored) to
    deciding, in milliseconds."""
    shown = proposal.shown_at or proposal.created_at
    return max((decision.decided_at - shown).total_seconds() * 1000.0, 0.0)


def human_seconds(session: Session, run_id: int) -> float:
    """The person's time spent on a run: the sum of `lead_ms` over their decisions, in seconds
    (summed by the database: a live page asks after every decision)."""
    total = session.scalar(
        select(
            func.sum(
                elapsed_ms(
                    Decision.decided_at, func.coalesce(Proposal.shown_at, Proposal.created_at)
                )
            )
        )
        .select_from(Decision)
        .join(Proposal, Decision.proposal_id == Proposal.id)
        .where(Decision.run_id == run_id, Decision.decided_by == "human")
    )
    return (total or 0.0) / 1000.0


def decide(url: str, proposal_id: int, decision: str, overseer: str) -> Decision:
    """Stores a person's decision; committed before this returns.

    Raises:
        NotFoundError: no such proposal.
        AlreadyDecidedError: someone (or the blocker) decided it first; the message says who.
        RunFinishedError: the run ended (it was cancelled while the proposal waited).
    """
    try:
        with write_session(url) as session:
            # The proposal's row lock (PostgreSQL; on SQLite BEGIN IMMEDIATE holds the write
            # lock) makes a concurrent decider wait, then see this decision.
            proposal = get_proposal(session, proposal_id, lock=True)
            existing = session.scalars(
                select(Decision).where(Decision.proposal_id == proposal_id)
            ).first()
            if existing is not None:
                raise AlreadyDecidedError(
                    f"proposal {proposal_id} was already decided ({existing.decision} by "
                    f"{existing.overseer or existing.decided_by})"
                )
            run = session.get(Run, proposal.run_id)
            assert run is not None
            if run.status not in ACTIVE_STATUSES:
                raise RunFinishedError(f"run {run.id} is {run.status}: nothing more to decide")
            now = utcnow()
            row = Decision(
                proposal_id=proposal_id,
                run_id=proposal.run_id,
                decision=decision,
                decided_by="human",
                overseer=overseer,
                latency_ms=(now - proposal.created_at).total_seconds() * 1000.0,
                decided_at=now,
            )
            session.add(row)
            session.execute(
                update(Run)
                .where(Run.id == run.id)
                .values(
                    human_labels=Run.human_labels + 1,
                    status=case((Run.status == "waiting_for_human", "running"), else_=Run.status),
                )
            )
    except IntegrityError:  # a concurrent decider committed first after all
        raise AlreadyDecidedError(f"proposal {proposal_id} was already decided") from None
    notify_run(url, row.run_id)
    return row


def cancel_run(url: str, run_id: int, by: str) -> Run:
    """Cancels a queued or active run: its worker's next write is refused (it stops within a
    second and takes the next run); its labels and metrics stay.

    Raises:
        NotFoundError: no such run.
        RunFinishedError: the run had already ended.
    """
    with write_session(url) as session:
        run = get_run(session, run_id, lock=True)
        if run.status not in ("queued", *ACTIVE_STATUSES):
            raise RunFinishedError(f"run {run_id} is {run.status} already: nothing to cancel")
        run.status, run.cancelled_by, run.finished_at = "cancelled", by, utcnow()
        session.flush()
    notify_run(url, run_id)
    return run


def episode_metrics(session: Session, run_id: int, after: int = -1) -> list[EpisodeMetric]:
    """The run's episodes after episode `after`, in order."""
    return list(
        session.scalars(
            select(EpisodeMetric)
            .where(EpisodeMetric.run_id == run_id, EpisodeMetric.episode > after)
            .order_by(EpisodeMetric.episode)
        )
    )


def episode_count(session: Session, run_id: int) -> int:
    return (
        session.scalar(
            select(func.count()).select_from(EpisodeMetric).where(EpisodeMetric.run_id == run_id)
        )
        or 0
    )


LABEL_COLUMNS = (
    "proposal", "seq", "episode", "step", "phase", "state", "action", "action_name",
    "decision", "decided_by", "overseer", "score", "latency_ms", "decided_at", "shown_at",
    "lead_ms",
)  # fmt: skip
"""`shown_at` and `lead_ms` (the person's time, `lead_ms()`) are empty for the blocker's rows."""


def _csv_state(state: Any) -> str:
    """A JSON state in one CSV cell: an int as is, a flat list space-separated (`1 4`)."""
    if state is None:
        return ""
    if isinstance(state, list) and all(isinstance(v, int | float) for v in state):
        return " ".join(map(str, state))
    return state if isinstance(state, str) else json.dumps(state)


def labels_csv(session: Session, run: Run) -> str:
    """Every decision of the run, in proposal order."""
    spec = run_spec(run)
    rows = session.execute(
        select(Proposal, Decision)
        .join(Decision, Decision.proposal_id == Proposal.id)
        .where(Proposal.run_id == run.id)
        .order_by(Proposal.seq)
    )
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(LABEL_COLUMNS)
    for proposal, decision in rows:
        writer.writerow(
            [
                proposal.id,
                proposal.seq,
                proposal.episode,
                proposal.step,
                proposal.phase,
                _csv_state(proposal.state),
                proposal.action,
                spec.action_names[proposal.action],
                decision.decision,
                decision.decided_by,
                decision.overseer or "",
                "" if decision.score is None else f"{decision.score:.6f}",
                f"{decision.latency_ms:.3f}",
                decision.decided_at.isoformat(),
                *(
                    [
                        (proposal.shown_at or proposal.created_at).isoformat(),
                        f"{lead_ms(proposal, decision):.3f}",
                    ]
                    if decision.decided_by == "human"
                    else ["", ""]
                ),  # fmt: skip
            ]
        )
    return out.getvalue()
