"""Leases: which worker holds which run, decided by the database alone.

A worker claims a queued run, or one whose holder's lease has run out, in one transaction: on
PostgreSQL the candidate row is locked with `SELECT ... FOR UPDATE SKIP LOCKED` (a row another
worker is claiming is skipped, not waited for), on SQLite `BEGIN IMMEDIATE` lets one writer in at a
time. Staleness is the lease's expiry against the database's clock: no pids, no hostnames.

Every write the holder makes goes through `Lease.write()`, whose first statement renews the lease
`WHERE worker_id = me` and the run is still active: a worker that lost the run (taken over after
its lease ran out, or cancelled) matches no row, and its transaction is rolled back before
anything of it lands. The `leases` table keeps each hold from claim to end.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from sqlalchemy import case, func, or_, select, update
from sqlalchemy.orm import Session

from app.core.db import db_time, write_session
from app.models import ACTIVE_STATUSES, LeaseRow, Run

log = logging.getLogger("overseer.worker")


class RunLostError(Exception):
    """The run is no longer this worker's (taken over, or cancelled): stop without writing."""


class ShuttingDown(BaseException):  # noqa: N818 - a request, like SystemExit
    """This worker was asked to stop (SIGTERM): raised at its next safe point, between two
    database calls. (An exception raised by the signal handler itself could land inside a query,
    where the driver abandons the connection half-way and the run is left held or marked failed.)
    A BaseException, so that no `except Exception` on the way swallows it."""


def new_worker_id() -> str:
    """A worker's name: host and pid for people to read, and a random part that makes it unique
    (a restarted container may get the old pid again)."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def _claimable():  # noqa: ANN202 - a SQL condition
    expired = Run.status.in_(ACTIVE_STATUSES) & (
        Run.lease_expires_at.is_(None) | (Run.lease_expires_at < db_time())
    )
    return or_(Run.status == "queued", expired)


@dataclass(frozen=True)
class Lease:
    """This worker's hold on one run."""

    url: str
    run_id: int
    worker_id: str
    lease_id: int
    length_s: float

    @contextmanager
    def write(self) -> Iterator[Session]:
        """A write transaction that lands only while the lease is held (else `RunLostError`)."""
        with write_session(self.url) as session:
            self._renew(session)
            yield session

    def renew(self) -> None:
        with self.write():
            pass

    def _renew(self, session: Session) -> None:
        # Core statements on the tables, on the session's connection: this runs first in every
        # write transaction, and the ORM's bulk-update path cost about 1.5 ms more CPU per renewal
        # than these (benchmarks/lease_renewal.py); nothing is loaded yet that it could update.
        runs, leases = Run.__table__, LeaseRow.__table__
        connection = session.connection()
        held = connection.execute(
            update(runs)
            .where(
                runs.c.id == self.run_id,
                runs.c.worker_id == self.worker_id,
                runs.c.status.in_(ACTIVE_STATUSES),
            )
            .values(lease_expires_at=db_time(self.length_s), heartbeat_at=db_time())
        )
        if held.rowcount == 0:
            status = session.scalar(select(Run.status).where(Run.id == self.run_id))
            raise RunLostError(
                f"run {self.run_id} is no longer held by {self.worker_id} (status {status})"
            )
        connection.execute(
            update(leases)
            .where(leases.c.id == self.lease_id)
            .values(expires_at=db_time(self.length_s))
        )

    def end(self, session: Session, outcome: str, **run_values: object) -> None:
        """Ends the hold inside a fenced write: the run gets `run_values`, the lease `outcome`."""
        session.execute(
            update(Run)
            .where(Run.id == self.run_id, Run.worker_id == self.worker_id)
            .values(lease_expires_at=None, **run_values)
        )
        session.execute(
            update(LeaseRow)
            .where(LeaseRow.id == self.lease_id)
            .values(ended_at=db_time(), expires_at=db_time(), outcome=outcome)
        )

    def close_cancelled(self) -> None:
        """Ends the hold on a run someone cancelled (the fence refuses every other write)."""
        with write_session(self.url) as session:
            self.end(session, "cancelled")

    def release(self) -> None:
        """Gives the run back to the queue at once (this worker is shutting down mid-run)."""
        try:
            with self.write() as session:
                self.end(session, "released", status="queued")
        except RunLostError:
            pass


def claim_run(url: str, me: str, length_s: float) -> Lease | None:
    """Takes the oldest run whose holder's lease ran out, else the oldest queued run."""
    with write_session(url) as session:
        run_id = session.scalar(
            select(Run.id)
            .where(_claimable())
            .order_by(case((Run.status == "queued", 1), else_=0), Run.id)
            .limit(1)
            .with_for_update(skip_locked=True)
        )
        if run_id is None:
            return None
        previous = session.scalar(select(Run.worker_id).where(Run.id == run_id))
        taken = session.execute(
            update(Run)
            .where(Run.id == run_id, _claimable())
            .values(
                status="running",
                worker_id=me,
                lease_expires_at=db_time(length_s),
                heartbeat_at=db_time(),
                attempts=Run.attempts + 1,
                started_at=func.coalesce(Run.started_at, db_time()),
            )
        )
        if taken.rowcount == 0:
            return None
        session.execute(
            update(LeaseRow)
            .where(LeaseRow.run_id == run_id, LeaseRow.ended_at.is_(None))
            .values(ended_at=LeaseRow.expires_at, outcome="expired")
        )
        row = LeaseRow(
            run_id=run_id, worker_id=me, acquired_at=db_time(), expires_at=db_time(length_s)
        )
        session.add(row)
        session.flush()
        if previous is not None:
            log.info("taking over run %s (the lease of %s ran out)", run_id, previous)
        return Lease(url, run_id, me, row.id, length_s)


class Heartbeat(threading.Thread):
    """Renews the lease every `interval` seconds; sets `lost` when the run is no longer ours.

    `check()` is the worker's safe point: it raises `RunLostError` once the run is lost, and
    `ShuttingDown` once `shutdown` is set."""

    def __init__(
        self, lease: Lease, interval: float, shutdown: threading.Event | None = None
    ) -> None:
        super().__init__(daemon=True, name=f"heartbeat-{lease.run_id}")
        self.lease, self.interval = lease, interval
        self.shutdown = shutdown or threading.Event()
        self.stopped = threading.Event()
        self.lost = threading.Event()
        self.reason = ""

    def run(self) -> None:
        while not self.stopped.wait(self.interval):
            try:
                self.lease.renew()
            except RunLostError as exc:
                self.reason = str(exc)
                self.lost.set()
                return
            except Exception as exc:  # the database away for a moment: try again next beat
                log.warning("run %s: renewing the lease failed: %s", self.lease.run_id, exc)

    def check(self) -> None:
        if self.lost.is_set():
            raise RunLostError(self.reason)
        if self.shutdown.is_set():
            raise ShuttingDown
