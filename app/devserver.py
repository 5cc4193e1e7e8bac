"""Real server and worker processes on one SQLite file, and clients of a run page's live stream,
for the tests and the benchmarks."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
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
    """A real uvicorn server and worker processes on one SQLite file (logs in `tmp`)."""

    tmp: Path
    token: str = "local-token-0123456789abcdef"
    stream_interval_s: float = 0.03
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
            "OVERSEER_TOKEN": self.token,
            "OVERSEER_STREAM_INTERVAL_S": str(self.stream_interval_s),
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

    def client(self, name: str = "tester") -> httpx.Client:
        return httpx.Client(
            base_url=self.url,
            headers={"Authorization": f"Bearer {self.token}", "X-Overseer": name},
            timeout=30,
        )

    def logs(self) -> str:
        return "\n".join(
            f"--- {p.name}\n{p.read_text(errors='replace')[-4000:]}" for p in self.tmp.glob("*.log")
        )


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
