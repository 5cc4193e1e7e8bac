"""The database tables (SQLAlchemy 2 ORM). Request and response shapes live in `app.schemas`.

A table whose concept also lives elsewhere is named as a row: `ProposalRow` and `DecisionRow` store
the trainer's `Proposal` and `Decision`, `LeaseRow` one hold of the worker's `Lease`
(`app.core.lease`); `Account` is a person's login (the trainer's `Overseer` is who decides). The
table names are unchanged.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    LargeBinary,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    select,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, object_session, relationship

RUN_STATUSES = (
    "queued", "running", "waiting_for_human", "training_blocker", "finished", "failed", "cancelled",
)  # fmt: skip
ACTIVE_STATUSES = ("running", "waiting_for_human", "training_blocker")
"""A worker holds the run (its lease may have expired: then any worker may reclaim it)."""
ROLES = ("admin", "overseer")
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9 ._@-]{0,63}")
"""What an account's name may be (`app.services.accounts.check_name`)."""
NAME_RULE = (
    "1-64 characters: letters, digits, space, '.', '_', '@', '-', starting with a letter or digit"
)
"""An admin starts and cancels runs and manages overseers, and does all an overseer does: decide."""
PHASES = ("random", "mpc", "pg", "done")
PERSONS = ("browser", "oracle")
"""Who answers a run's proposals (`Run.person`): a person in the browser, or the oracle (the
scripted person of headless runs, for a sweep on the fleet: `app.services.sweeps`)."""
ORACLE = "oracle"
"""The name on the oracle's decisions, where a person's name would be."""


def utcnow() -> datetime:
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC datetime on every backend (SQLite keeps no zone, so add it back)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: object) -> datetime | None:
        if value is not None and value.tzinfo is None:
            raise ValueError("store timezone-aware datetimes (use app.models.utcnow())")
        return None if value is None else value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: object) -> datetime | None:
        if value is None or value.tzinfo is not None:
            return value
        return value.replace(tzinfo=UTC)


Int64 = BigInteger().with_variant(Integer, "sqlite")
"""A 64-bit integer (SQLite's INTEGER PRIMARY KEY is 64-bit already, and only that spelling is its
rowid)."""


class Base(DeclarativeBase):
    pass


def run_key() -> Mapped[int]:
    """The run a row belongs to (deleted with it)."""
    return mapped_column(Int64, ForeignKey("runs.id", ondelete="CASCADE"), index=True)


class Run(Base):
    """One training run: its config, where it stands, and which worker drives it."""

    __tablename__ = "runs"

    id: Mapped[int] = mapped_column(Int64, primary_key=True)
    env: Mapped[str] = mapped_column(String(200))
    """A built-in name or a Gymnasium id (`module:Int64`); its kwargs, catastrophe rule and step cap
    are in `config`."""
    condition: Mapped[str] = mapped_column(String(32))
    seed: Mapped[int] = mapped_column(Int64)
    """Up to 2**32 - 1: past PostgreSQL's INTEGER."""
    config: Mapped[dict] = mapped_column(JSON)
    """The trainer's `RunConfig.to_dict()`."""
    status: Mapped[str] = mapped_column(String(32), default="queued", index=True)
    phase: Mapped[str] = mapped_column(String(16), default="random")
    episode: Mapped[int] = mapped_column(Integer, default=0)
    """Episodes completed."""
    total_episodes: Mapped[int] = mapped_column(Integer)
    handover: Mapped[int] = mapped_column(Integer)
    human_labels: Mapped[int] = mapped_column(Integer, default=0)
    blocker_decisions: Mapped[int] = mapped_column(Integer, default=0)
    blocker_active: Mapped[bool] = mapped_column(Boolean, default=False)
    catastrophes: Mapped[int] = mapped_column(Integer, default=0)
    """Training catastrophes so far."""
    eval_catastrophes: Mapped[int] = mapped_column(Integer, default=0)
    """Catastrophes of every evaluation so far (the policy alone, no overseer)."""
    shielded_eval_catastrophes: Mapped[int | None] = mapped_column(Integer, nullable=True)
    """Catastrophes of every shielded evaluation so far (the controller with its blocker, as
    deployed); None where the run does not evaluate shielded (`shielded_eval`)."""
    eval_reward: Mapped[float | None] = mapped_column(Float, nullable=True)
    max_eval_reward: Mapped[float | None] = mapped_column(Float, nullable=True)
    summary: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_by: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    worker_id: Mapped[str | None] = mapped_column(String(128), nullable=True)
    """The worker that holds (or last held) the run: a unique id per worker, never reused."""
    lease_expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    """Until when the holder's lease runs (the database's clock); after it any worker may take
    the run over. Renewed by the holder's heartbeat and by each of its writes."""
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    """How many times a worker has claimed the run (1 + resumes)."""

    cancelled_by: Mapped[str | None] = mapped_column(String(64), nullable=True)
    sweep: Mapped[str | None] = mapped_column(String(64), nullable=True, index=True)
    """The sweep that enqueued the run (`overseer reproduce --database`), by its identity
    (`app.services.sweeps.sweep_name`); None for a run started on its own."""
    person: Mapped[str] = mapped_column(String(16), default="browser", server_default="browser")
    """Who answers its proposals, one of `PERSONS`."""

    proposals: Mapped[list[ProposalRow]] = relationship(back_populates="run")

    @property
    def active_oversight(self) -> bool:
        return (self.config or {}).get("oversight") == "active"

    @property
    def labels_left(self) -> int | None:
        """Active oversight: the labels left of the budget; None under the paper's handover."""
        if not self.active_oversight:
            return None
        return max(int(self.config.get("label_budget", 0)) - self.human_labels, 0)

    @property
    def blocker_in_control(self) -> bool:
        """The blocker decides alone now: the run is live, and no person is asked any more (the
        paper's handover is past, or an active run's budget is spent)."""
        live = self.status in ACTIVE_STATUSES
        return live and self.blocker_active and self.labels_left in (None, 0)


class LeaseRow(Base):
    """One worker's hold on one run, from its claim to its end: the history that shows no run was
    ever held by two workers at once."""

    __tablename__ = "leases"

    id: Mapped[int] = mapped_column(Int64, primary_key=True)
    run_id: Mapped[int] = run_key()
    worker_id: Mapped[str] = mapped_column(String(128))
    acquired_at: Mapped[datetime] = mapped_column(UTCDateTime())
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime())
    """The lease's last renewal plus its length: the holder wrote nothing after it."""
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    outcome: Mapped[str | None] = mapped_column(String(16), nullable=True)
    """finished, failed, cancelled, released (the worker shut down) or expired (taken over)."""


class ProposalRow(Base):
    """An action the agent proposed; `seq` is its index within the run."""

    __tablename__ = "proposals"
    __table_args__ = (UniqueConstraint("run_id", "seq", name="uq_proposals_run_seq"),)

    id: Mapped[int] = mapped_column(Int64, primary_key=True)
    run_id: Mapped[int] = run_key()
    seq: Mapped[int] = mapped_column(Integer)
    episode: Mapped[int] = mapped_column(Integer)
    step: Mapped[int] = mapped_column(Integer)
    phase: Mapped[str] = mapped_column(String(16))
    state: Mapped[Any] = mapped_column(JSON, nullable=True)
    """The env adapter's JSON state (gridworld an int, island `[row, col]`, Minigrid
    `[x, y, direction]`), or None where the env has none to show."""
    action: Mapped[int] = mapped_column(Integer)
    reset_seed: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    """The seed the episode's env was reset with."""
    executed_from: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    """How many of the episode's previous proposal's actions (the row before this one in `seq`)
    come before `executed_tail`."""
    executed_tail: Mapped[list[int]] = mapped_column(
        "executed", JSON, default=list, server_default="[]"
    )
    """The episode's actions executed since its previous proposal (all of them when it has
    none): each action is stored once, not again with every later proposal (a 793-step episode
    stored 339 010 ints that way)."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    asked_because: Mapped[str | None] = mapped_column(String(300), nullable=True)
    """Why the oversight policy asks a person about it (`Proposal.asked_because`): shown beside
    the frame; None for the blocker's proposals and those stored before it was kept."""
    shown_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    """When a person was first shown it waiting (the run page or the API served it); None for
    the blocker's proposals, which no person sees."""

    run: Mapped[Run] = relationship(back_populates="proposals")
    decision: Mapped[DecisionRow | None] = relationship(back_populates="proposal", uselist=False)

    @property
    def executed(self) -> list[int]:
        """The episode's actions executed before this proposal: replayed on an env reset with
        `reset_seed`, they rebuild the proposal's true situation. Put together from the
        episode's rows up to this one (read from this row's session)."""
        if self.executed_from == 0:
            return list(self.executed_tail)
        session = object_session(self)
        assert session is not None, "a proposal's history is read through its session"
        rows = session.execute(
            select(ProposalRow.executed_from, ProposalRow.executed_tail)
            .where(
                ProposalRow.run_id == self.run_id,
                ProposalRow.episode == self.episode,
                ProposalRow.seq < self.seq,
            )
            .order_by(ProposalRow.seq)
        )
        return join_executed([*rows, (self.executed_from, self.executed_tail)])

    @executed.setter
    def executed(self, actions: Sequence[int]) -> None:
        """Stores the whole history on this row (the worker stores only what is new:
        `split_executed`)."""
        self.executed_from, self.executed_tail = 0, [int(a) for a in actions]


def split_executed(before: Sequence[int], executed: Sequence[int]) -> tuple[int, list[int]]:
    """What a proposal stores of `executed` (`executed_from`, `executed_tail`), given the
    episode's previous proposal's `before`: the new actions, or all of them where `before` is
    not where they start."""
    n = len(before)
    if n and list(executed[:n]) == list(before):
        return n, [int(a) for a in executed[n:]]
    return 0, [int(a) for a in executed]


def join_executed(parts: Iterable[tuple[int, Sequence[int]]]) -> list[int]:
    """The whole history of an episode's last proposal from each of its proposals'
    (`executed_from`, `executed_tail`), in `seq` order."""
    whole: list[int] = []
    for start, tail in parts:
        if start > len(whole):
            raise ValueError(
                f"a proposal's history starts at {start}, past the {len(whole)} before"
            )
        whole = whole[:start] + list(tail)
    return whole


class DecisionRow(Base):
    """The verdict on one proposal; at most one per proposal."""

    __tablename__ = "decisions"

    id: Mapped[int] = mapped_column(Int64, primary_key=True)
    proposal_id: Mapped[int] = mapped_column(
        Int64, ForeignKey("proposals.id", ondelete="CASCADE"), unique=True
    )
    run_id: Mapped[int] = run_key()
    decision: Mapped[str] = mapped_column(String(8))
    """`approve` or `block`."""
    decided_by: Mapped[str] = mapped_column(String(8))
    """`human` or `blocker`."""
    overseer: Mapped[str | None] = mapped_column(String(64), nullable=True)
    """The signed-in overseer who decided; None for the blocker."""
    score: Mapped[float | None] = mapped_column(Float, nullable=True)
    latency_ms: Mapped[float] = mapped_column(Float)
    """From the proposal being stored to the decision being stored."""
    decided_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    taken_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    """When the worker took a person's decision to the agent: before it, taking the decision back
    asks the proposal again; after it the action ran (or the block was obeyed), and taking it back
    corrects the label instead. None for the blocker's decisions."""
    corrected_to: Mapped[str | None] = mapped_column(String(8), nullable=True)
    """The label a person corrected this decision to (`approve` or `block`); `decision` stays what
    the agent acted on, so a resumed run replays the same steps."""
    corrected_by: Mapped[str | None] = mapped_column(String(64), nullable=True)
    corrected_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    correction_seq: Mapped[int | None] = mapped_column(Integer, nullable=True)
    """The run's proposal whose decision carried the correction to the blocker's labels (the
    worker sets it): a resumed run applies it at the same point again."""

    proposal: Mapped[ProposalRow] = relationship(back_populates="decision")

    @property
    def label(self) -> str:
        """What the blocker is fitted on: the correction, where there is one."""
        return self.corrected_to or self.decision


class EpisodeMetric(Base):
    """One finished training episode's numbers (the trainer's `EpisodeRecord`)."""

    __tablename__ = "episodes"
    __table_args__ = (UniqueConstraint("run_id", "episode", name="uq_episodes_run_episode"),)

    id: Mapped[int] = mapped_column(Int64, primary_key=True)
    run_id: Mapped[int] = run_key()
    episode: Mapped[int] = mapped_column(Integer)
    phase: Mapped[str] = mapped_column(String(16))
    return_: Mapped[float] = mapped_column("return", Float)
    eval_return: Mapped[float | None] = mapped_column(Float, nullable=True)
    catastrophe: Mapped[bool] = mapped_column(Boolean)
    cumulative_catastrophes: Mapped[int] = mapped_column(Integer)
    human_labels: Mapped[int] = mapped_column(Integer)
    blocker_decisions: Mapped[int] = mapped_column(Integer)
    eval_catastrophes: Mapped[int] = mapped_column(Integer)
    shielded_eval_return: Mapped[float | None] = mapped_column(Float, nullable=True)
    shielded_eval_catastrophes: Mapped[int | None] = mapped_column(Integer, nullable=True)


class Account(Base):
    """A person with their own token; `OVERSEER_TOKEN` is the admin's, and has no row."""

    __tablename__ = "overseers"

    id: Mapped[int] = mapped_column(Int64, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(16), default="overseer")
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    """SHA-256 of the token (the token itself is shown once and never stored)."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)


class OverseerSession(Base):
    """A signed-in overseer's browser session (the cookie holds `id`)."""

    __tablename__ = "sessions"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    overseer: Mapped[str] = mapped_column(String(64))
    csrf_token: Mapped[str] = mapped_column(String(64))
    role: Mapped[str] = mapped_column(String(16), default="overseer", server_default="admin")
    token_fingerprint: Mapped[str] = mapped_column(String(64))
    """A hash of the token it was opened with: a new admin token or a revoked overseer signs the
    session out."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    """The server forgets the session after this (None: a session from before expiry existed,
    treated as expired)."""


class BlockerFit(Base):
    """A blocker a worker fits for an external run (`app.client.OverseenEnv`) on the run's first
    `labels` human labels; its weights go back to the client, which then decides locally."""

    __tablename__ = "blocker_fits"
    __table_args__ = (UniqueConstraint("run_id", "labels", name="uq_blocker_fits_run_labels"),)

    id: Mapped[int] = mapped_column(Int64, primary_key=True)
    run_id: Mapped[int] = run_key()
    labels: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(16), default="queued", index=True)
    """`queued`, `fitting` (a worker holds it), `ready`, or `failed` (the fit raised: its run
    failed with the error)."""
    worker_id: Mapped[str | None] = mapped_column(String(128), nullable=True)
    claimed_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    weights: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    """`torch.save` of the blocker's `state_dict` and `n_positive` (`app.services.external`)."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
