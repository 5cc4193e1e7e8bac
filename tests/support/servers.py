"""Real server and worker processes on one database, clients of a run page's live stream, and
studies of several runs overseen at once, for the tests and the benchmarks."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]


def percentiles(samples_ms: list[float], target_ms: float | None = None) -> dict[str, float]:
    """Count, p50 and p99 of latencies in milliseconds (and p99 over `target_ms`, if given)."""
    import numpy as np

    a = np.asarray(samples_ms)
    summary = {
        "n": int(a.size),
        "p50_ms": round(float(np.percentile(a, 50)), 2),
        "p99_ms": round(float(np.percentile(a, 99)), 2),
    }
    if target_ms is not None:
        summary["p99_over_target"] = round(summary["p99_ms"] / target_ms, 3)
    return summary


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class LiveServer:
    """A real uvicorn server and worker processes on one database (logs in `tmp`)."""

    tmp: Path
    token: str = "local-token-0123456789abcdef"
    database_url: str | None = None
    """SQLAlchemy URL; a SQLite file under `tmp` when None."""
    stream_interval_s: float = 0.03
    lease_s: float = 5.0
    """Short, so a killed worker's run is taken over within seconds."""
    port: int = field(default_factory=free_port)
    server: subprocess.Popen | None = None
    workers: list[subprocess.Popen] = field(default_factory=list)
    _tokens: dict[str, str] = field(default_factory=dict)

    @property
    def db_url(self) -> str:
        return self.database_url or f"sqlite:///{self.tmp / 'overseer.sqlite'}"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def env(self) -> dict[str, str]:
        return {
            **os.environ,
            "PYTHONPATH": str(REPO),
            "OVERSEER_DATABASE_URL": self.db_url,
            "OVERSEER_TOKEN": self.token,
            "OVERSEER_STREAM_INTERVAL_S": str(self.stream_interval_s),
            "OVERSEER_LEASE_S": str(self.lease_s),
            "OVERSEER_HEARTBEAT_S": str(self.lease_s / 10),
        }

    def _log(self, name: str):  # noqa: ANN202 - a file object
        return open(self.tmp / f"{name}.log", "ab")

    def start_server(self) -> None:
        self.server = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "app.main:create_app", "--factory",
             "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning",
             "--timeout-graceful-shutdown", "1"],
            env=self.env(), cwd=REPO, stdout=self._log("server"), stderr=subprocess.STDOUT,
        )  # fmt: skip
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                time.sleep(0.1)
        raise RuntimeError(f"server did not start; see {self.tmp / 'server.log'}")

    def stop_server(self) -> None:
        if self.server is not None:
            self.server.terminate()
            self.server.wait(10)
            self.server = None

    def start_worker(self, wait_s: float = 120.0) -> subprocess.Popen:
        """Starts a worker and returns once it polls the database (imports take a while when the
        machine is loaded), so a test's timeouts measure the run, not the start-up."""
        return self.start_workers(1, wait_s)[0]

    def start_workers(self, n: int, wait_s: float | None = 120.0) -> list[subprocess.Popen]:
        """Starts `n` workers at once and returns once every one polls the database (at once
        when `wait_s` is None)."""
        log = self.tmp / "worker.log"
        seen = log.read_bytes().count(b" polling ") if log.exists() else 0
        started = [
            subprocess.Popen(
                [sys.executable, "-m", "app.cli", "worker"],
                env=self.env(),
                cwd=REPO,
                stdout=self._log("worker"),
                stderr=subprocess.STDOUT,
            )  # fmt: skip
            for _ in range(n)
        ]
        self.workers.extend(started)
        if wait_s is None:
            return started
        deadline = time.monotonic() + wait_s
        while log.read_bytes().count(b" polling ") < seen + n:
            if any(w.poll() is not None for w in started) or time.monotonic() > deadline:
                raise RuntimeError(f"a worker did not start:\n{log.read_text()[-3000:]}")
            time.sleep(0.05)
        return started

    def stop(self) -> None:
        for worker in self.workers:
            if worker.poll() is None:
                worker.kill()
                worker.wait(10)
        self.stop_server()

    def client(self, name: str = "admin") -> httpx.Client:
        """An API client signed in as the admin, or as the overseer `name` (made on first use)."""
        return httpx.Client(
            base_url=self.url,
            headers={"Authorization": f"Bearer {self.token_of(name)}"},
            timeout=30,
        )

    def token_of(self, name: str) -> str:
        """The admin's token, or the overseer `name`'s (the account is made on first use)."""
        if name == "admin":
            return self.token
        if name not in self._tokens:
            made = httpx.post(
                f"{self.url}/api/overseers",
                json={"name": name},
                headers={"Authorization": f"Bearer {self.token}"},
                timeout=30,
            )
            made.raise_for_status()
            self._tokens[name] = made.json()["token"]
        return self._tokens[name]

    def logs(self) -> str:
        return "\n".join(
            f"--- {p.name}\n{p.read_text(errors='replace')[-4000:]}" for p in self.tmp.glob("*.log")
        )


def oversee(
    url: str, token: str, run_id: int, shared: dict[int, list[int]] | None = None
) -> tuple[list[int], list[float]]:
    """One scripted person on one run: the proposal ids their decisions were acknowledged for,
    and when each proposal became visible to them. `shared` sees the ids as they come."""
    from app.worker.replay import replay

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
        from sqlalchemy import func, select

        from app.core.db import read_session
        from app.models import DecisionRow, LeaseRow, ProposalRow, Run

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
        }


def signed_in_client(url: str, token: str, name: str = "watcher") -> httpx.Client:
    client = httpx.Client(base_url=url, timeout=httpx.Timeout(30, read=None))
    response = client.post("/signin", data={"token": token, "name": name, "next": "/runs"})
    assert response.status_code == 303, response.text
    return client


class StreamReader(threading.Thread):
    """Reads `/runs/{id}/stream` into `events` ((event name, data) pairs) until closed."""

    def __init__(self, url: str, token: str, run_id: int) -> None:
        super().__init__(daemon=True)
        self.client = signed_in_client(url, token)
        self.run_id = run_id
        self.events: list[tuple[str, str]] = []
        self.status: int | None = None
        self.opened = threading.Event()
        self.error: BaseException | None = None
        self.bytes = 0

    def run(self) -> None:
        try:
            with self.client.stream("GET", f"/runs/{self.run_id}/stream") as response:
                self.status = response.status_code
                self.opened.set()
                name, data = "message", []
                for line in response.iter_lines():
                    self.bytes += len(line) + 1
                    if line == "":
                        if data:
                            self.events.append((name, "\n".join(data)))
                        name, data = "message", []
                    elif line.startswith("event:"):
                        name = line[6:].strip()
                    elif line.startswith("data:"):
                        data.append(line[5:].removeprefix(" "))
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
            self.opened.set()

    def close(self) -> None:
        self.client.close()

    def wait_for(self, predicate, timeout: float = 10.0) -> tuple[str, str]:  # noqa: ANN001
        """The first event since now... or before, matching `predicate`; fails after `timeout`."""
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            for event in self.events[seen:]:
                if predicate(event):
                    return event
            seen = len(self.events)
            time.sleep(0.02)
        raise AssertionError(f"no matching event in {timeout} s; got {self.events[-3:]}")


def cpu_seconds(pid: int) -> float:
    """User plus system CPU time of a process, from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
