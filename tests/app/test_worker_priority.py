"""A worker's CPU priority follows who waits on its work (`app.worker.priority`), in a real worker
process: a run a person oversees goes at the server's priority while the person may be asked; once
nobody will be (the paper's handover passed), the run's thread drops to `BACKGROUND_NICE`, and
the next run starts at the server's priority again. An oracle's run drops at once.

Read from /proc, so Linux only; SQLite only: the priority is the worker's, not the database's.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from conftest import fresh_database

from app.models import ORACLE
from app.worker.priority import BACKGROUND_NICE
from app.worker.replay import replay
from tests.support.factories import TOKEN, add_run, serve_live, wait_for, wait_for_run
from tests.support.servers import LiveServer
from trainer.settings import RunConfig

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="per-thread nice values: Linux")

LONG_AFTER_THE_HANDOVER = {
    "env": "gridworld", "condition": "pg-blocker", "seed": 0, "handover": 3,
    "random_episodes": 0, "mpc_episodes": 0, "pg_episodes": 400,
}  # fmt: skip
"""Three labels, then hundreds of episodes nobody waits on."""


def thread_nices(pid: int) -> dict[int, int]:
    """Each thread of process `pid`: its nice value (/proc/PID/task/TID/stat, field 19)."""
    nices = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            stat = (task / "stat").read_text()
        except FileNotFoundError:  # the thread ended meanwhile
            continue
        after_name = stat[stat.rindex(")") + 2 :].split()  # from field 3 (the state) on
        nices[int(task.name)] = int(after_name[19 - 3])
    return nices


def asked_of_a_person(client: httpx.Client, run_id: int) -> None:
    """Returns once the run has a proposal waiting for a person."""
    wait_for(
        lambda: client.get(f"/api/runs/{run_id}/proposal", params={"wait_s": 5}).status_code == 200,
        60,
        what=f"run {run_id}'s first proposal",
    )


@pytest.fixture
def live(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[LiveServer]:
    yield from serve_live(tmp_path, fresh_database(request, "sqlite", tmp_path))


def test_a_persons_run_keeps_the_servers_priority_until_nobody_will_be_asked(
    live: LiveServer,
) -> None:
    worker = live.workers[0].pid
    with live.client() as client:
        run_id = client.post("/api/runs", json=LONG_AFTER_THE_HANDOVER).json()["id"]
        asked_of_a_person(client, run_id)
        # The person is asked: the worker's every thread at the server's priority.
        assert set(thread_nices(worker).values()) == {0}
        assert set(thread_nices(live.server.pid).values()) == {0}

        assert replay(live.url, TOKEN, run_id) == 3
        lowered = wait_for(
            lambda: {t for t, n in thread_nices(worker).items() if n == BACKGROUND_NICE},
            30,
            what="the run's thread to lower itself after the handover",
        )
        assert client.get(f"/api/runs/{run_id}").json()["status"] == "running"
        assert worker not in lowered  # the main thread (its id is the pid) keeps priority 0
        client.post(f"/api/runs/{run_id}/cancel")
        wait_for_run(client, run_id, ("cancelled",))

        # The next run a person oversees starts at the server's priority again.
        second = client.post("/api/runs", json={**LONG_AFTER_THE_HANDOVER, "seed": 1}).json()
        asked_of_a_person(client, second["id"])
        assert set(thread_nices(worker).values()) == {0}
        client.post(f"/api/runs/{second['id']}/cancel")
        wait_for_run(client, second["id"], ("cancelled",))

    # An oracle's run (a sweep's) has nobody waiting on it from the start.
    config = RunConfig.from_dict({**LONG_AFTER_THE_HANDOVER, "seed": 2})
    oracle = add_run(
        live.db_url, config=config.to_dict(), total_episodes=config.total_episodes(),
        handover=config.handover, person=ORACLE,
    )  # fmt: skip
    with live.client() as client:
        wait_for_run(client, oracle, ("running",))
        wait_for(
            lambda: BACKGROUND_NICE in thread_nices(worker).values(), 30, what="the oracle's run"
        )
        client.post(f"/api/runs/{oracle}/cancel")
