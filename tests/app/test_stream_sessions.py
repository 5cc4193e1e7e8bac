"""On a real server, an open stream ends within seconds of its session's end, however it ended
(issue 16 item 5: sign-out, revocation and expiry each left the stream sending)."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
from bs4 import BeautifulSoup

from app.live.sessions import CHECK_S
from app.services.accounts import revoke_overseer
from tests.support.factories import TOKEN, add_run
from tests.support.servers import LiveServer
from tests.support.streams import StreamReader

TTL_S = 8.0
ENDS_WITHIN_S = CHECK_S + 3.0
"""A check every CHECK_S, and slack for a loaded machine."""


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A real server, no worker, whose sessions last TTL_S."""
    tmp = tmp_path_factory.mktemp("sessions")
    live = LiveServer(tmp, token=TOKEN)
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("OVERSEER_SESSION_TTL_S", str(TTL_S))
        from app.core.db import upgrade_database

        upgrade_database(live.db_url)
        live.start_server()
    try:
        yield live
    finally:
        live.stop()


def open_stream(server: LiveServer, token: str) -> StreamReader:
    reader = StreamReader(server.url, token, add_run(server.db_url, status="running"))
    reader.start()
    assert reader.opened.wait(30) and reader.status == 200, reader.error
    reader.wait_for(lambda e: e[0] == "message", 30)
    return reader


def ended_within(reader: StreamReader, seconds: float) -> float:
    started = time.monotonic()
    reader.join(timeout=seconds + 10)
    took = time.monotonic() - started
    assert not reader.is_alive(), "the stream is still open"
    assert [name for name, _ in reader.events[-2:]] == ["signed-out", "done"]
    return took


def test_sign_out_ends_the_open_stream(server: LiveServer) -> None:
    reader = open_stream(server, TOKEN)
    page = BeautifulSoup(reader.client.get("/runs").text, "html.parser")
    csrf = page.select_one("input[name=csrf_token]")["value"]
    assert reader.client.post("/signout", data={"csrf_token": csrf}).status_code == 303
    assert ended_within(reader, ENDS_WITHIN_S) < ENDS_WITHIN_S


def test_revoking_the_account_ends_its_open_stream(server: LiveServer) -> None:
    reader = open_stream(server, server.token_of("ada"))
    revoke_overseer(server.db_url, "ada")
    assert ended_within(reader, ENDS_WITHIN_S) < ENDS_WITHIN_S


def test_expiry_ends_the_open_stream(server: LiveServer) -> None:
    started = time.monotonic()
    reader = open_stream(server, TOKEN)
    left = TTL_S - (time.monotonic() - started)
    assert ended_within(reader, left + ENDS_WITHIN_S) < left + ENDS_WITHIN_S
