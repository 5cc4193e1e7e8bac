"""A queued run's page says what it waits for (issue 15 item 8): it said "Waiting for a worker"
for the whole of another run."""

from __future__ import annotations

from bs4 import BeautifulSoup
from fastapi.testclient import TestClient

from tests.app.test_pages import sign_in
from tests.support.factories import add_run


def banner(anon: TestClient, run_id: int) -> str:
    page = BeautifulSoup(anon.get(f"/runs/{run_id}").text, "html.parser")
    return page.select_one("#banner").get_text(" ", strip=True)


def test_a_queued_run_says_which_runs_the_workers_are_busy_with(
    anon: TestClient, db_url: str
) -> None:
    sign_in(anon)
    add_run(db_url, status="waiting_for_human", worker_id="host:1:a")
    add_run(db_url, status="queued")
    queued = add_run(db_url, status="queued")
    assert banner(anon, queued) == (
        "Waiting for a worker: 1 worker, busy with run 1; 1 run is queued before it."
    )
    add_run(db_url, status="running", worker_id="host:2:b")
    assert banner(anon, queued) == (
        "Waiting for a worker: 2 workers, busy with runs 1, 4; 1 run is queued before it."
    )


def test_a_queued_run_with_no_worker_busy_says_none_claimed_it(
    anon: TestClient, db_url: str
) -> None:
    sign_in(anon)
    add_run(db_url, status="finished")
    queued = add_run(db_url, status="queued")
    assert banner(anon, queued) == (
        "Waiting for a worker: no worker has claimed it yet (is a worker running?)."
    )
