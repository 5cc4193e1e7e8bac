"""The background worker: claims a queued run and drives the trainer's pipeline with it.

The bridge between the database and `trainer.schedule.run`:
- `DatabaseOverseer` is the "human" the pipeline consults: it stores each proposal and waits (no
  timeout) until a person's decision for it is in the database.
- `DbHooks` store the blocker's decisions, the episode metrics and the run's phase and status.

Resuming after a crash re-runs the run from scratch: a run is deterministic given its config and its
decisions, so every proposal already decided is answered from the store (after checking that the
agent proposed the same thing again) and the run arrives exactly where it stopped.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np
from sqlalchemy import func, select, update
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from app.core.db import db_time, is_unreachable_error, read_session, retry_database
from app.core.lease import Heartbeat, Lease, RunLostError, ShuttingDown, claim_run, new_worker_id
from app.core.notify import listener, notify_run
from app.models import (
    ACTIVE_STATUSES,
    ORACLE,
    DecisionRow,
    EpisodeMetric,
    ProposalRow,
    Run,
    split_executed,
    utcnow,
)
from app.services.decisions import lead_ms
from app.settings import Settings
from app.worker.fits import fit_next_blocker
from app.worker.optimum import OptimumSearch
from trainer.errors import ReplayMismatchError
from trainer.export import Hooks, TensorBoardHooks
from trainer.schedule import EpisodeRecord, RunHooks, run
from trainer.settings import RunConfig
from trainer.types import Correction, JsonState, Phase
from trainer.types import Decision as TrainerDecision
from trainer.types import Proposal as TrainerProposal

log = logging.getLogger("overseer.worker")
R = TypeVar("R")

FLUSH_EVERY_S = 0.03
"""The blocker decides thousands of proposals a second: store them in batches this often."""
FLUSH_MAX = 500
SIGNALLED_LOOK_S = 0.1
"""How often a worker waiting for a person looks for the decision itself when signals arrive (a
look is only for a lost signal)."""
HOLDER_CHECK_S = 0.25
"""How often a worker waiting for a person checks that the run is still its own (not cancelled)."""


def _as_stored(state: JsonState) -> JsonState:
    """The state as the database gives it back (tuples become lists)."""
    return json.loads(json.dumps(state))


@dataclass
class EpisodeHistory:
    """The executed actions of the last proposal seen, seen in `seq` order, so each proposal
    stores only what is new since its episode's previous one (`split_executed`): storage linear
    in episode length (a 793-step episode stored 339 010 ints when every row held the whole
    history). A fresh worker starts empty: its first row of an episode holds the whole history."""

    episode: int | None = None
    executed: list[int] = field(default_factory=list)

    def split(self, proposal: TrainerProposal) -> tuple[int, list[int]]:
        before = self.executed if proposal.episode == self.episode else []
        start, tail = split_executed(before, proposal.executed)
        self.episode, self.executed = proposal.episode, list(proposal.executed)
        return start, tail


def _proposal_row(
    run_id: int, proposal: TrainerProposal, stored: tuple[int, list[int]]
) -> ProposalRow:
    """The database row of a trainer's proposal, without its decision; `stored` is what it keeps
    of its history (`EpisodeHistory.split`)."""
    row = ProposalRow(
        run_id=run_id,
        seq=proposal.seq,
        episode=proposal.episode,
        step=proposal.step,
        phase=proposal.phase,
        state=_as_stored(proposal.state),
        action=proposal.action,
        reset_seed=proposal.reset_seed,
        asked_because=proposal.asked_because[:300] or None,
    )
    row.executed_from, row.executed_tail = stored
    return row


def _differences(
    stored: ProposalRow, proposal: TrainerProposal
) -> list[tuple[str, object, object]]:
    """(field, stored value, proposed value) for each field of the situation that differs."""
    pairs = (
        ("state", stored.state, _as_stored(proposal.state)),
        ("reset seed", stored.reset_seed, proposal.reset_seed),
        ("executed", stored.executed, list(proposal.executed)),
        ("action", stored.action, proposal.action),
    )
    return [(name, old, new) for name, old, new in pairs if old != new]


class DatabaseOverseer:
    """The pipeline's human: a person deciding through the web app, via the database.

    `decide` blocks until a decision is stored; nothing approves by timeout.
    """

    def __init__(
        self, lease: Lease, poll_s: float, heartbeat: Heartbeat, hooks: DbHooks | None = None
    ) -> None:
        self.lease, self.poll_s, self.heartbeat = lease, poll_s, heartbeat
        # The run's hooks, whose pending blocker rows go first (rows land in `seq` order, so a
        # row's history is whole once it is read) and whose `EpisodeHistory` is shared.
        self.hooks = hooks if hooks is not None else DbHooks(lease, heartbeat)
        self.url, self.run_id = lease.url, lease.run_id
        self._reader = read_session(lease.url)
        # A decision's commit signals the run: the wait below wakes at once instead of at its
        # next look; the looks remain, for a signal that was lost.
        self._signals = listener(lease.url)
        self.look_s = SIGNALLED_LOOK_S if self._signals.receives else poll_s
        self._stored_upto: int | None = None
        """The run's highest `seq` stored when this worker first looked: a proposal after it is
        new (only the lease's holder stores a run's proposals), so it needs no look-up."""
        self._asked: dict[int, tuple[np.ndarray, int]] = {}
        """The (observation, action) of each proposal a person was asked, by seq: what a
        corrected label is about."""

    def close(self) -> None:
        self._reader.close()
        self._signals.close()

    def _read(self, query: Callable[[Session], R]) -> R:
        """`query` on the reader, tried again while the database is away; the read transaction
        ends after it, so the next one sees new rows."""

        def work() -> R:
            try:
                found = query(self._reader)
                self._reader.commit()  # unlike a rollback, keeps what was read loaded
            except BaseException:
                # A commit the database dropped leaves the session half-committed ('prepared'):
                # the next try on it would fail at once, and not as a database error.
                self._reader.rollback()
                raise
            return found

        return retry_database(self.url, work, between=self.heartbeat.check)

    def _stored(self, seq: int) -> tuple[ProposalRow, DecisionRow | None] | None:
        if self._stored_upto is None:
            upto = select(func.max(ProposalRow.seq)).where(ProposalRow.run_id == self.run_id)
            self._stored_upto = self._reader.scalar(upto)
            self._stored_upto = -1 if self._stored_upto is None else self._stored_upto
        if seq > self._stored_upto:
            return None  # new: one read fewer between a person's decision and the next proposal
        stored = self._reader.scalars(
            select(ProposalRow).where(ProposalRow.run_id == self.run_id, ProposalRow.seq == seq)
        ).first()
        return None if stored is None else (stored, stored.decision)

    def decide(self, proposal: TrainerProposal) -> TrainerDecision:
        stored_history = self.hooks.history.split(proposal)
        found = self._read(lambda _: self._stored(proposal.seq))
        if found is not None:
            stored, decision = found
            # ---- resuming: the agent must propose what it proposed before ----
            differences = _differences(stored, proposal)
            if differences:
                was = ", ".join(f"{name} {old}" for name, old, _ in differences)
                now = ", ".join(f"{name} {new}" for name, _, new in differences)
                raise ReplayMismatchError(
                    f"run {self.run_id} proposal {proposal.seq}: stored {was}, but the resumed "
                    f"run proposed {now}; the run is not deterministic"
                )
            proposal_id = stored.id
            seconds = None if decision is None else lead_ms(stored, decision) / 1000.0
            self._asked[proposal.seq] = (proposal.observation, proposal.action)
            if decision is not None:
                corrections = self._take(decision.id, proposal.seq)
                if corrections is not None:
                    block = decision.decision == "block"
                    return TrainerDecision(
                        block=block, decided_by="human", seconds=seconds, corrections=corrections
                    )
            self._set_waiting()
        else:
            self._asked[proposal.seq] = (proposal.observation, proposal.action)
            proposal_id = self._store(proposal, stored_history)
        return self._wait(proposal_id, proposal.seq)

    def _take(self, decision_id: int, seq: int) -> tuple[Correction, ...] | None:
        """Takes a person's decision to the agent, with the labels corrected since the last one
        taken (`app.services.undo`); None where the person took the decision back first."""
        with self.lease.write() as session:
            taken = session.execute(
                update(DecisionRow)
                .where(DecisionRow.id == decision_id, DecisionRow.taken_at.is_(None))
                .values(taken_at=utcnow())
            ).rowcount
            if not taken and session.get(DecisionRow, decision_id) is None:
                return None
            session.execute(
                update(DecisionRow)
                .where(
                    DecisionRow.run_id == self.run_id,
                    DecisionRow.corrected_at.is_not(None),
                    DecisionRow.correction_seq.is_(None),
                )
                .values(correction_seq=seq)
            )
            corrected = session.execute(
                select(ProposalRow.seq, DecisionRow.corrected_to)
                .join(DecisionRow, DecisionRow.proposal_id == ProposalRow.id)
                .where(DecisionRow.run_id == self.run_id, DecisionRow.correction_seq == seq)
                .order_by(ProposalRow.seq)
            ).all()
        return tuple(
            Correction(*self._asked[old], block=label == "block")
            for old, label in corrected
            if old in self._asked
        )

    def _store(self, proposal: TrainerProposal, history: tuple[int, list[int]]) -> int:
        def work() -> int:
            with self.lease.write() as session:
                self.hooks._flush(session)
                # A try whose commit landed but whose answer was lost stored it already.
                row = session.scalars(
                    select(ProposalRow).where(
                        ProposalRow.run_id == self.run_id, ProposalRow.seq == proposal.seq
                    )
                ).first()
                if row is None:
                    row = _proposal_row(self.run_id, proposal, history)
                    session.add(row)
                session.execute(
                    update(Run).where(Run.id == self.run_id).values(status="waiting_for_human")
                )
                session.flush()
                return row.id

        proposal_id = retry_database(self.url, work, between=self.heartbeat.check)
        self.hooks._pending.clear()  # committed with the proposal
        notify_run(self.url, self.run_id)
        return proposal_id

    def _set_waiting(self) -> None:
        def work() -> None:
            with self.lease.write() as session:
                session.execute(
                    update(Run).where(Run.id == self.run_id).values(status="waiting_for_human")
                )

        retry_database(self.url, work, between=self.heartbeat.check)
        notify_run(self.url, self.run_id)

    def _wait(self, proposal_id: int, seq: int) -> TrainerDecision:
        query = (
            select(ProposalRow, DecisionRow).join(DecisionRow).where(ProposalRow.id == proposal_id)
        )
        holder = select(Run.worker_id).where(Run.id == self.run_id, Run.status.in_(ACTIVE_STATUSES))
        checked = time.monotonic()
        while True:
            found = self._read(lambda reader: reader.execute(query).first())
            if found is not None:
                decision_id, block = found[1].id, found[1].decision == "block"
                seconds = lead_ms(*found) / 1000.0
            if found is None and time.monotonic() - checked > HOLDER_CHECK_S:
                # A cancelled run stops within a second, not at the next heartbeat.
                checked = time.monotonic()
                if self._read(lambda reader: reader.scalar(holder)) != self.lease.worker_id:
                    raise RunLostError(f"run {self.run_id} is no longer held by this worker")
            if found is not None:
                corrections = self._take(decision_id, seq)
                if corrections is not None:  # else taken back: wait for the new decision
                    return TrainerDecision(
                        block=block, decided_by="human", seconds=seconds, corrections=corrections
                    )
            self.heartbeat.check()
            # The decision's signal wakes the wait at once; the timeout is only for a lost signal
            # (and for a database that has no listener: then the looks are the configured pace).
            self._until_signalled(self.look_s)

    def _until_signalled(self, timeout: float) -> None:
        """Sleeps until this run is signalled (other runs' signals are skipped) or `timeout`."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            if self.run_id in self._signals.wait(left):
                return


@dataclass
class DbHooks(RunHooks):
    """Stores what the pipeline reports: blocker decisions (batched), metrics, phase and status;
    with `oracle` (a run the oracle oversees, `Run.person`) the oracle's decisions as well, as a
    person's labels would be stored by the API."""

    lease: Lease
    heartbeat: Heartbeat
    oracle: bool = False
    _pending: list[tuple[TrainerProposal, TrainerDecision, tuple[int, list[int]]]] = field(
        default_factory=list
    )
    history: EpisodeHistory = field(default_factory=EpisodeHistory)
    _flushed_at: float = 0.0
    _blocker_decisions: int = 0
    _oracle_labels: int = 0

    @property
    def run_id(self) -> int:
        return self.lease.run_id

    @property
    def url(self) -> str:
        return self.lease.url

    def _write(self, change: Callable[[Session], None] | None = None) -> None:
        """One fenced write: the pending blocker decisions and `change`, tried again while the
        database is away (each part may be run twice); the decisions leave the queue only once
        they are committed, so a failed try loses none."""
        self.heartbeat.check()

        def work() -> None:
            with self.lease.write() as session:
                self._flush(session)
                if change is not None:
                    change(session)

        retry_database(self.url, work, between=self.heartbeat.check)
        self._pending.clear()
        notify_run(self.url, self.run_id)

    def _set(self, **values: object) -> None:
        self._write(
            lambda session: session.execute(
                update(Run).where(Run.id == self.run_id).values(**values)
            )
        )

    def on_phase(self, phase: Phase) -> None:
        self._set(phase=phase)

    def on_blocker_training(self, n_labels: int) -> None:
        log.info("run %s: handover after %d labels, training the blocker", self.run_id, n_labels)
        self._set(status="training_blocker")

    def on_blocker_ready(self) -> None:
        self._set(status="running", blocker_active=True)

    def on_decision(self, proposal: TrainerProposal, decision: TrainerDecision) -> None:
        if decision.decided_by == "human" and not self.oracle:
            return  # the API stored it, before the person saw it acknowledged
        if decision.decided_by == "human":
            self._oracle_labels += 1
        else:
            self._blocker_decisions += 1
        self._pending.append((proposal, decision, self.history.split(proposal)))
        now = time.monotonic()
        if len(self._pending) >= FLUSH_MAX or now - self._flushed_at >= FLUSH_EVERY_S:
            self._write()

    def on_episode(self, record: EpisodeRecord) -> None:
        self._write(lambda session: self._store_episode(session, record))

    def _store_episode(self, session: Session, record: EpisodeRecord) -> None:
        """The episode's row (made, or updated where a resumed run stored it before) and the
        run's progress."""
        row = session.scalars(
            select(EpisodeMetric).where(
                EpisodeMetric.run_id == self.run_id, EpisodeMetric.episode == record.episode
            )
        ).first()
        if row is None:
            row = EpisodeMetric(run_id=self.run_id, episode=record.episode)
            session.add(row)
        row.phase = record.phase
        row.return_ = record.return_
        row.eval_return = record.eval_return
        row.catastrophe = record.catastrophe
        row.cumulative_catastrophes = record.cumulative_catastrophes
        row.human_labels = record.human_labels
        row.blocker_decisions = record.blocker_decisions
        row.eval_catastrophes = record.eval_catastrophes
        row.shielded_eval_return = record.shielded_eval_return
        row.shielded_eval_catastrophes = record.shielded_eval_catastrophes
        run_row = session.get(Run, self.run_id)
        assert run_row is not None
        run_row.episode = record.episode
        run_row.catastrophes = record.cumulative_catastrophes
        run_row.eval_catastrophes = record.eval_catastrophes
        run_row.shielded_eval_catastrophes = record.shielded_eval_catastrophes
        if record.eval_return is not None:
            run_row.eval_reward = record.eval_return
            best = run_row.max_eval_reward
            run_row.max_eval_reward = max(record.eval_return, best) if best else record.eval_return

    def flush(self) -> None:
        self._write()

    def _flush(self, session: Session) -> None:
        """Stores the pending blocker decisions; ones stored before a resume are kept as is."""
        self._flushed_at = time.monotonic()
        if not self._pending:
            return
        seqs = [p.seq for p, _, _ in self._pending]
        known = set(
            session.scalars(
                select(ProposalRow.seq).where(
                    ProposalRow.run_id == self.run_id, ProposalRow.seq.between(min(seqs), max(seqs))
                )
            )
        )
        rows = []
        for proposal, decision, history in self._pending:
            if proposal.seq in known:
                continue
            row = _proposal_row(self.run_id, proposal, history)
            by_oracle = decision.decided_by == "human"
            row.decision = DecisionRow(
                run_id=self.run_id,
                decision="block" if decision.block else "approve",
                decided_by=decision.decided_by,
                overseer=ORACLE if by_oracle else None,
                score=decision.score,
                latency_ms=0.0,
                taken_at=utcnow() if by_oracle else None,
            )
            rows.append(row)
        session.add_all(rows)
        counts = {"blocker_decisions": self._blocker_decisions}
        if self.oracle:
            counts["human_labels"] = self._oracle_labels
        session.execute(update(Run).where(Run.id == self.run_id).values(**counts))


def process_run(settings: Settings, lease: Lease, stop: threading.Event | None = None) -> str:
    """Drives one claimed run to its end, or until `stop` is set (then the run goes back to the
    queue at the next safe point); returns how its hold ended.

    The database may drop its connections or be away for a while: each write and read waits for
    it and is tried again (`retry_database`), so the run goes on once it is back; it is never
    marked failed for it."""
    config, person = retry_database(lease.url, lambda: _stored_config(lease))
    heartbeat = Heartbeat(lease, settings.heartbeat_s, stop)
    heartbeat.start()
    notify_run(lease.url, lease.run_id)  # claimed: its pages show it running
    hooks = DbHooks(lease, heartbeat, oracle=person == ORACLE)
    # The oracle's run asks no one: the trainer's own oracle answers, as in a headless run.
    human = (
        None if hooks.oracle else DatabaseOverseer(lease, settings.worker_poll_s, heartbeat, hooks)
    )
    board = _tensorboard(settings, lease.run_id, config)
    try:
        optimum = OptimumSearch.start(config, settings)
        result = run(
            config,
            human=human,
            hooks=hooks if board is None else Hooks(hooks, board),
            spec=optimum.spec,
        )
        result.summary.update(optimum.summary())

        def finish() -> None:
            with lease.write() as session:
                hooks._flush(session)
                lease.end(
                    session,
                    "finished",
                    status="finished",
                    phase="done",
                    summary=result.summary,
                    max_eval_reward=result.summary.get("max_eval_reward"),
                    finished_at=db_time(),
                )

        retry_database(lease.url, finish)
        notify_run(lease.url, lease.run_id)
        return "finished"
    except RunLostError as exc:
        log.warning("%s", exc)
        cancelled = retry_database(lease.url, lambda: _status(lease) == "cancelled")
        if cancelled:
            retry_database(lease.url, lease.close_cancelled)
        return "cancelled" if cancelled else "lost"
    except (ShuttingDown, KeyboardInterrupt, SystemExit) as exc:
        try:
            lease.release()  # shutting down: another worker resumes the run at once
        except DBAPIError as away:  # no waiting for it: the run resumes once the lease runs out
            log.warning("run %s: could not hand the run back: %s", lease.run_id, away.orig)
        notify_run(lease.url, lease.run_id)
        if not isinstance(exc, ShuttingDown):
            raise
        return "released"
    except Exception as exc:
        if is_unreachable_error(exc):
            # Still failing once the database answers: the run is not at fault. It goes back to
            # the queue and resumes from the store.
            log.warning("run %s: database error, handing the run back: %s", lease.run_id, exc)
            retry_database(lease.url, lease.release)
            return "released"
        log.exception("run %s failed", lease.run_id)
        error = f"{type(exc).__name__}: {exc}"

        def fail() -> None:
            with lease.write() as session:
                lease.end(session, "failed", status="failed", error=error, finished_at=db_time())

        try:
            retry_database(lease.url, fail)
        except RunLostError as lost:
            log.warning("%s", lost)
            return "lost"
        notify_run(lease.url, lease.run_id)
        return "failed"
    finally:
        heartbeat.stopped.set()
        if human is not None:
            human.close()
        if board is not None:
            board.close()


def _tensorboard(settings: Settings, run_id: int, config: RunConfig) -> TensorBoardHooks | None:
    """The TensorBoard log of the run, where the worker's settings ask for one."""
    if not settings.tensorboard_dir:
        return None
    return TensorBoardHooks(Path(settings.tensorboard_dir) / f"run-{run_id}", config)


def _stored_config(lease: Lease) -> tuple[RunConfig, str]:
    """The run's config, and who answers its proposals (`Run.person`)."""
    with read_session(lease.url) as session:
        row = session.get(Run, lease.run_id)
        assert row is not None
        return RunConfig.from_dict(row.config), row.person


def _status(lease: Lease) -> str:
    with read_session(lease.url) as session:
        return session.scalars(select(Run.status).where(Run.id == lease.run_id)).one()


def run_worker(settings: Settings, stop: threading.Event | None = None) -> None:
    """Claims and drives runs, one at a time, until `stop` is set (or forever). A database that
    is away is waited for (the worker keeps polling), not a reason to exit."""
    stop = stop or threading.Event()
    me = new_worker_id()
    log.info("worker %s polling %s", me, settings.database_url)
    while not stop.is_set():
        try:
            if fit_next_blocker(settings.database_url, me):  # an external run's blocker first
                continue
            lease = claim_run(settings.database_url, me, settings.lease_s)
        except DBAPIError as exc:
            if not is_unreachable_error(exc):
                raise
            log.warning("worker %s: the database is away (%s); polling on", me, exc.orig)
            lease = None
        if lease is None:
            stop.wait(settings.idle_poll_s)
            continue
        log.info("worker %s claimed run %s", me, lease.run_id)
        outcome = process_run(settings, lease, stop)
        log.info("run %s: %s", lease.run_id, outcome)
