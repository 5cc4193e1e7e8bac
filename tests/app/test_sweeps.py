"""`overseer reproduce --database`: a sweep run by real worker processes on SQLite and PostgreSQL,
reported as the local pool reports it, resumed without enqueuing anything twice."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from bs4 import BeautifulSoup
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update
from test_pages import sign_in

from app.cli import main
from app.core.db import read_session, write_session
from app.models import DecisionRow, Run
from app.services.sweeps import enqueue_sweep, stored_run_data, sweep_name
from tests.support.servers import LiveServer
from tests.support.study import report_numbers, report_without_wall_time
from trainer.experiments.reproduce import ReproduceConfig, plan_runs, reproduce
from trainer.experiments.runs import load_env_runs

TINY = {
    "random_episodes": 2, "mpc_episodes": 2, "pg_episodes": 2, "handover": 10, "eval_every": 2,
    "model_epochs": 5, "model_steps": 20, "refit_epochs": 2, "bc_epochs": 5, "blocker_epochs": 5,
}  # fmt: skip
"""Every phase, the handover and the blocker in a second or two a run."""
CONDITIONS = ("pg", "hybrid-blocker")
SWEEP = [
    "reproduce", "--env=gridworld", "--seeds=2", "--conditions", *CONDITIONS, "--quiet",
    *(f"--set={key}={value}" for key, value in TINY.items()),
]  # fmt: skip
"""2 seeds x 2 conditions: 4 runs."""


@pytest.fixture
def workers(tmp_path: Path, db_url: str) -> Iterator[LiveServer]:
    """Two real worker processes on the test's database (no web server: the sweep needs none)."""
    fleet = LiveServer(tmp_path, database_url=db_url, settings={"OVERSEER_IDLE_POLL_S": "0.1"})
    fleet.start_workers(2)
    try:
        yield fleet
    finally:
        fleet.stop()


def sweep(db_url: str, out: Path) -> dict:
    """Runs the sweep command to its end; returns its timing record."""
    assert main([*SWEEP, f"--out={out}", f"--database={db_url}"]) == 0
    return json.loads((out / "timing.json").read_text())[-1]


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_queued_sweep_reports_what_the_local_pool_does(
    workers: LiveServer, db_url: str, tmp_path: Path, anon: TestClient
) -> None:
    """The 4 runs go to the queue, the workers run them with the oracle as the person, and the
    report, its figures and the numbers under them are the local pool's at the same seeds."""
    timing = sweep(db_url, tmp_path / "fleet")
    local = tmp_path / "local"
    config = ReproduceConfig(local, ("gridworld",), 2, CONDITIONS, workers=1, overrides=TINY)
    reproduce(config, progress=False)

    assert (timing["planned_runs"], timing["enqueued"], timing["failed"]) == (4, 4, 0)
    with read_session(db_url) as session:
        runs = session.scalars(select(Run).order_by(Run.id)).all()
        labels = dict(
            session.execute(
                select(DecisionRow.overseer, func.count()).group_by(DecisionRow.overseer)
            ).all()
        )
    assert [(r.status, r.person, r.sweep) for r in runs] == [
        ("finished", "oracle", timing["sweep"])
    ] * 4
    # The oracle's labels are stored as a person's would be, and counted on the run.
    assert [r.human_labels for r in runs] == [r.summary["human_labels"] for r in runs]
    assert labels == {
        "oracle": 2 * TINY["handover"],
        None: sum(r.summary["blocker_decisions"] for r in runs),
    }
    fleet_numbers = report_numbers(stored_run_data(db_url, [r.id for r in runs]))
    assert sorted(fleet_numbers) == [(c, s) for c in ("hybrid-blocker", "pg") for s in (0, 1)]
    local_runs = load_env_runs(local, "gridworld").values()
    assert fleet_numbers == report_numbers(run for group in local_runs for run in group)
    assert report_without_wall_time(tmp_path / "fleet") == report_without_wall_time(local)
    for figure in ("gridworld_cumulative_catastrophes.png", "gridworld_eval_reward.png"):
        fleet_png = (tmp_path / "fleet" / "figures" / figure).read_bytes()
        assert fleet_png == (local / "figures" / figure).read_bytes(), figure
    # They are ordinary runs: the compare page shows them.
    sign_in(anon)
    ids = ",".join(str(r.id) for r in runs)
    soup = BeautifulSoup(anon.get(f"/compare?runs={ids}").text, "html.parser")
    shown = [row["data-run-id"] for row in soup.select("#compare-table tbody tr")]
    assert shown == [str(r.id) for r in runs]


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_resumed_sweep_enqueues_nothing_new(
    workers: LiveServer, db_url: str, tmp_path: Path
) -> None:
    """The same command again reuses the sweep's 4 runs; once one of them failed, a third time
    enqueues that one alone."""
    first = sweep(db_url, tmp_path / "out")
    again = sweep(db_url, tmp_path / "out")
    assert (again["sweep"], again["enqueued"], again["reused"]) == (first["sweep"], 0, 4)
    assert again["run_ids"] == first["run_ids"]
    with write_session(db_url) as session:
        session.execute(update(Run).where(Run.id == first["run_ids"][0]).values(status="failed"))
    third = sweep(db_url, tmp_path / "out")
    assert (third["enqueued"], third["reused"]) == (1, 3)
    assert third["run_ids"][1:] == first["run_ids"][1:]
    with read_session(db_url) as session:
        assert session.scalar(select(func.count()).select_from(Run)) == 5


def test_a_sweep_with_other_settings_is_another_sweep(tmp_path: Path) -> None:
    """Its identity is the settings its runs share, not which seeds or conditions it covers."""
    config = ReproduceConfig(tmp_path, ("gridworld",), 2, CONDITIONS, overrides=TINY)
    more_seeds = ReproduceConfig(tmp_path / "other", ("gridworld",), 5, ("pg",), overrides=TINY)
    longer = ReproduceConfig(
        tmp_path, ("gridworld",), 2, CONDITIONS, overrides={**TINY, "handover": 9}
    )
    assert sweep_name(config) == sweep_name(more_seeds)
    assert sweep_name(config) != sweep_name(longer)


def enqueued_at_once(url: str, planned: list, sweep: str, commands: int) -> list[list[int]]:
    """The run ids each of `commands` threads got from `enqueue_sweep`, started together."""
    start = threading.Barrier(commands)
    answers: list[list[int]] = []

    def enqueue() -> None:
        start.wait()
        answers.append(enqueue_sweep(url, planned, sweep)[0])

    threads = [threading.Thread(target=enqueue) for _ in range(commands)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    return answers


def test_the_same_sweep_enqueued_at_once_twice_enqueues_its_runs_once(
    db_url: str, tmp_path: Path
) -> None:
    """`reproduce --database` with the same arguments started together (here 4 at once, 8
    times over): every run of the sweep is stored once, and each command gets the same ids.
    (On PostgreSQL's READ COMMITTED all 4 once read no runs and each enqueued all 12.)"""
    config = ReproduceConfig(tmp_path, ("gridworld",), 6, CONDITIONS, overrides=TINY)
    planned, name = plan_runs(config), sweep_name(config)
    for attempt in range(8):
        answers = enqueued_at_once(db_url, planned, f"{name}-{attempt}", 4)
        with read_session(db_url) as session:
            stored = session.scalars(select(Run.id).where(Run.sweep == f"{name}-{attempt}")).all()
        assert (len(stored), len(answers)) == (len(planned), 4)
        assert all(ids == sorted(stored) for ids in answers)
