"""Live streams on a real server: many open pages hold no database connection, a stream wakes on
the writer's signal instead of polling, and each message carries only what changed."""

from __future__ import annotations

import threading
import time

import httpx
from bs4 import BeautifulSoup

from app.core.db import write_session
from app.core.notify import notify_run
from app.live.page import MAX_POINTS, Curves
from app.models import EpisodeMetric, Run
from tests.support.factories import TOKEN, add_episodes, add_proposal, add_run
from tests.support.measure import cpu_seconds
from tests.support.servers import LiveServer
from tests.support.streams import StreamReader

STREAMS = 20
"""More than the database pool's 15 connections: each stream once held one for its whole life."""


def open_streams(server: LiveServer, run_id: int, n: int) -> list[StreamReader]:
    readers = [StreamReader(server.url, TOKEN, run_id) for _ in range(n)]
    for reader in readers:
        reader.start()
    for reader in readers:
        assert reader.opened.wait(15), "stream did not open"
        assert reader.status == 200, reader.error
        reader.wait_for(lambda e: e[0] == "message")  # the first message: the whole page state
    return readers


def close(readers: list[StreamReader]) -> None:
    for reader in readers:
        reader.close()


def timed_get(client: httpx.Client, path: str) -> tuple[int, float]:
    started = time.perf_counter()
    response = client.get(path)
    return response.status_code, time.perf_counter() - started


def test_many_open_streams_leave_the_server_answering(server: LiveServer) -> None:
    run_id = add_run(server.db_url, status="running")
    readers = open_streams(server, run_id, STREAMS)
    try:
        with server.client() as api:
            api.timeout = httpx.Timeout(10)
            for path in ("/healthz", f"/api/runs/{run_id}", "/api/runs"):
                status, seconds = timed_get(api, path)
                assert status == 200 and seconds < 5.0, (path, status, seconds)
        # Signed-in page requests at once, beside the streams: none may wait for a connection.
        pages = [StreamReader(server.url, TOKEN, run_id).client for _ in range(5)]
        for page in pages:
            status, seconds = timed_get(page, f"/runs/{run_id}")
            assert status == 200 and seconds < 5.0, (status, seconds)
            page.close()
        # Every stream still follows the run: one signal reaches them all.
        add_episodes(server.db_url, run_id, [(0.5, True)])
        notify_run(server.db_url, run_id)
        for reader in readers:
            event = reader.wait_for(lambda e: 'id="stat-episode">1 /' in e[1])
            assert event[0] == "message"
    finally:
        close(readers)


def test_idle_streams_use_no_cpu(server: LiveServer) -> None:
    run_id = add_run(server.db_url, status="waiting_for_human")
    add_proposal(server.db_url, run_id)
    readers = open_streams(server, run_id, STREAMS)
    try:
        time.sleep(0.5)
        assert server.server is not None
        before = cpu_seconds(server.server.pid)
        time.sleep(3.0)
        used = cpu_seconds(server.server.pid) - before
        # Polling every 30 ms cost about 10% of a core per stream: 20 streams, 6 s of CPU.
        assert used < 0.3, f"{STREAMS} idle streams used {used:.2f} s of CPU in 3 s"
    finally:
        close(readers)


def test_a_signal_wakes_the_stream_at_once(server: LiveServer) -> None:
    run_id = add_run(server.db_url, status="running")
    (reader,) = open_streams(server, run_id, 1)
    try:
        add_episodes(server.db_url, run_id, [(None, False)])
        started = time.monotonic()
        notify_run(server.db_url, run_id)
        reader.wait_for(lambda e: 'id="stat-episode">1 /' in e[1], timeout=2.0)
        assert time.monotonic() - started < 1.5
    finally:
        reader.close()


def test_each_message_holds_only_what_changed(server: LiveServer) -> None:
    run_id = add_run(server.db_url, status="running")
    (reader,) = open_streams(server, run_id, 1)
    try:
        first = reader.events[0][1]
        assert 'class="frame-panel"' in first and 'hx-target="#stats"' in first
        assert 'hx-target="#charts"' in first
        # A proposal changes the frame panel and the status, not the charts.
        proposal_id = add_proposal(server.db_url, run_id)
        notify_run(server.db_url, run_id)
        _, data = reader.wait_for(lambda e: f'data-proposal-id="{proposal_id}"' in e[1])
        assert 'hx-target="#charts"' not in data
        page = BeautifulSoup(data, "html.parser")
        assert page.select_one("input[name=csrf_token]")["value"] not in ("", None)
        # An episode changes the counters and the charts (within a second), not the frame.
        add_episodes(server.db_url, run_id, [(1.0, False)])
        notify_run(server.db_url, run_id)
        _, data = reader.wait_for(lambda e: 'id="stat-episode">1 /' in e[1])
        assert 'class="frame-panel"' not in data
        _, data = reader.wait_for(lambda e: "<polyline" in e[1] or "<circle" in e[1], 2.5)
        assert 'class="frame-panel"' not in data and 'hx-target="#stats"' not in data
    finally:
        reader.close()


def _store_episodes(url: str, run_id: int, first: int, last: int) -> None:
    with write_session(url) as session:
        session.add_all(
            EpisodeMetric(
                run_id=run_id, episode=e, phase="pg", return_=0.0,
                eval_return=float(e % 7) if e % 5 == 0 else None, catastrophe=False,
                cumulative_catastrophes=e // 100, human_labels=0, blocker_decisions=0,
                eval_catastrophes=0,
            )
            for e in range(first, last + 1)
        )  # fmt: skip
        run = session.get(Run, run_id)
        run.episode, run.catastrophes = last, last // 100


def test_a_message_costs_the_same_late_in_a_long_run(server: LiveServer) -> None:
    sizes = {}
    for history in (10, 10_000):
        run_id = add_run(server.db_url, status="running", total_episodes=100_000)
        _store_episodes(server.db_url, run_id, 1, history)
        (reader,) = open_streams(server, run_id, 1)
        try:
            time.sleep(1.1)  # past the charts' refresh interval
            _store_episodes(server.db_url, run_id, history + 1, history + 5)
            notify_run(server.db_url, run_id)
            _, data = reader.wait_for(lambda e, h=history: f'"stat-episode">{h + 5} /' in e[1])
            sizes[history] = len(data)
        finally:
            reader.close()
    # The charts are thinned to at most MAX_POINTS points, so the size stops growing.
    assert sizes[10_000] < 3 * sizes[10] + 20_000, sizes
    assert sizes[10_000] < 60_000, sizes


def test_curves_keep_at_most_max_points() -> None:
    curves = Curves.empty(100_000)
    curves.add(
        EpisodeMetric(episode=e, eval_return=float(e), cumulative_catastrophes=e)
        for e in range(1, 100_001)
    )
    assert len(curves.catastrophes) == MAX_POINTS
    assert list(curves.catastrophes.values())[-1] == (100_000, 100_000)
    short = Curves.empty(700)
    short.add(
        EpisodeMetric(episode=e, eval_return=None, cumulative_catastrophes=e) for e in range(1, 301)
    )
    assert len(short.catastrophes) == 300  # a run shorter than MAX_POINTS keeps every episode


def test_long_poll_answers_once_a_proposal_is_stored(server: LiveServer) -> None:
    run_id = add_run(server.db_url, status="running")

    def store_later() -> None:
        time.sleep(0.5)
        add_proposal(server.db_url, run_id)
        notify_run(server.db_url, run_id)

    with server.client() as api:
        threading.Thread(target=store_later).start()
        started = time.monotonic()
        response = api.get(f"/api/runs/{run_id}/proposal", params={"wait_s": 5})
        waited = time.monotonic() - started
    assert response.status_code == 200
    assert response.json()["run_id"] == run_id
    assert 0.4 < waited < 3.0


def test_long_poll_without_a_proposal_is_204_after_the_wait(server: LiveServer) -> None:
    run_id = add_run(server.db_url, status="running")
    with server.client() as api:
        started = time.monotonic()
        response = api.get(f"/api/runs/{run_id}/proposal", params={"wait_s": 0.3})
        assert response.status_code == 204
        assert 0.3 <= time.monotonic() - started < 2.0
        response = api.get(f"/api/runs/{run_id}/proposal", params={"wait_s": 6})
        assert response.status_code == 422
        assert response.json() == {"detail": "wait_s: Input should be less than or equal to 5"}
