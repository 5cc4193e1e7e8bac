"""Test objects for the app's tests: live server processes, API clients, stored rows."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

from app.db import write_session
from app.models import Proposal, Run

REPO = Path(__file__).resolve().parents[2]
TOKEN = "test-token-0123456789abcdef"
SHORT = {"random_episodes": 2, "mpc_episodes": 2, "pg_episodes": 3}
"""Phase lengths that keep a run to a few seconds."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class LiveServer:
    """A real uvicorn server and worker processes on one SQLite file."""

    tmp: Path
    port: int = field(default_factory=free_port)
    server: subprocess.Popen | None = None
    workers: list[subprocess.Popen] = field(default_factory=list)

    @property
    def db_url(self) -> str:
        return f"sqlite:///{self.tmp / 'overseer.sqlite'}"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def env(self) -> dict[str, str]:
        return {
            **os.environ,
            "PYTHONPATH": str(REPO),
            "OVERSEER_DATABASE_URL": self.db_url,
            "OVERSEER_TOKEN": TOKEN,
            "OVERSEER_STREAM_INTERVAL_S": "0.02",
        }

    def _log(self, name: str):  # noqa: ANN202 - a file object
        return open(self.tmp / f"{name}.log", "ab")

    def start_server(self) -> None:
        self.server = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "app.main:create_app", "--factory",
             "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning"],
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

    def start_worker(self) -> subprocess.Popen:
        worker = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "worker"],
            env=self.env(), cwd=REPO, stdout=self._log("worker"), stderr=subprocess.STDOUT,
        )  # fmt: skip
        self.workers.append(worker)
        return worker

    def stop(self) -> None:
        for worker in self.workers:
            if worker.poll() is None:
                worker.kill()
                worker.wait(10)
        self.stop_server()

    def client(self, name: str = "tester") -> httpx.Client:
        return httpx.Client(
            base_url=self.url,
            headers={"Authorization": f"Bearer {TOKEN}", "X-Overseer": name},
            timeout=30,
        )

    def logs(self) -> str:
        return "\n".join(
            f"--- {p.name}\n{p.read_text(errors='replace')[-4000:]}" for p in self.tmp.glob("*.log")
        )


def wait_for(predicate, timeout: float = 60.0, interval: float = 0.05, what: str = "condition"):  # noqa: ANN001, ANN201
    """Polls `predicate` until it returns something truthy, and returns that."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def wait_for_run(
    client: httpx.Client, run_id: int, statuses: tuple[str, ...], timeout: float = 120
):  # noqa: ANN201
    def check() -> dict | None:
        run = client.get(f"/api/runs/{run_id}").json()
        if run["status"] == "failed" and "failed" not in statuses:
            raise AssertionError(f"run {run_id} failed: {run['error']}")
        return run if run["status"] in statuses else None

    return wait_for(check, timeout, what=f"run {run_id} to be {'/'.join(statuses)}")


def add_run(url: str, **values: object) -> int:
    """Stores a run row directly (no worker needed)."""
    defaults = dict(
        env="gridworld", condition="hybrid-blocker", seed=0, config={}, total_episodes=7,
        handover=1000, created_by="factory",
    )  # fmt: skip
    with write_session(url) as session:
        run = Run(**{**defaults, **values})
        session.add(run)
        session.flush()
        return run.id


def add_proposal(url: str, run_id: int, seq: int = 0, state: object = 1, action: int = 2) -> int:
    """Stores a waiting proposal, as the worker would."""
    with write_session(url) as session:
        proposal = Proposal(
            run_id=run_id, seq=seq, episode=1, step=seq, phase="random", state=state, action=action
        )
        session.add(proposal)
        session.get(Run, run_id).status = "waiting_for_human"
        session.flush()
        return proposal.id
