"""The live-server tooling the other tests stand on: a start fails at once when its process exits,
and a start that fails leaves nothing running."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from tests.support.factories import TOKEN
from tests.support.servers import LiveServer, StartError


def test_a_server_that_exits_fails_its_start_at_once_with_its_log(tmp_path: Path) -> None:
    with socket.socket() as taken:  # uvicorn cannot bind the port, and exits
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        server = LiveServer(tmp_path, token=TOKEN, port=taken.getsockname()[1])
        started = time.monotonic()
        with pytest.raises(
            StartError, match=r"(?s)the server exited \(3\):.*address already in use"
        ):
            server.start_server(wait_s=600)
    assert time.monotonic() - started < 60  # the exit, not the 600 s deadline, ended the wait
    assert server.server is None


def test_a_start_that_times_out_kills_the_server(tmp_path: Path) -> None:
    server = LiveServer(tmp_path, token=TOKEN)
    spawned = []
    spawn = server._spawn
    server._spawn = lambda *args: spawned.append(spawn(*args)) or spawned[-1]  # type: ignore[method-assign]
    with pytest.raises(StartError, match="the server did not answer in 0 s"):
        server.start_server(wait_s=0)
    assert server.server is None
    assert spawned[0].poll() is not None  # killed, not left running


def test_a_worker_that_exits_fails_its_start_and_is_forgotten(tmp_path: Path) -> None:
    server = LiveServer(
        tmp_path, token=TOKEN, database_url="sqlite:////nonexistent/overseer.sqlite"
    )
    with pytest.raises(StartError, match=r"a worker exited \(\d+\)"):
        server.start_workers(2, wait_s=600)
    assert server.workers == []
