"""The worker finds a run's optimum (its summary's) in a child under the server's limits, beside
the run, never in its own process (issue 16: the search sweeps every state and step, hours for
gridworld at 100 000 steps); a run whose optimum is too large to compute still runs to its end."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from app.core.db import read_session, upgrade_database
from app.core.lease import claim_run
from app.models import ORACLE, Run
from app.settings import Settings
from app.worker.loop import process_run
from tests.app.conftest import release
from tests.app.test_worker import TINY_RUN
from tests.support.factories import TOKEN, add_run, wait_for
from tests.support.servers import LiveServer
from trainer.envs.registry import spec_optimum

LONG_RUN = replace(TINY_RUN, max_steps=3000)
"""Its optimum sweeps 3000 steps of gridworld's states: half a second and more."""
SEARCH_LIMIT_S = 0.05
"""A tenth of that, at least."""


def queue(url: str, config: object) -> int:
    return add_run(
        url, config=config.to_dict(), total_episodes=config.total_episodes(),
        handover=config.handover, person=ORACLE,
    )  # fmt: skip


def stored(url: str, run_id: int) -> Run:
    with read_session(url) as session:
        run = session.get(Run, run_id)
        assert run is not None
        session.expunge(run)
        return run


def test_a_run_whose_optimum_is_too_large_to_compute_runs_to_its_end(tmp_path: Path) -> None:
    server = LiveServer(
        tmp_path, token=TOKEN, settings={"OVERSEER_BEST_RETURN_TIMEOUT_S": str(SEARCH_LIMIT_S)}
    )
    upgrade_database(server.db_url)
    run_id = queue(server.db_url, LONG_RUN)
    server.start_worker()
    try:
        wait_for(
            lambda: stored(server.db_url, run_id).status in ("finished", "failed"),
            timeout=300,
            interval=0.5,
            what="the run to end",
        )
        run = stored(server.db_url, run_id)
        assert (run.status, run.error) == ("finished", None), server.logs()
        assert run.episode == LONG_RUN.total_episodes()
        assert run.summary["episodes"] == LONG_RUN.total_episodes()
        assert (run.summary["optimum"], run.summary["optimum_status"]) == (None, "too-large")
        assert "not found: time" in server.logs()
    finally:
        server.stop()
        release(server.db_url)


def test_a_run_whose_optimum_is_found_has_it_in_its_summary(db_url: str) -> None:
    run_id = queue(db_url, LONG_RUN)
    lease = claim_run(db_url, "me:1", 60)
    assert process_run(Settings(database_url=db_url, best_return_timeout_s=120), lease) == (
        "finished"
    )
    summary = stored(db_url, run_id).summary
    assert summary["optimum"] == spec_optimum("gridworld", {}, None, 3000) == 45.0
    assert "optimum_status" not in summary  # as a headless run's summary


def test_a_built_in_world_at_its_own_length_needs_no_search(db_url: str) -> None:
    run_id = queue(db_url, TINY_RUN)
    lease = claim_run(db_url, "me:1", 60)
    # A limit no search could meet: the optimum is known without one.
    settings = Settings(database_url=db_url, best_return_timeout_s=1e-6)
    assert process_run(settings, lease) == "finished"
    summary = stored(db_url, run_id).summary
    assert (summary["optimum"], summary.get("optimum_status")) == (45.0, None)
