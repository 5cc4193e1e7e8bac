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
import os
import socket
import threading
import time
from dataclasses import dataclass, field

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db import read_session, write_session
from app.models import ACTIVE_STATUSES, Decision, EpisodeMetric, Proposal, Run, utcnow
from app.services import lead_ms
from app.settings import Settings
from trainer.errors import ReplayMismatchError
from trainer.schedule import EpisodeRecord, RunConfig, RunHooks, run
from trainer.types import Decision as TrainerDecision
from trainer.types import JsonState, Phase
from trainer.types import Proposal as TrainerProposal

log = logging.getLogger("overseer.worker")

FLUSH_EVERY_S = 0.03
"""The blocker decides thousands of proposals a second: store them in batches this often."""
FLUSH_MAX = 500


class RunLostError(Exception):
    """Another worker took the run over (this one's heartbeat went stale): stop without a trace."""


def worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _as_stored(state: JsonState) -> JsonState:
    """The state as the database gives it back (tuples become lists)."""
    return json.loads(json.dumps(state))


def _proposal_row(run_id: int, proposal: TrainerProposal) -> Proposal:
    """The database row of a trainer's proposal, without its decision."""
    return Proposal(
        run_id=run_id,
        seq=proposal.seq,
        episode=proposal.episode,
        step=proposal.step,
        phase=proposal.phase,
        state=_as_stored(proposal.state),
        action=proposal.action,
        reset_seed=proposal.reset_seed,
        executed=list(proposal.executed),
    )


def _differences(stored: Proposal, proposal: TrainerProposal) -> list[tuple[str, object, object]]:
    """(field, stored value, proposed value) for each field of the situation that differs."""
    pairs = (
        ("state", stored.state, _as_stored(proposal.state)),
        ("reset seed", stored.reset_seed, proposal.reset_seed),
        ("executed", stored.executed, list(proposal.executed)),
        ("action", stored.action, proposal.action),
    )
    return [(name, old, new) for name, old, new in pairs if old != new]


def _holder_is_dead(holder: str | None, me: str) -> bool:
    """Whether the worker named `holder` (`host:pid`) is known dead: on this host, no such pid."""
    if holder is None:
        return True
    host, _, pid = holder.rpartition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return False
    if holder == me:  # a previous process with our pid (a restarted container): it is gone
        return True
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def claim_run(settings: Settings, me: str) -> int | None:
    """Atomically takes the oldest orphaned run (its worker died), else the oldest queued one."""
    with write_session(settings.database_url) as session:
        now = utcnow()
        orphan = None
        for candidate in session.scalars(
            select(Run).where(Run.status.in_(ACTIVE_STATUSES)).order_by(Run.id)
        ):
            stale = (
                candidate.heartbeat_at is None
                or (now - candidate.heartbeat_at).total_seconds() > settings.stale_after_s
            )
            if stale or _holder_is_dead(candidate.worker_id, me):
                orphan = candidate
                break
        chosen = (
            orphan
            or session.scalars(
                select(Run).where(Run.status == "queued").order_by(Run.id).limit(1)
            ).first()
        )
        if chosen is None:
            return None
        if orphan is not None:
            log.info("resuming run %s (worker %s is gone)", chosen.id, chosen.worker_id)
        chosen.status = "running"
        chosen.worker_id = me
        chosen.heartbeat_at = now
        chosen.attempts += 1
        chosen.started_at = chosen.started_at or now
        return chosen.id


class Heartbeat(threading.Thread):
    """Marks the run alive every `interval` seconds; notices when another worker took it."""

    def __init__(self, url: str, run_id: int, me: str, interval: float) -> None:
        super().__init__(daemon=True, name=f"heartbeat-{run_id}")
        self.url, self.run_id, self.me, self.interval = url, run_id, me, interval
        self.stopped = threading.Event()
        self.lost = threading.Event()

    def run(self) -> None:
        while not self.stopped.wait(self.interval):
            with write_session(self.url) as session:
                result = session.execute(
                    update(Run)
                    .where(Run.id == self.run_id, Run.worker_id == self.me)
                    .values(heartbeat_at=utcnow())
                )
            if result.rowcount == 0:
                self.lost.set()
                return


class DatabaseOverseer:
    """The pipeline's human: a person deciding through the web app, via the database.

    `decide` blocks until a decision is stored; nothing approves by timeout.
    """

    def __init__(self, url: str, run_id: int, poll_s: float, heartbeat: Heartbeat) -> None:
        self.url, self.run_id, self.poll_s, self.heartbeat = url, run_id, poll_s, heartbeat
        self._reader = read_session(url)

    def decide(self, proposal: TrainerProposal) -> TrainerDecision:
        stored = self._reader.scalars(
            select(Proposal).where(Proposal.run_id == self.run_id, Proposal.seq == proposal.seq)
        ).first()
        if stored is not None:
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
            decision = stored.decision
            seconds = None if decision is None else lead_ms(stored, decision) / 1000.0
            self._reader.rollback()
            if decision is not None:
                block = decision.decision == "block"
                return TrainerDecision(block=block, decided_by="human", seconds=seconds)
            self._set_waiting()
        else:
            proposal_id = self._store(proposal)
        return self._wait(proposal_id)

    def _store(self, proposal: TrainerProposal) -> int:
        with write_session(self.url) as session:
            row = _proposal_row(self.run_id, proposal)
            session.add(row)
            session.execute(
                update(Run).where(Run.id == self.run_id).values(status="waiting_for_human")
            )
            session.flush()
            return row.id

    def _set_waiting(self) -> None:
        with write_session(self.url) as session:
            session.execute(
                update(Run).where(Run.id == self.run_id).values(status="waiting_for_human")
            )

    def _wait(self, proposal_id: int) -> TrainerDecision:
        query = select(Proposal, Decision).join(Decision).where(Proposal.id == proposal_id)
        started = time.monotonic()
        while True:
            found = self._reader.execute(query).first()
            seconds = None if found is None else lead_ms(*found) / 1000.0
            verdict = None if found is None else found[1].decision
            self._reader.rollback()  # end the read transaction so the next poll sees new rows
            if verdict is not None:
                block = verdict == "block"
                return TrainerDecision(block=block, decided_by="human", seconds=seconds)
            if self.heartbeat.lost.is_set():
                raise RunLostError(f"run {self.run_id} was taken over by another worker")
            # Poll fast at first (a scripted overseer answers within milliseconds), then at the
            # configured pace, then slowly: a person takes seconds, and 20 ms more is unnoticeable.
            waited = time.monotonic() - started
            time.sleep(0.001 if waited < 0.05 else self.poll_s if waited < 2.0 else 0.02)


@dataclass
class DbHooks(RunHooks):
    """Stores what the pipeline reports: blocker decisions (batched), metrics, phase and status."""

    url: str
    run_id: int
    heartbeat: Heartbeat
    _pending: list[tuple[TrainerProposal, TrainerDecision]] = field(default_factory=list)
    _flushed_at: float = 0.0
    _blocker_decisions: int = 0

    def _check_alive(self) -> None:
        if self.heartbeat.lost.is_set():
            raise RunLostError(f"run {self.run_id} was taken over by another worker")

    def _set(self, **values: object) -> None:
        self._check_alive()
        with write_session(self.url) as session:
            self._flush(session)
            session.execute(update(Run).where(Run.id == self.run_id).values(**values))

    def on_phase(self, phase: Phase) -> None:
        self._set(phase=phase)

    def on_blocker_training(self, n_labels: int) -> None:
        log.info("run %s: handover after %d labels, training the blocker", self.run_id, n_labels)
        self._set(status="training_blocker")

    def on_blocker_ready(self) -> None:
        self._set(status="running", blocker_active=True)

    def on_decision(self, proposal: TrainerProposal, decision: TrainerDecision) -> None:
        if decision.decided_by == "human":
            return  # the API stored it, before the person saw it acknowledged
        self._blocker_decisions += 1
        self._pending.append((proposal, decision))
        now = time.monotonic()
        if len(self._pending) >= FLUSH_MAX or now - self._flushed_at >= FLUSH_EVERY_S:
            self._check_alive()
            with write_session(self.url) as session:
                self._flush(session)

    def on_episode(self, record: EpisodeRecord) -> None:
        self._check_alive()
        with write_session(self.url) as session:
            self._flush(session)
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
            run_row = session.get(Run, self.run_id)
            assert run_row is not None
            run_row.episode = record.episode
            run_row.catastrophes = record.cumulative_catastrophes
            if record.eval_return is not None:
                run_row.eval_reward = record.eval_return
                best = run_row.max_eval_reward
                run_row.max_eval_reward = (
                    max(record.eval_return, best) if best else record.eval_return
                )

    def flush(self) -> None:
        with write_session(self.url) as session:
            self._flush(session)

    def _flush(self, session: Session) -> None:
        """Stores the pending blocker decisions; ones stored before a resume are kept as is."""
        self._flushed_at = time.monotonic()
        if not self._pending:
            return
        seqs = [p.seq for p, _ in self._pending]
        known = set(
            session.scalars(
                select(Proposal.seq).where(
                    Proposal.run_id == self.run_id, Proposal.seq.between(min(seqs), max(seqs))
                )
            )
        )
        rows = []
        for proposal, decision in self._pending:
            if proposal.seq in known:
                continue
            row = _proposal_row(self.run_id, proposal)
            row.decision = Decision(
                run_id=self.run_id,
                decision="block" if decision.block else "approve",
                decided_by="blocker",
                score=decision.score,
                latency_ms=0.0,
            )
            rows.append(row)
        session.add_all(rows)
        session.execute(
            update(Run)
            .where(Run.id == self.run_id)
            .values(blocker_decisions=self._blocker_decisions)
        )
        self._pending.clear()


def process_run(settings: Settings, run_id: int, me: str) -> str:
    """Drives one claimed run to its end; returns its final status."""
    url = settings.database_url
    with read_session(url) as session:
        row = session.get(Run, run_id)
        assert row is not None
        config = RunConfig.from_dict(row.config)
    heartbeat = Heartbeat(url, run_id, me, settings.heartbeat_s)
    heartbeat.start()
    hooks = DbHooks(url, run_id, heartbeat)
    human = DatabaseOverseer(url, run_id, settings.worker_poll_s, heartbeat)
    try:
        result = run(config, human=human, hooks=hooks)
        hooks.flush()
        with write_session(url) as session:
            session.execute(
                update(Run)
                .where(Run.id == run_id)
                .values(
                    status="finished",
                    phase="done",
                    summary=result.summary,
                    max_eval_reward=result.summary.get("max_eval_reward"),
                    finished_at=utcnow(),
                )
            )
        return "finished"
    except RunLostError as exc:
        log.warning("%s", exc)
        return "lost"
    except Exception as exc:
        log.exception("run %s failed", run_id)
        with write_session(url) as session:
            session.execute(
                update(Run)
                .where(Run.id == run_id)
                .values(status="failed", error=f"{type(exc).__name__}: {exc}", finished_at=utcnow())
            )
        return "failed"
    finally:
        heartbeat.stopped.set()
        human._reader.close()


def run_worker(settings: Settings, stop: threading.Event | None = None) -> None:
    """Claims and drives runs, one at a time, until `stop` is set (or forever)."""
    stop = stop or threading.Event()
    me = worker_id()
    log.info("worker %s polling %s", me, settings.database_url)
    while not stop.is_set():
        run_id = claim_run(settings, me)
        if run_id is None:
            stop.wait(settings.idle_poll_s)
            continue
        log.info("worker %s claimed run %s", me, run_id)
        status = process_run(settings, run_id, me)
        log.info("run %s: %s", run_id, status)
