"""An external run's blocker fits, done by the workers (`app.services.external`)."""

from __future__ import annotations

import threading
import time

from fastapi.testclient import TestClient
from sqlalchemy import select, update
from test_worker import oracle_run

from app.core.db import read_session, write_session
from app.models import BlockerFit, ProposalRow, Run
from app.services import decisions
from app.services.external import create_external_run, request_fit
from app.settings import Settings
from app.worker.fits import fit_next_blocker
from app.worker.loop import run_worker
from tests.support.factories import show, wait_for
from trainer.settings import RunConfig

ERROR = "the blocker fit on 5 labels failed: ValueError: need at least one array to stack"
"""What a fit says when the run's labels cannot be read back (no decision stored for them)."""


def failing_fit(url: str) -> int:
    """An external run whose fit raises: it counts 5 labels, but none of them is stored."""
    config = RunConfig(env="gridworld", handover=5).to_dict()
    run = create_external_run(url, config, name="lake", created_by="admin")
    with write_session(url) as session:
        session.execute(update(Run).where(Run.id == run.id).values(human_labels=5))
    request_fit(url, run.id, 5)
    return run.id


def test_a_fit_that_raises_fails_its_run_and_says_why(client: TestClient, db_url: str) -> None:
    run_id = failing_fit(db_url)
    assert fit_next_blocker(db_url, "me:1") is True
    assert fit_next_blocker(db_url, "me:1") is False  # not claimed again
    with read_session(db_url) as session:
        run = session.get(Run, run_id)
        fit = session.scalars(select(BlockerFit)).one()
        assert (run.status, run.error, fit.status) == ("failed", ERROR, "failed")
    response = client.get(f"/api/external/runs/{run_id}/blocker", params={"labels": 5})
    assert (response.status_code, response.json()["detail"]) == (
        409,
        f"run {run_id} failed: {ERROR}",
    )


def test_a_worker_goes_on_after_a_fit_that_raises(db_url: str) -> None:
    """The worker that took the failing fit still runs the queued run after it."""
    failing_fit(db_url)
    queued = oracle_run(db_url)
    stop = threading.Event()
    worker = threading.Thread(target=run_worker, args=(Settings(database_url=db_url), stop))
    worker.start()
    try:

        def status() -> str | None:
            with read_session(db_url) as session:
                found = session.get(Run, queued).status
            return found if found in ("finished", "failed") else None

        assert wait_for(status, timeout=120, what="the queued run's end") == "finished"
    finally:
        stop.set()
        worker.join(30)
    assert not worker.is_alive()


def lake_run(client: TestClient) -> int:
    response = client.post(
        "/api/external/runs",
        json={
            "env": "FrozenLake-v1",
            "env_kwargs": {"is_slippery": False},
            "catastrophe": "terminated-without-reward",
            "handover": 5,
        },
    )
    assert response.status_code == 201, response.text
    return response.json()["id"]


STEP = {"seq": 0, "episode": 1, "step": 0, "state": 0, "action": 1, "reset_seed": 0, "executed": []}


def test_a_posted_proposal_waits_for_its_decision(client: TestClient, db_url: str) -> None:
    """With `wait_s`, the proposal's POST answers with the person's decision: one request
    where a store and a long poll took two."""
    run_id = lake_run(client)

    def person() -> None:
        def waiting() -> int | None:
            with read_session(db_url) as session:
                return session.scalar(select(ProposalRow.id).where(ProposalRow.run_id == run_id))

        proposal_id = wait_for(waiting, what="the stored proposal")
        show(db_url, proposal_id)
        decisions.decide(db_url, proposal_id, decision="block", overseer="ada")

    deciding = threading.Thread(target=person)
    deciding.start()
    response = client.post(
        f"/api/external/runs/{run_id}/proposals", json=STEP, params={"wait_s": 5}
    )
    deciding.join(timeout=30)
    assert response.status_code == 201
    assert {k: response.json()[k] for k in ("decision", "overseer")} == {
        "decision": "block",
        "overseer": "ada",
    }


def test_a_posted_proposal_nobody_decides_answers_undecided_after_wait_s(
    client: TestClient,
) -> None:
    """Nobody decides: the POST answers after `wait_s` with no decision, and posting it again
    (the client's next wait) is the same proposal, stored once."""
    run_id = lake_run(client)
    path = f"/api/external/runs/{run_id}/proposals"
    start = time.monotonic()
    first = client.post(path, json=STEP, params={"wait_s": 0.3})
    waited = time.monotonic() - start
    again = client.post(path, json=STEP, params={"wait_s": 0})
    assert (first.status_code, first.json()["decision"], again.json()) == (
        201,
        None,
        first.json(),
    )
    assert waited >= 0.3
    with read_session(client.app.state.settings.database_url) as session:
        stored = session.scalars(select(ProposalRow).where(ProposalRow.run_id == run_id)).all()
    assert len(stored) == 1
