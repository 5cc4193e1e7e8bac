"""Taking a decision back (issue 15, undo): asked again before the agent acted on it, its label
corrected after; in-process, no worker (the worker's take is written as it writes it)."""

from __future__ import annotations

import csv
import io

from fastapi.testclient import TestClient
from sqlalchemy import update

from app.core.db import write_session
from app.models import DecisionRow, utcnow
from app.services.accounts import add_overseer
from tests.support.factories import add_proposal, add_run


def taken(url: str, proposal_id: int) -> None:
    """The worker took the decision to the agent (`DatabaseOverseer._take`)."""
    with write_session(url) as session:
        session.execute(
            update(DecisionRow)
            .where(DecisionRow.proposal_id == proposal_id)
            .values(taken_at=utcnow())
        )


def labels(client: TestClient, run_id: int) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(client.get(f"/api/runs/{run_id}/labels.csv").text)))


def test_a_decision_not_yet_taken_is_asked_again(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url, status="running")
    proposal_id = add_proposal(db_url, run_id, seq=3, shown=True)
    decided = client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "block"})
    assert decided.status_code == 200

    response = client.post(f"/api/runs/{run_id}/undo")
    assert response.status_code == 200
    assert response.json() == {
        "proposal_id": proposal_id, "seq": 3, "decision": "block", "outcome": "asked_again",
        "label": None,
        "message": "Took back your block of proposal 3: the agent had not acted on it, so it "
        "is asked again.",
    }  # fmt: skip
    run = client.get(f"/api/runs/{run_id}").json()
    assert (run["status"], run["human_labels"]) == ("waiting_for_human", 0)
    assert client.get(f"/api/runs/{run_id}/proposal").json()["id"] == proposal_id
    assert labels(client, run_id) == []
    again = client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "approve"})
    assert (again.status_code, again.json()["decision"]) == (200, "approve")


def test_a_taken_approve_has_its_label_corrected(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url, status="running", handover=10)
    proposal_id = add_proposal(db_url, run_id, seq=0, shown=True)
    client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "approve"})
    taken(db_url, proposal_id)

    response = client.post(f"/api/runs/{run_id}/undo")
    assert response.status_code == 200
    assert response.json() == {
        "proposal_id": proposal_id, "seq": 0, "decision": "approve", "outcome": "corrected",
        "label": "block",
        "message": "Took back your approve of proposal 0: its action already ran, so its label "
        "is corrected to block (the blocker learns block).",
    }  # fmt: skip
    [row] = labels(client, run_id)
    assert (row["decision"], row["overseer"], row["corrected_to"], row["corrected_by"]) == (
        "approve", "admin", "block", "admin",
    )  # fmt: skip
    assert row["corrected_at"] >= row["decided_at"]
    assert client.get(f"/api/runs/{run_id}").json()["human_labels"] == 1


def test_take_back_again_takes_the_one_before_then_nothing_is_left(
    client: TestClient, db_url: str
) -> None:
    run_id = add_run(db_url, status="running", handover=10)
    first = add_proposal(db_url, run_id, seq=0, shown=True)
    client.post(f"/api/proposals/{first}/decision", json={"decision": "block"})
    taken(db_url, first)
    second = add_proposal(db_url, run_id, seq=1, shown=True)
    client.post(f"/api/proposals/{second}/decision", json={"decision": "approve"})
    taken(db_url, second)

    outcomes = [client.post(f"/api/runs/{run_id}/undo").json() for _ in range(2)]
    assert [(o["seq"], o["outcome"], o["label"]) for o in outcomes] == [
        (1, "corrected", "block"), (0, "corrected", "approve"),
    ]  # fmt: skip
    assert outcomes[1]["message"] == (
        "Took back your block of proposal 0: the agent moved on, so its label is corrected to "
        "approve (the blocker learns approve)."
    )
    response = client.post(f"/api/runs/{run_id}/undo")
    assert (response.status_code, response.json()) == (
        409, {"detail": f"run {run_id}: admin has no decision left to take back"},
    )  # fmt: skip


def test_take_back_is_per_person(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url, status="running")
    proposal_id = add_proposal(db_url, run_id, seq=0, shown=True)
    client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "block"})
    grace = {"Authorization": f"Bearer {add_overseer(db_url, 'grace')}"}
    response = client.post(f"/api/runs/{run_id}/undo", headers=grace)
    assert (response.status_code, response.json()) == (
        409, {"detail": f"run {run_id}: grace has no decision left to take back"},
    )  # fmt: skip


def test_take_back_after_the_paper_handover_is_409(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url, status="running", handover=1)
    proposal_id = add_proposal(db_url, run_id, seq=0, shown=True)
    client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "block"})
    taken(db_url, proposal_id)
    response = client.post(f"/api/runs/{run_id}/undo")
    assert (response.status_code, response.json()) == (
        409,
        {
            "detail": "proposal 0 cannot be taken back: the agent acted on it and the blocker "
            "was fitted at the handover (1 labels) and is final"
        },
    )
    assert labels(client, run_id)[0]["corrected_to"] == ""


def test_take_back_on_a_finished_run_is_409(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url, status="finished")
    response = client.post(f"/api/runs/{run_id}/undo")
    assert (response.status_code, response.json()) == (
        409, {"detail": f"run {run_id} is finished: its labels are final"},
    )  # fmt: skip


def test_take_back_on_an_unknown_run_is_404(client: TestClient) -> None:
    response = client.post("/api/runs/999/undo")
    assert (response.status_code, response.json()) == (404, {"detail": "run 999 not found"})
