"""`overseer serve` as a real process stops on SIGTERM within seconds, whatever pages are open:
the streams end and its worker hands its run back to the queue."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import select

from app.core.db import read_session
from app.models import LeaseRow, Run
from tests.app.conftest import release
from tests.support.factories import SHORT, TOKEN, wait_for, wait_for_run
from tests.support.servers import REPO, free_port, kill_group
from tests.support.streams import StreamReader

STOP_WITHIN_S = 5.0
"""The issue's bound: SIGTERM to exit, with any number of pages open."""
PAGES = 8


class Serve:
    """`overseer serve` on a SQLite file, in its own process group."""

    def __init__(self, tmp: Path) -> None:
        self.db_url = f"sqlite:///{tmp / 'overseer.sqlite'}"
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("OVERSEER_")}
        env |= {"PYTHONPATH": str(REPO), "OVERSEER_DATABASE_URL": self.db_url,
                "OVERSEER_TOKEN": TOKEN}  # fmt: skip
        self.log = tmp / "serve.log"
        with open(self.log, "wb") as out:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "app.cli", "serve", "--port", str(self.port)],
                cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip

    def client(self) -> httpx.Client:
        return httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30
        )

    def healthy(self) -> bool:
        assert self.process.poll() is None, self.log.read_text()
        try:
            return httpx.get(f"{self.url}/healthz", timeout=2).status_code == 200
        except httpx.TransportError:
            return False


@pytest.fixture
def serve(tmp_path: Path) -> Iterator[Serve]:
    serving = Serve(tmp_path)
    try:
        wait_for(serving.healthy, 120, 0.1, "overseer serve to answer")
        yield serving
    finally:
        kill_group(serving.process, grace_s=None)
        release(serving.db_url)


@pytest.mark.slow
def test_sigterm_with_open_pages_stops_serve_and_hands_the_run_back(serve: Serve) -> None:
    with serve.client() as api:
        made = api.post(
            "/api/runs",
            json={"env": "gridworld", "condition": "hybrid-blocker", "seed": 0, **SHORT},
        )
        assert made.status_code == 201, made.text
        run_id = made.json()["id"]
        wait_for_run(api, run_id, ("waiting_for_human",))
    readers = [StreamReader(serve.url, TOKEN, run_id) for _ in range(PAGES)]
    for reader in readers:
        reader.start()
    for reader in readers:
        assert reader.opened.wait(30) and reader.status == 200, reader.error
        reader.wait_for(lambda e: e[0] == "message", 30)

    started = time.monotonic()
    os.kill(serve.process.pid, signal.SIGTERM)
    try:
        serve.process.wait(timeout=STOP_WITHIN_S + 10)
    except subprocess.TimeoutExpired:
        pass
    took = time.monotonic() - started
    assert took < STOP_WITHIN_S, f"serve took {took:.1f} s to stop:\n{serve.log.read_text()}"
    for reader in readers:
        reader.join(timeout=5)
        assert not reader.is_alive(), "a stream outlived the server"
        reader.close()

    with read_session(serve.db_url) as db:
        run = db.get(Run, run_id)
        assert run is not None
        assert (run.status, run.lease_expires_at) == ("queued", None)
        outcomes = db.scalars(select(LeaseRow.outcome).where(LeaseRow.run_id == run_id)).all()
    assert outcomes == ["released"]
