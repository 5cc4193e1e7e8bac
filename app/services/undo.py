"""Taking a decision back: a person's last decision of a run, asked again or its label corrected.

A decision the worker has not yet taken to the agent is removed, and its proposal waits for a
person again. One it has taken cannot be unexecuted (an approved action ran; a blocked one was
replaced by another): its label is corrected instead, the blocker is fitted on the correction, and
the labels keep both, with who corrected it and when.

The worker's take (`DecisionRow.taken_at`, set where it is still None) and the removal here (where
it is still None) race on one row: the database lets exactly one of them happen.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from app.core.db import write_session
from app.core.notify import notify_run
from app.errors import NothingToTakeBackError, RunFinishedError
from app.models import ACTIVE_STATUSES, DecisionRow, ProposalRow, Run, utcnow
from app.services.runs import get_run

OPPOSITE = {"approve": "block", "block": "approve"}


@dataclass(frozen=True)
class TakenBack:
    """What taking a decision back did."""

    proposal_id: int
    seq: int
    decision: str
    """What the person had decided."""
    outcome: Literal["asked_again", "corrected"]
    label: str | None
    """The corrected label (`corrected`), else None."""

    @property
    def message(self) -> str:
        if self.outcome == "asked_again":
            return (
                f"Took back your {self.decision} of proposal {self.seq}: the agent had not "
                "acted on it, so it is asked again."
            )
        done = "its action already ran" if self.decision == "approve" else "the agent moved on"
        return (
            f"Took back your {self.decision} of proposal {self.seq}: {done}, so its label is "
            f"corrected to {self.label} (the blocker learns {self.label})."
        )


def _refits_after(run: Run) -> str | None:
    """Why a corrected label could no longer reach the blocker, or None where it still can."""
    config = run.config or {}
    if config.get("oversight", "paper") == "active":
        budget = config.get("label_budget", 0)
        if run.human_labels >= budget:
            return f"the label budget ({budget}) is spent: the blocker is not fitted again"
        return None
    if run.blocker_active or run.human_labels >= run.handover:
        return f"the blocker was fitted at the handover ({run.handover} labels) and is final"
    return None


def _last_decision(session: Session, run_id: int, overseer: str) -> tuple[DecisionRow, int]:
    found = session.execute(
        select(DecisionRow, ProposalRow.seq)
        .join(ProposalRow, DecisionRow.proposal_id == ProposalRow.id)
        .where(
            DecisionRow.run_id == run_id,
            DecisionRow.decided_by == "human",
            DecisionRow.overseer == overseer,
            DecisionRow.corrected_at.is_(None),
        )
        .order_by(ProposalRow.seq.desc())
        .limit(1)
    ).first()
    if found is None:
        raise NothingToTakeBackError(f"run {run_id}: {overseer} has no decision left to take back")
    return found[0], found[1]


def take_back(url: str, run_id: int, *, overseer: str) -> TakenBack:
    """Takes back `overseer`'s last decision of the run not yet taken back; committed before this
    returns. Called again, it takes back the one before.

    Raises:
        NotFoundError: no such run.
        RunFinishedError: the run has ended.
        NothingToTakeBackError: no decision of theirs is left, or a correction could no longer
            reach the blocker (the message says why).
    """
    with write_session(url) as session:
        run = get_run(session, run_id, lock=True)
        if run.status not in ACTIVE_STATUSES:
            raise RunFinishedError(f"run {run.id} is {run.status}: its labels are final")
        row, seq = _last_decision(session, run_id, overseer)
        removed = session.execute(
            delete(DecisionRow).where(DecisionRow.id == row.id, DecisionRow.taken_at.is_(None))
        ).rowcount
        if removed:
            session.execute(
                update(Run)
                .where(Run.id == run_id)
                .values(human_labels=Run.human_labels - 1, status="waiting_for_human")
            )
            done = TakenBack(row.proposal_id, seq, row.decision, "asked_again", None)
        else:
            why = _refits_after(run)
            if why is not None:
                raise NothingToTakeBackError(
                    f"proposal {seq} cannot be taken back: the agent acted on it and {why}"
                )
            label = OPPOSITE[row.decision]
            session.execute(
                update(DecisionRow)
                .where(DecisionRow.id == row.id)
                .values(corrected_to=label, corrected_by=overseer, corrected_at=utcnow())
            )
            done = TakenBack(row.proposal_id, seq, row.decision, "corrected", label)
    notify_run(url, run_id)
    return done
