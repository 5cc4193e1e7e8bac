"""After the handover, a run page shows the blocker's latest verdict at a pace a person can
watch (issue 15 item 3): one new frame per `VERDICT_PACE_S` however fast the blocker decides,
the newest one last."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator

import pytest

from app.core.db import upgrade_database
from app.core.notify import notify_run
from app.live.fanout import VERDICT_PACE_S
from tests.app.conftest import release
from tests.support.factories import TOKEN, add_run, add_verdict
from tests.support.servers import LiveServer
from tests.support.streams import StreamReader

VERDICTS = 60
EVERY_S = 0.025
"""The blocker's pace here: 40 verdicts a second (a real one decides faster still)."""


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    live = LiveServer(tmp_path_factory.mktemp("pace"), token=TOKEN)
    upgrade_database(live.db_url)
    live.start_server()
    try:
        yield live
    finally:
        live.stop()
        release(live.db_url)


def shown_ids(reader: StreamReader) -> list[int]:
    found = [re.search(r'data-proposal-id="(\d+)"', data) for _, data in reader.events]
    return [int(m.group(1)) for m in found if m]


def test_the_blockers_verdicts_show_at_a_watchable_pace_newest_last(server: LiveServer) -> None:
    run_id = add_run(server.db_url, status="running", blocker_active=True, phase="pg")
    add_verdict(server.db_url, run_id, 0)
    reader = StreamReader(server.url, TOKEN, run_id, fetch_frames=True)  # a page gets each frame
    reader.start()
    assert reader.opened.wait(30) and reader.status == 200, reader.error
    reader.wait_for(lambda e: "data-proposal-id" in e[1], 30)
    started = time.monotonic()
    for seq in range(1, VERDICTS + 1):
        last = add_verdict(server.db_url, run_id, seq)
        notify_run(server.db_url, run_id)
        time.sleep(EVERY_S)
    took = time.monotonic() - started
    time.sleep(2 * VERDICT_PACE_S)
    shown = shown_ids(reader)[1:]  # after the first state
    reader.close()
    assert shown[-1] == last  # the newest verdict is on screen once the blocker pauses
    assert len(shown) <= took / VERDICT_PACE_S + 2, shown
    assert len(shown) >= 2  # and the page did not freeze meanwhile
    assert reader.frames and set(reader.frames) == {200}
