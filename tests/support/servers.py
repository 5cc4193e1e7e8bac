"""Real server and worker processes on one database, for the tests and the benchmarks.

A start waits on the process itself, not on a clock: it returns once the server answers `/healthz`
(a worker: once it polls the database), fails at once with the log when the process exits, and
allows a generous `START_WAIT_S` for a machine too busy to import quickly. Each process leads its
own process group, and whatever a failed start or `stop()` leaves is killed with its group.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import httpx

REPO = Path(__file__).resolve().parents[2]
START_WAIT_S = 120.0
"""How long a start may take before it counts as hung (a loaded 2-core machine once needed more
than the 30 s this used to be; a process that dies is reported at once whatever this says)."""


class StartError(RuntimeError):
    """A server or worker process exited, or hung, before it was ready; the message has its log."""


def _exited(process: subprocess.Popen) -> bool:
    """Whether the child has exited, leaving it unreaped: until it is reaped its pid, which is its
    process group's id, cannot pass to another process."""
    return os.waitid(os.P_PID, process.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None


def kill_group(process: subprocess.Popen, grace_s: float | None = 10.0) -> None:
    """Stops `process` and everything in its process group: SIGTERM and up to `grace_s` for it to
    exit, then SIGKILL to the group (at once when `grace_s` is None), then reaps it.

    A process reaped already (a test's own `kill()` and `wait()`) is left alone: its pid may name
    another process's group by now.
    """
    if process.returncode is not None:
        return
    if grace_s is not None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while not _exited(process) and time.monotonic() < deadline:
            time.sleep(0.05)
    # The leader is alive or a zombie, so the group is still its own: what is left goes at once.
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)
    process.wait()


def _tail(path: Path, chars: int = 4000) -> str:
    return path.read_text(errors="replace")[-chars:] if path.exists() else "(no log)"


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
    settings: dict[str, str] = field(default_factory=dict)
    """More `OVERSEER_*` settings for its processes."""
    repo: Path = REPO
    """The checkout its processes run (another one's `app` with this virtualenv: benchmarks
    compare two commits this way)."""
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
            "PYTHONPATH": str(self.repo),
            "OVERSEER_DATABASE_URL": self.db_url,
            "OVERSEER_TOKEN": self.token,
            "OVERSEER_STREAM_INTERVAL_S": str(self.stream_interval_s),
            "OVERSEER_LEASE_S": str(self.lease_s),
            "OVERSEER_HEARTBEAT_S": str(self.lease_s / 10),
            **self.settings,
        }

    def _log(self, name: str) -> IO[bytes]:
        return open(self.tmp / f"{name}.log", "ab")

    def _spawn(self, command: list[str], log: str) -> subprocess.Popen:
        with self._log(log) as out:
            return subprocess.Popen(
                command, env=self.env(), cwd=self.repo, stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group, killed as one
            )  # fmt: skip

    def start_server(self, wait_s: float = START_WAIT_S) -> None:
        """Starts uvicorn and returns once it answers `/healthz`.

        Raises:
            StartError: it exited first, or did not answer within `wait_s` (it is killed; the
                message holds its log).
        """
        self.server = self._spawn(
            [sys.executable, "-m", "uvicorn", "app.main:create_app", "--factory",
             "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning",
             "--timeout-graceful-shutdown", "1"],
            "server",
        )  # fmt: skip
        try:
            self._wait_healthy(self.server, wait_s)
        except BaseException:
            kill_group(self.server)
            self.server = None
            raise

    def _wait_healthy(self, process: subprocess.Popen, wait_s: float) -> None:
        log = self.tmp / "server.log"
        deadline = time.monotonic() + wait_s
        while True:
            if _exited(process):
                kill_group(process, grace_s=None)  # what it left in its group, then reaped
                raise StartError(f"the server exited ({process.returncode}):\n{_tail(log)}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise StartError(f"the server did not answer in {wait_s:.0f} s:\n{_tail(log)}")
            time.sleep(0.1)

    def stop_server(self) -> None:
        if self.server is not None:
            kill_group(self.server)
            self.server = None

    def start_worker(self, wait_s: float = START_WAIT_S) -> subprocess.Popen:
        """Starts a worker and returns once it polls the database (imports take a while when the
        machine is loaded), so a test's timeouts measure the run, not the start-up."""
        return self.start_workers(1, wait_s)[0]

    def start_workers(self, n: int, wait_s: float | None = START_WAIT_S) -> list[subprocess.Popen]:
        """Starts `n` workers at once and returns once every one polls the database (at once
        when `wait_s` is None).

        Raises:
            StartError: one exited first, or they did not all poll within `wait_s` (the ones
                started are killed; the message holds the log).
        """
        log = self.tmp / "worker.log"
        seen = log.read_bytes().count(b" polling ") if log.exists() else 0
        started = [
            self._spawn([sys.executable, "-m", "app.cli", "worker"], "worker") for _ in range(n)
        ]
        self.workers.extend(started)
        if wait_s is None:
            return started
        deadline = time.monotonic() + wait_s
        try:
            while log.read_bytes().count(b" polling ") < seen + n:
                exited = [w for w in started if _exited(w)]
                if exited:
                    for worker in started:
                        kill_group(worker, grace_s=None)
                    raise StartError(
                        f"a worker exited ({exited[0].returncode}):\n{_tail(log, 3000)}"
                    )
                if time.monotonic() > deadline:
                    raise StartError(f"workers did not poll in {wait_s:.0f} s:\n{_tail(log, 3000)}")
                time.sleep(0.05)
        except BaseException:
            for worker in started:
                kill_group(worker, grace_s=None)
                self.workers.remove(worker)
            raise
        return started

    def stop(self) -> None:
        """Kills the workers and stops the server, each with its process group."""
        for worker in self.workers:
            kill_group(worker, grace_s=None)
        self.workers.clear()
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
