"""Real server and worker processes on one database, for the tests and the benchmarks."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]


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
        log = self.tmp / "worker.log"
        seen = log.read_bytes().count(b" polling ") if log.exists() else 0
        worker = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "worker"],
            env=self.env(), cwd=REPO, stdout=self._log("worker"), stderr=subprocess.STDOUT,
        )  # fmt: skip
        self.workers.append(worker)
        deadline = time.monotonic() + wait_s
        while log.read_bytes().count(b" polling ") <= seen:
            if worker.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"worker did not start:\n{log.read_text()[-3000:]}")
            time.sleep(0.05)
        return worker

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
