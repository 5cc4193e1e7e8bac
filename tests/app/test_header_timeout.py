"""A connection that does not send a whole request head in time is closed (issue 16 item 8):
50 idle and 50 half-sent connections stayed open 70 s+ on uvicorn 0.58, which has no header
timeout. Against a real `overseer serve` with raw sockets."""

from __future__ import annotations

import os
import selectors
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.app.conftest import release
from tests.support.factories import TOKEN, wait_for
from tests.support.servers import REPO, free_port, kill_group

HEAD_TIMEOUT_S = 2.0
SLACK_S = 3.0
"""What "within a few seconds" allows past the timeout on a loaded machine."""
EACH = 50
HALF_HEAD = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nUser-Agent: half"  # no end of headers


@pytest.fixture(scope="module")
def serve(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[int, Path]]:
    """`overseer serve --no-worker` with a 2 s header timeout: its port and its log."""
    tmp = tmp_path_factory.mktemp("head-timeout")
    db_url, port = f"sqlite:///{tmp / 'overseer.sqlite'}", free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("OVERSEER_")}
    env |= {"PYTHONPATH": str(REPO), "OVERSEER_DATABASE_URL": db_url, "OVERSEER_TOKEN": TOKEN,
            "OVERSEER_HEADER_TIMEOUT_S": str(HEAD_TIMEOUT_S)}  # fmt: skip
    log = tmp / "serve.log"
    with open(log, "wb") as out:
        process = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--no-worker", "--port", str(port)],
            cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip

    def healthy() -> bool:
        assert process.poll() is None, log.read_text()
        try:
            return httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2).status_code == 200
        except httpx.TransportError:
            return False

    try:
        wait_for(healthy, 120, 0.1, "overseer serve to answer")
        yield port, log
    finally:
        kill_group(process, grace_s=None)
        release(db_url)


def closed_after(sockets: list[socket.socket], opened: float, wait_s: float) -> list[float]:
    """Seconds from `opened` until the server closed each socket (inf: still open at `wait_s`)."""
    closed = [float("inf")] * len(sockets)
    with selectors.DefaultSelector() as selector:
        for i, sock in enumerate(sockets):
            selector.register(sock, selectors.EVENT_READ, i)
        deadline = opened + wait_s
        while selector.get_map() and (left := deadline - time.monotonic()) > 0:
            for key, _ in selector.select(left):
                try:
                    data = key.fileobj.recv(4096)  # type: ignore[union-attr]
                except ConnectionResetError:
                    data = b""
                if not data:
                    closed[key.data] = time.monotonic() - opened
                    selector.unregister(key.fileobj)
    return closed


def read_response(sock: socket.socket) -> bytes:
    """One whole response (head and `Content-Length` body) read off the socket."""
    data = b""
    while b"\r\n\r\n" not in data:
        data += sock.recv(4096)
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(
        int(line.split(b":")[1]) for line in head.split(b"\r\n")
        if line.lower().startswith(b"content-length:")
    )  # fmt: skip
    while len(body) < length:
        body += sock.recv(4096)
    return data


def connect(port: int) -> socket.socket:
    return socket.create_connection(("127.0.0.1", port), timeout=10)


def test_idle_and_half_sent_connections_are_closed_within_seconds(
    serve: tuple[int, Path],
) -> None:
    port, _ = serve
    opened = time.monotonic()
    idle = [connect(port) for _ in range(EACH)]
    half = [connect(port) for _ in range(EACH)]
    for sock in half:
        sock.sendall(HALF_HEAD)
    try:
        closed = closed_after(idle + half, opened, HEAD_TIMEOUT_S + SLACK_S + 10)
    finally:
        for sock in idle + half:
            sock.close()
    assert max(closed) <= HEAD_TIMEOUT_S + SLACK_S, sorted(closed)[-5:]
    assert min(closed) >= HEAD_TIMEOUT_S - 0.1  # the timeout's, not an error's


def test_a_head_trickled_in_is_closed_when_its_time_is_up(serve: tuple[int, Path]) -> None:
    """Bytes that keep coming do not reset the clock (uvicorn's keep-alive timer they do)."""
    port, _ = serve
    sock = connect(port)
    opened = time.monotonic()
    sock.settimeout(0.25)
    try:
        for byte in HALF_HEAD * 4:
            try:
                sock.sendall(bytes([byte]))
                if sock.recv(4096) == b"":
                    break
            except TimeoutError:
                continue
            except (BrokenPipeError, ConnectionResetError):
                break
        took = time.monotonic() - opened
    finally:
        sock.close()
    assert HEAD_TIMEOUT_S - 0.1 <= took <= HEAD_TIMEOUT_S + SLACK_S


def test_a_request_sent_in_time_is_answered_and_kept_alive(serve: tuple[int, Path]) -> None:
    port, _ = serve
    sock = connect(port)
    try:
        for _ in range(2):  # the second on the same connection: the timer was re-armed, not fired
            sock.sendall(HALF_HEAD + b"\r\n\r\n")
            assert read_response(sock).startswith(b"HTTP/1.1 200 OK\r\n")
            time.sleep(HEAD_TIMEOUT_S / 2)
        opened = time.monotonic()
        assert closed_after([sock], opened, HEAD_TIMEOUT_S + SLACK_S + 10)[0] <= (
            HEAD_TIMEOUT_S + SLACK_S
        )  # then idle again: closed in time as well
    finally:
        sock.close()
