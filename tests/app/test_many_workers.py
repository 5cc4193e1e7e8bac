"""Several workers, several runs, several people, workers killed with -9 on the way."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.factories import SHORT, TOKEN, wait_for
from tests.support.servers import REPO, LiveServer
from tests.support.study import Study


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
    """3 workers, 4 runs, each with its own person; a worker holding a run is killed mid-run, then
    another: every run finishes exactly once with every acknowledged label stored once. (The
    bigger study, 4 workers and 12 runs, is benchmarks/many_workers.py.)"""
    server.start_workers(3)
    study = Study(server)
    runs = [
        {"env": "gridworld", "condition": "hybrid-blocker", "seed": seed, "handover": 30, **SHORT}
        for seed in range(4)
    ]
    study.start(runs)
    for labels in (5, 30):
        wait_for(
            lambda labels=labels: sum(map(len, study.acknowledged.values())) >= labels,
            what=f"{labels} labels",
        )
        assert study.kill_holder_of_a_run() is not None
    server.start_workers(1, wait_s=None)  # two left, and a new one on its way
    study.wait(240)
    report = study.check()
    assert report == {
        **report,
        "runs": 4, "finished": 4, "finished_exactly_once": 4, "labels_lost": 0,
        "labels_duplicated": 0, "overlapping_leases": [], "errors": [],
    }  # fmt: skip
    assert report["takeovers"] >= 2
    assert report["labels_acknowledged"] == report["human_labels_stored"] == 4 * 30
    assert report["human_labels_counted"] == 4 * 30


@pytest.mark.slow
def test_one_worker_command_drives_n_runs_at_once(server: LiveServer) -> None:
    """`overseer worker --concurrency 2`: two runs held at once by two workers of one command;
    SIGTERM stops both, and their runs go back to the queue at once (no lease to wait out)."""
    log = server.tmp / "worker_command.log"
    with log.open("w") as out:
        command = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "worker", "--concurrency", "2"],
            env=server.env(), cwd=REPO, stdout=subprocess.DEVNULL, stderr=out,
        )  # fmt: skip
    try:
        with server.client() as admin:
            body = {"env": "gridworld", "condition": "hybrid-blocker", "handover": 50, **SHORT}
            ids = [admin.post("/api/runs", json={**body, "seed": s}).json()["id"] for s in (0, 1)]
            seen: list[tuple[str, str | None]] = []

            def both_waiting() -> list[dict] | None:
                runs = [admin.get(f"/api/runs/{i}").json() for i in ids]
                seen[:] = [(r["status"], r["worker_id"]) for r in runs]
                return runs if all(r["status"] == "waiting_for_human" for r in runs) else None

            # The workers run at nice 10 (`WORKER_NICE`): beside two busy processes of normal
            # priority a run took 96-134 s of wall to its first proposal, on 4 s of CPU.
            try:
                runs = wait_for(both_waiting, timeout=300, what="both runs waiting for a person")
            except AssertionError as exc:  # what the runs and the command said, for the reader
                raise AssertionError(f"{exc}; runs {seen}; the log:\n{log.read_text()}") from None
            assert len({run["worker_id"] for run in runs}) == 2
            command.send_signal(signal.SIGTERM)
            assert command.wait(30) == 0
            after = [admin.get(f"/api/runs/{i}").json() for i in ids]
        assert [(run["status"], run["error"]) for run in after] == [("queued", None)] * 2
    finally:
        if command.poll() is None:
            command.kill()
