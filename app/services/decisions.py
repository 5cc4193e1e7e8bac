"""Proposals and their decisions: the one waiting for a person, a person's decision, the person's
time, and the labels a run was given (CSV).

Writes take the database URL, not a session: each owns its transaction, because what it signals
(`notify_run`) must follow the commit, and a concurrent decider is only seen at the commit.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterator, Sequence
from datetime import datetime
from typing import Any

from sqlalchemy import case, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.core.db import elapsed_ms, read_session, write_session
from app.core.notify import notify_run
from app.errors import AlreadyDecidedError, NotFoundError, NotShownError, RunFinishedError
from app.models import ACTIVE_STATUSES, DecisionRow, ProposalRow, Run, utcnow
from app.schemas import ProposalOut
from app.services.runs import LARGEST_ID
from trainer.envs import EnvSpec


def get_proposal(session: Session, proposal_id: int, *, lock: bool = False) -> ProposalRow:
    """The proposal, its row locked for this transaction when `lock` (PostgreSQL)."""
    proposal = (
        session.get(ProposalRow, proposal_id, with_for_update=lock)
        if 1 <= proposal_id <= LARGEST_ID
        else None
    )
    if proposal is None:
        raise NotFoundError(f"proposal {proposal_id} not found")
    return proposal


def waiting_proposal(session: Session, run_id: int) -> ProposalRow | None:
    """The run's proposal that has no decision yet.

    The worker waits on one proposal at a time, so only the newest can be undecided.
    """
    proposal = latest_proposal(session, run_id)
    if proposal is None or proposal.decision is not None:
        return None
    return proposal


def oldest_waiting(session: Session) -> ProposalRow | None:
    """The proposal that has waited longest for a person, on any run (`/next`).

    A run waits on one proposal at a time, its newest: so only the runs waiting for a person
    are read, each by its newest proposal.
    """
    waiting = session.scalars(select(Run.id).where(Run.status == "waiting_for_human")).all()
    found = [p for p in (waiting_proposal(session, run_id) for run_id in waiting) if p]
    return min(found, key=lambda p: (p.created_at, p.id), default=None)


def latest_proposal(session: Session, run_id: int) -> ProposalRow | None:
    return session.scalars(
        select(ProposalRow)
        .where(ProposalRow.run_id == run_id)
        .order_by(ProposalRow.seq.desc())
        .limit(1)
    ).first()


def verdict_key(decision: DecisionRow | None) -> str:
    """What a frame shows beside the proposal: `pending`, `approve` or `block`."""
    return "pending" if decision is None else decision.decision


def frame_url(proposal: ProposalRow, decision: DecisionRow | None) -> str:
    # The verdict (and which decision: its banner names who decided) in the query string makes
    # each (proposal, decision) its own immutable image.
    url = f"/api/proposals/{proposal.id}/frame.png?v={verdict_key(decision)}"
    return url if decision is None else f"{url}&d={decision.id}"


def proposal_out(proposal: ProposalRow, spec: EnvSpec) -> ProposalOut:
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
        asked_because=proposal.asked_because,
    )


def mark_shown(url: str, proposal: ProposalRow) -> None:
    """Records when a waiting proposal was first shown to a person (the start of their time)."""
    if proposal.shown_at is not None:
        return
    with write_session(url) as session:
        session.execute(
            update(ProposalRow)
            .where(ProposalRow.id == proposal.id, ProposalRow.shown_at.is_(None))
            .values(shown_at=utcnow())
        )


def lead_ms(proposal: ProposalRow, decision: DecisionRow) -> float:
    """A person's time on a decision: from being shown the proposal (else its being stored) to
    deciding, in milliseconds."""
    return _lead_ms(proposal.shown_at or proposal.created_at, decision.decided_at)


def _lead_ms(shown: datetime, decided_at: datetime) -> float:
    return max((decided_at - shown).total_seconds() * 1000.0, 0.0)


def human_seconds(session: Session, run_id: int) -> float:
    """The person's time spent on a run: the sum of `lead_ms` over their decisions, in seconds
    (summed by the database: a live page asks after every decision)."""
    total = session.scalar(
        select(
            func.sum(
                elapsed_ms(
                    DecisionRow.decided_at,
                    func.coalesce(ProposalRow.shown_at, ProposalRow.created_at),
                )
            )
        )
        .select_from(DecisionRow)
        .join(ProposalRow, DecisionRow.proposal_id == ProposalRow.id)
        .where(DecisionRow.run_id == run_id, DecisionRow.decided_by == "human")
    )
    return (total or 0.0) / 1000.0


def check_shown(proposal: ProposalRow, now: datetime, min_dwell_ms: float) -> None:
    """A person may decide only what they were shown: a proposal a page or the API served
    (`mark_shown`), at least `min_dwell_ms` before `now`.

    Raises:
        NotShownError: it was never served, or served too recently; the message says which
            (and names the proposal by its run's number, as its frame and page do).
    """
    if proposal.shown_at is None:
        raise NotShownError(
            f"proposal {proposal.seq} was never shown: reload the run page (or GET "
            f"/api/runs/{proposal.run_id}/proposal), then decide on what you see"
        )
    seen_ms = (now - proposal.shown_at).total_seconds() * 1000.0
    if seen_ms < min_dwell_ms:
        raise NotShownError(
            f"proposal {proposal.seq} was decided {seen_ms:.0f} ms after it was shown; the "
            f"minimum is {min_dwell_ms:.0f} ms: look at the frame, then decide"
        )


def decide(
    url: str, proposal_id: int, *, decision: str, overseer: str, min_dwell_ms: float = 0.0
) -> DecisionRow:
    """Stores a person's decision; committed before this returns.

    Args:
        min_dwell_ms: the least time since the proposal was first served (`check_shown`); the
            run page's decisions are held to `Settings.decision_dwell_ms`, scripts to none.

    Raises:
        NotFoundError: no such proposal.
        AlreadyDecidedError: someone (or the blocker) decided it first; the message says who.
        RunFinishedError: the run ended (it was cancelled while the proposal waited).
        NotShownError: no person was shown the proposal, or not for `min_dwell_ms`.

    The 409s' messages name the proposal by its run's number (`seq`), as its frame and page do
    (a person read "proposal 5327" where the frame said "proposal 25").
    """
    seq = None
    try:
        with write_session(url) as session:
            # The proposal's row lock (PostgreSQL; on SQLite BEGIN IMMEDIATE holds the write
            # lock) makes a concurrent decider wait, then see this decision.
            proposal = get_proposal(session, proposal_id, lock=True)
            seq = proposal.seq
            existing = session.scalars(
                select(DecisionRow).where(DecisionRow.proposal_id == proposal_id)
            ).first()
            if existing is not None:
                raise AlreadyDecidedError(
                    f"proposal {seq} was already decided ({existing.decision} by "
                    f"{existing.overseer or existing.decided_by})"
                )
            run = session.get(Run, proposal.run_id)
            assert run is not None
            if run.status not in ACTIVE_STATUSES:
                raise RunFinishedError(f"run {run.id} is {run.status}: nothing more to decide")
            now = utcnow()
            check_shown(proposal, now, min_dwell_ms)
            row = DecisionRow(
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
        raise AlreadyDecidedError(f"proposal {seq} was already decided") from None
    notify_run(url, row.run_id)
    return row


LABEL_COLUMNS = (
    "proposal", "seq", "episode", "step", "phase", "state", "action", "action_name",
    "decision", "decided_by", "overseer", "score", "latency_ms", "decided_at", "shown_at",
    "lead_ms", "corrected_to", "corrected_by", "corrected_at",
)  # fmt: skip
"""`shown_at` and `lead_ms` (the person's time, `lead_ms()`) are empty for the blocker's rows;
`corrected_*` are empty but where a person took the decision back after the agent acted on it
(`app.services.undo`): `decision` is what the agent acted on, `corrected_to` what the blocker
learns."""


def _csv_state(state: Any) -> str:
    """A JSON state in one CSV cell: an int as is, a flat list space-separated (`1 4`)."""
    if state is None:
        return ""
    if isinstance(state, list) and all(isinstance(v, int | float) for v in state):
        return " ".join(map(str, state))
    return state if isinstance(state, str) else json.dumps(state)


CSV_BATCH = 2000
"""Rows read from the database, and written out, at a time."""


def labels_csv(url: str, run_id: int, names: Sequence[str]) -> Iterator[str]:
    """Every decision of the run, in proposal order, as CSV text in pieces of `CSV_BATCH` rows;
    `names`: the env's action names. The server runs it in a child
    (`app.services.labels_export`).

    The rows come through a server-side cursor (PostgreSQL; SQLite steps its cursor), as plain
    columns (no ORM objects), and each piece is handed on before the next is read: memory stays
    the same however many labels a run has (1 000 000 built in memory once took 3 GB).
    """
    query = (
        select(
            ProposalRow.id,
            ProposalRow.seq,
            ProposalRow.episode,
            ProposalRow.step,
            ProposalRow.phase,
            ProposalRow.state,
            ProposalRow.action,
            DecisionRow.decision,
            DecisionRow.decided_by,
            DecisionRow.overseer,
            DecisionRow.score,
            DecisionRow.latency_ms,
            DecisionRow.decided_at,
            func.coalesce(ProposalRow.shown_at, ProposalRow.created_at),
            DecisionRow.corrected_to,
            DecisionRow.corrected_by,
            DecisionRow.corrected_at,
        )  # fmt: skip
        .join(DecisionRow, DecisionRow.proposal_id == ProposalRow.id)
        .where(ProposalRow.run_id == run_id)
        .order_by(ProposalRow.seq)
        .execution_options(yield_per=CSV_BATCH)
    )
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(LABEL_COLUMNS)
    yield out.getvalue()
    with read_session(url) as session:
        for rows in session.execute(query).partitions():
            out.seek(0)
            out.truncate()
            writer.writerows(_label_cells(row, names) for row in rows)
            yield out.getvalue()


def _label_cells(row: Any, names: Sequence[str]) -> list[object]:
    (proposal_id, seq, episode, step, phase, state, action, decision, decided_by, overseer,
     score, latency_ms, decided_at, shown,
     corrected_to, corrected_by, corrected_at) = row  # fmt: skip
    human = decided_by == "human"
    lead = _lead_ms(shown, decided_at) if human else None
    return [
        proposal_id, seq, episode, step, phase, _csv_state(state), action, names[action],
        decision, decided_by, overseer or "", "" if score is None else f"{score:.6f}",
        f"{latency_ms:.3f}", decided_at.isoformat(),
        shown.isoformat() if human else "", "" if lead is None else f"{lead:.3f}",
        corrected_to or "", corrected_by or "", corrected_at.isoformat() if corrected_at else "",
    ]  # fmt: skip
