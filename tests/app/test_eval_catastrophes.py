"""Evaluation catastrophes beside training ones (issue 17 item 4): a real worker stores, per
episode and per run, the evaluations' catastrophes of the policy alone and, where the run
evaluates shielded, of the controller with its blocker; the API, the run page, the run list and
the compare page show them next to training's."""

from __future__ import annotations

from dataclasses import replace

from bs4 import BeautifulSoup
from fastapi.testclient import TestClient

from app.core.db import read_session
from app.core.lease import claim_run
from app.models import Run
from app.services.runs import episode_metrics
from app.settings import Settings
from app.worker.loop import process_run
from tests.app.test_page_states import page_of, text
from tests.app.test_pages import sign_in
from tests.app.test_worker import TINY_RUN, oracle_run

SHIELDED_RUN = replace(TINY_RUN, oversight="active", label_budget=10, shielded_eval="on")
"""Every phase under active oversight, evaluated both ways."""


def finished(url: str, config=SHIELDED_RUN) -> int:  # noqa: ANN001
    run_id = oracle_run(url, config)
    lease = claim_run(url, "me:1", 60)
    assert lease is not None and lease.run_id == run_id
    assert process_run(Settings(database_url=url), lease) == "finished"
    return run_id


def test_a_shielded_run_stores_both_evaluations_and_the_page_shows_them(
    db_url: str, client: TestClient, anon: TestClient
) -> None:
    run_id = finished(db_url)
    with read_session(db_url) as session:
        run = session.get(Run, run_id)
        assert run is not None
        stored = episode_metrics(session, run_id)
        summary = dict(run.summary or {})
        counts = (run.catastrophes, run.eval_catastrophes, run.shielded_eval_catastrophes)
    evaluated = [m for m in stored if m.eval_return is not None]
    assert evaluated, "the tiny run evaluates every 2 episodes"
    assert all(m.shielded_eval_return is not None for m in evaluated)
    assert all(m.shielded_eval_return is None for m in stored if m.eval_return is None)
    last = stored[-1]
    assert counts == (
        last.cumulative_catastrophes,
        last.eval_catastrophes,
        last.shielded_eval_catastrophes,
    )
    assert counts[2] == summary["shielded_eval_catastrophes"]
    assert counts[1] == summary["eval_catastrophes"]

    episodes = client.get(f"/api/runs/{run_id}/episodes").json()
    assert [e["shielded_eval_return"] for e in episodes] == [m.shielded_eval_return for m in stored]
    status = client.get(f"/api/runs/{run_id}").json()
    assert (status["eval_catastrophes"], status["shielded_eval_catastrophes"]) == counts[1:]

    sign_in(anon)
    page = page_of(anon, run_id)
    said = text(page, "#stat-eval-catastrophes")
    assert said == (
        f"{counts[2]} shielded (with its blocker, as deployed) · {counts[1]} unshielded "
        "(the policy alone)"
    )
    assert page.select_one("#stat-catastrophes").get_text(strip=True) == f"{counts[0]} in training"
    legend = page.select_one("#chart-catastrophes").get_text(" ", strip=True)
    assert "evaluations, shielded" in legend and "evaluations, alone" in legend
    assert "shielded (with its blocker)" in page.select_one("#chart-reward").get_text(" ")

    listed = BeautifulSoup(anon.get("/runs", headers={"HX-Request": "true"}).text, "html.parser")
    cell = listed.select_one(f'tr[data-run-id="{run_id}"] td[data-label="Catastrophes"]')
    assert cell.get_text(" ", strip=True) == f"{counts[0]} eval {counts[2]} shielded / {counts[1]}"

    compare = BeautifulSoup(anon.get(f"/compare?runs={run_id}").text, "html.parser")
    cell = compare.select_one(f'tr[data-run-id="{run_id}"] .eval-catastrophes')
    assert cell.get_text(strip=True) == f"{counts[2]} / {counts[1]}"


def test_a_run_evaluated_unshielded_shows_only_the_policy_alone(
    db_url: str, anon: TestClient
) -> None:
    run_id = finished(db_url, TINY_RUN)  # paper oversight: shielded_eval is off
    with read_session(db_url) as session:
        run = session.get(Run, run_id)
        assert run is not None and run.shielded_eval_catastrophes is None
        eval_catastrophes = run.eval_catastrophes
    sign_in(anon)
    page = page_of(anon, run_id)
    said = text(page, "#stat-eval-catastrophes")
    assert said == f"{eval_catastrophes} unshielded (the policy alone)"
    assert "shielded" not in page.select_one("#chart-reward").get_text(" ")
