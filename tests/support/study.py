"""Studies of several runs overseen at once: scripted people through the API, on one live server and
N workers, and what the store says afterwards."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

from sqlalchemy import func, select

from app.core.db import read_session
from app.models import DecisionRow, LeaseRow, ProposalRow, Run
from app.worker.replay import replay
from tests.support.servers import LiveServer
from trainer.experiments.runs import RunData


def oversee(
    url: str, token: str, run_id: int, shared: dict[int, list[int]] | None = None
) -> tuple[list[int], list[float]]:
    """One scripted person on one run: the proposal ids their decisions were acknowledged for,
    and when each proposal became visible to them. `shared` sees the ids as they come."""
    acked: list[int] = ({} if shared is None else shared).setdefault(run_id, [])
    seen: list[float] = []

    def decided(proposal_id: int, visible: float, _stored: float) -> None:
        acked.append(proposal_id)
        seen.append(visible)

    replay(url, token, run_id, on_decided=decided)
    return acked, seen


@dataclass
class Study:
    """Several runs overseen at once, each by its own scripted person through the API, on one
    server and N workers; some workers may be killed with -9 on the way. `check()` then reads the
    store: each run finished once, every acknowledged label stored once, no run ever held by two
    workers at once (from the lease history)."""

    server: LiveServer
    run_ids: list[int] = field(default_factory=list)
    acknowledged: dict[int, list[int]] = field(default_factory=dict)
    """Per run, the proposal ids whose decisions the API acknowledged (200)."""
    visible: dict[int, list[float]] = field(default_factory=dict)
    """Per run, when (`time.perf_counter()`) each acknowledged proposal became visible."""
    round_trips_ms: list[float] = field(default_factory=list)
    """Decision k posted -> the run's proposal k+1 visible, over every person."""
    errors: list[str] = field(default_factory=list)
    _threads: list[threading.Thread] = field(default_factory=list)
    _pool: ProcessPoolExecutor | None = None
    _futures: dict[int, Future] = field(default_factory=dict)

    def start(self, runs: list[dict], processes: bool = False) -> None:
        """Queues the runs and sets a person on each: a thread apiece (their labels can be
        counted while they work), or with `processes` a process apiece (no shared interpreter
        lock between the people, for timings; their labels arrive at `wait()`)."""
        with self.server.client() as admin:
            for body in runs:
                created = admin.post("/api/runs", json=body)
                created.raise_for_status()
                self.run_ids.append(created.json()["id"])
        people = [
            (run_id, self.server.token_of(f"person-{i}")) for i, run_id in enumerate(self.run_ids)
        ]
        if processes:
            self._pool = ProcessPoolExecutor(len(people), mp_context=get_context("spawn"))
            for run_id, token in people:
                self._futures[run_id] = self._pool.submit(oversee, self.server.url, token, run_id)
            return
        for run_id, token in people:
            thread = threading.Thread(target=self._oversee, args=(run_id, token))
            thread.start()
            self._threads.append(thread)

    def _oversee(self, run_id: int, token: str) -> None:
        try:
            self._record(run_id, *oversee(self.server.url, token, run_id, self.acknowledged))
        except Exception as exc:  # reported by check(), not lost in a thread
            self.errors.append(f"run {run_id}: {type(exc).__name__}: {exc}")

    def _record(self, run_id: int, acked: list[int], seen: list[float]) -> None:
        self.acknowledged[run_id] = acked
        self.visible[run_id] = seen
        self.round_trips_ms.extend((b - a) * 1000.0 for a, b in zip(seen, seen[1:], strict=False))

    def holders(self) -> dict[int, str]:
        """Run id -> the worker id holding it, for the active runs."""
        with self.server.client() as admin:
            runs = [admin.get(f"/api/runs/{run_id}").json() for run_id in self.run_ids]
        return {
            r["id"]: r["worker_id"]
            for r in runs
            if r["status"] in ("running", "waiting_for_human", "training_blocker")
        }

    def kill_holder_of_a_run(self) -> int | None:
        """Kills (-9) a worker process that holds a run; returns its pid."""
        held = set(self.holders().values())
        for worker in self.server.workers:
            if worker.poll() is None and any(f":{worker.pid}:" in h for h in held if h):
                worker.kill()
                worker.wait(10)
                return worker.pid
        return None

    def wait(self, timeout_s: float) -> None:
        """Until every person is done and every run has ended (or `timeout_s` passed)."""
        deadline = time.monotonic() + timeout_s
        for thread in self._threads:
            thread.join(max(0.0, deadline - time.monotonic()))
        for run_id, future in self._futures.items():
            try:
                self._record(run_id, *future.result(max(0.0, deadline - time.monotonic())))
            except Exception as exc:
                self.errors.append(f"run {run_id}: {type(exc).__name__}: {exc}")
        if self._pool is not None:
            self._pool.shutdown()
        with self.server.client() as admin:
            while time.monotonic() < deadline:
                statuses = {admin.get(f"/api/runs/{i}").json()["status"] for i in self.run_ids}
                if statuses <= {"finished", "failed", "cancelled"}:
                    return
                time.sleep(0.2)

    def check(self) -> dict[str, object]:
        with read_session(self.server.db_url) as session:
            runs = session.scalars(select(Run).where(Run.id.in_(self.run_ids))).all()
            finishes = dict(
                session.execute(
                    select(LeaseRow.run_id, func.count())
                    .where(LeaseRow.run_id.in_(self.run_ids), LeaseRow.outcome == "finished")
                    .group_by(LeaseRow.run_id)
                ).all()
            )
            leases = session.scalars(
                select(LeaseRow).where(LeaseRow.run_id.in_(self.run_ids)).order_by(LeaseRow.id)
            ).all()
            stored = set(
                session.scalars(
                    select(ProposalRow.id)
                    .join(DecisionRow, DecisionRow.proposal_id == ProposalRow.id)
                    .where(ProposalRow.run_id.in_(self.run_ids), DecisionRow.decided_by == "human")
                )
            )
            human = session.scalar(
                select(func.sum(Run.human_labels)).where(Run.id.in_(self.run_ids))
            )
        overlaps = []
        by_run: dict[int, list] = {}
        for lease in leases:
            by_run.setdefault(lease.run_id, []).append(lease)
        for run_id, held in by_run.items():
            for before, after in zip(held, held[1:], strict=False):
                end = before.ended_at or before.expires_at
                if end > after.acquired_at:
                    overlaps.append((run_id, before.worker_id, after.worker_id))
        acked = [p for ids in self.acknowledged.values() for p in ids]
        return {
            "runs": len(runs),
            "finished": sum(r.status == "finished" for r in runs),
            "finished_exactly_once": sum(finishes.get(r.id) == 1 for r in runs),
            "takeovers": sum(r.attempts - 1 for r in runs),
            "labels_acknowledged": len(acked),
            "labels_lost": len(set(acked) - stored),
            "labels_duplicated": len(acked) - len(set(acked)),
            "human_labels_stored": len(stored),
            "human_labels_counted": int(human or 0),
            "leases": len(leases),
            "overlapping_leases": overlaps,
            "errors": self.errors,
            "not_finished": {r.id: (r.status, r.error) for r in runs if r.status != "finished"},
        }


def report_numbers(runs: Iterable[RunData]) -> dict:
    """What a reproduction's report is built from, by (condition, seed), less the wall time."""
    return {
        (run.condition, run.seed): (
            {k: v for k, v in run.summary.items() if k != "wall_seconds"},
            run.episodes.tolist(),
            run.cumulative_catastrophes.tolist(),
            run.eval_episodes.tolist(),
            run.eval_returns.tolist(),
        )  # fmt: skip
        for run in runs
    }


def report_without_wall_time(out: Path) -> str:
    """REPORT.md up to its table of costs (whose wall seconds differ between any two runs)."""
    return (out / "REPORT.md").read_text().split("## Oversight and cost")[0]
