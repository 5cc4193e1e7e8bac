"""Several workers, several runs, several people, workers killed with -9 on the way."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from apptools import SHORT, TOKEN, wait_for

from app.devserver import LiveServer, Study


@pytest.fixture
def server(tmp_path: Path, db_url: str) -> Iterator[LiveServer]:
    server = LiveServer(tmp_path, token=TOKEN, database_url=db_url)
    server.start_server()
    try:
        yield server
    finally:
        server.stop()


@pytest.mark.slow
def test_killed_workers_lose_nothing_and_no_run_has_two_holders(server: LiveServer) -> None:
    """3 workers, 5 runs, each with its own person; a worker holding a run is killed mid-run, then
    another: every run finishes exactly once with every acknowledged label stored once."""
    for _ in range(3):
        server.start_worker()
    study = Study(server)
    runs = [
        {"env": "gridworld", "condition": "hybrid-blocker", "seed": seed, "handover": 40, **SHORT}
        for seed in range(5)
    ]
    study.start(runs)
    for labels in (5, 20):
        wait_for(
            lambda labels=labels: sum(map(len, study.acknowledged.values())) >= labels,
            what=f"{labels} labels",
        )
        assert study.kill_holder_of_a_run() is not None
    server.start_worker()  # the pool is back to two
    study.wait(240)
    report = study.check()
    assert report == {
        **report,
        "runs": 5, "finished": 5, "finished_exactly_once": 5, "labels_lost": 0,
        "labels_duplicated": 0, "overlapping_leases": [], "errors": [],
    }  # fmt: skip
    assert report["takeovers"] >= 2
    assert report["labels_acknowledged"] == report["human_labels_stored"] == 5 * 40
    assert report["human_labels_counted"] == 5 * 40
