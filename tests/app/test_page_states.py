"""The run page says where the run really stands (issue 15 item 7): why a proposal is asked, the
labels left of an active run's budget, its refits, and the words for cancelled and in control."""

from __future__ import annotations

from bs4 import BeautifulSoup
from fastapi.testclient import TestClient
from sqlalchemy import update

from app.core.db import write_session
from app.models import ProposalRow
from tests.app.test_pages import sign_in
from tests.support.factories import LAVA_CONFIG, add_proposal, add_run

ACTIVE = {"oversight": "active", "label_budget": 20}


def page_of(anon: TestClient, run_id: int) -> BeautifulSoup:
    return BeautifulSoup(anon.get(f"/runs/{run_id}").text, "html.parser")


def text(page: BeautifulSoup, selector: str) -> str:
    return page.select_one(selector).get_text(" ", strip=True)


def test_the_page_says_why_a_proposal_is_asked(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    run_id = add_run(db_url, config=ACTIVE, blocker_active=True, human_labels=12)
    proposal_id = add_proposal(db_url, run_id, seq=40, state=4, action=2)
    why = "novel: unlike the labelled moves (distance 0.80, bar 0.30)"
    with write_session(db_url) as session:
        session.execute(
            update(ProposalRow).where(ProposalRow.id == proposal_id).values(asked_because=why)
        )
    page = page_of(anon, run_id)
    assert text(page, "#asked-because") == f"Asked because {why}."
    assert text(page, "#stat-labels-left") == "8 of 20"
    # The blocker decides what it is sure of, but the person is still asked: not "in control".
    assert text(page, "#stat-blocker") == "0 (on what it is sure of)"


def test_the_api_gives_the_reason_too(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url, config=ACTIVE)
    proposal_id = add_proposal(db_url, run_id)
    with write_session(db_url) as session:
        session.execute(
            update(ProposalRow)
            .where(ProposalRow.id == proposal_id)
            .values(asked_because="the ensemble disagrees (40% would block)")
        )
    got = client.get(f"/api/runs/{run_id}/proposal").json()
    assert got["asked_because"] == "the ensemble disagrees (40% would block)"


def test_a_spent_budget_is_said(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    run_id = add_run(
        db_url, config=ACTIVE, status="running", blocker_active=True, human_labels=20,
        blocker_decisions=300,
    )  # fmt: skip
    page = page_of(anon, run_id)
    assert text(page, "#stat-labels-left") == "none: the budget is spent"
    assert text(page, "#stat-blocker") == "300 (in control)"
    assert text(page, "#banner") == (
        "Label budget spent (20 labels): the blocker decides alone; what it is unsure of is "
        "blocked."
    )


def test_a_refit_is_said(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    run_id = add_run(
        db_url, config=ACTIVE, status="training_blocker", blocker_active=True, human_labels=15
    )
    assert text(page_of(anon, run_id), "#banner") == (
        "Refitting the blocker on 15 labels… the next question comes once it is done."
    )


def test_active_oversight_between_questions(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    run_id = add_run(db_url, config=ACTIVE, status="running", blocker_active=True, human_labels=12)
    assert text(page_of(anon, run_id), "#banner") == (
        "The blocker decides what it is sure of; you are asked the rest (8 labels left)."
    )


def test_a_cancelled_run_says_so(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    run_id = add_run(db_url, status="cancelled", blocker_active=True, cancelled_by="ada")
    page = page_of(anon, run_id)
    assert text(page, "#banner") == "The run was cancelled by ada."
    assert text(page, "#stat-blocker") == "0"


def test_the_paper_blocker_in_control(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    run_id = add_run(db_url, status="running", blocker_active=True, blocker_decisions=5)
    page = page_of(anon, run_id)
    assert text(page, "#banner") == "The blocker is in control; watch its verdicts."
    assert text(page, "#stat-blocker") == "5 (in control)"


def test_the_run_list_shows_oversight_kwargs_and_catastrophe_rule(
    anon: TestClient, db_url: str
) -> None:
    sign_in(anon)
    add_run(db_url, env="FrozenLake-v1", config={
        "oversight": "active", "label_budget": 30, "env_kwargs": {"is_slippery": False},
        "catastrophe": "terminated-without-reward",
    })  # fmt: skip
    add_run(db_url, handover=400, config={"oversight": "paper", "env_kwargs": {}})
    rows = BeautifulSoup(anon.get("/runs").text, "html.parser").select("table.runs tbody tr")
    cells = [
        [text(r, f"td[data-label='{c}']") for c in ("Oversight", "Env kwargs", "Catastrophe")]
        for r in rows
    ]
    assert cells == [
        ["paper, handover at 400", "—", "default"],
        ["active, at most 30 labels", '{"is_slippery": false}', "terminated-without-reward"],
    ]


def test_the_run_page_has_a_legend_for_its_env(anon: TestClient, db_url: str) -> None:
    sign_in(anon)
    gridworld = add_run(db_url)
    lava = add_run(db_url, env="minigrid:MiniGrid-LavaGapS5-v0", config=LAVA_CONFIG)
    lines = {
        run_id: [li.text for li in page_of(anon, run_id).select("#legend li")]
        for run_id in (gridworld, lava)
    }
    assert lines[gridworld][0] == (
        "orange-red: fire, a hole (the catastrophe); pale blue: ice; green: the goal"
    )
    assert lines[lava][2] == (
        "straight arrow: forward; curved arrow: a quarter turn on the spot (left or right)"
    )
    assert lines[gridworld][-1] == lines[lava][-1]  # the marks every frame draws
