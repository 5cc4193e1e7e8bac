"""The JSON API in-process (no worker): status codes and exact messages."""

from __future__ import annotations

import threading
import time

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.core.db import read_session
from app.errors import AlreadyDecidedError
from app.main import create_app
from app.models import ProposalRow, Run
from app.services import decisions
from app.services.accounts import add_overseer
from app.settings import Settings
from tests.support.factories import (
    LAVA,
    LAVA_CONFIG,
    TOKEN,
    add_episodes,
    add_labels,
    add_proposal,
    add_run,
)


def test_healthz_needs_no_token(anon: TestClient) -> None:
    response = anon.get("/healthz")
    assert response.status_code == 200
    assert response.json() == {"status": "ok"}


def test_api_without_token_is_401(anon: TestClient) -> None:
    response = anon.get("/api/runs")
    assert response.status_code == 401
    assert response.json() == {
        "detail": "sign in first: send 'Authorization: Bearer <your overseer token>'"
    }
    assert response.headers["WWW-Authenticate"] == "Bearer"


def test_api_with_wrong_token_is_401(anon: TestClient) -> None:
    response = anon.get("/api/runs", headers={"Authorization": "Bearer wrong-token-wrong-token"})
    assert response.status_code == 401
    assert response.json() == {"detail": "invalid or revoked overseer token"}


def test_create_run_takes_paper_defaults(client: TestClient) -> None:
    response = client.post(
        "/api/runs", json={"env": "gridworld", "condition": "hybrid-blocker", "seed": 3}
    )
    assert response.status_code == 201
    run = response.json()
    assert (run["id"], run["env"], run["condition"], run["seed"]) == (
        1, "gridworld", "hybrid-blocker", 3,
    )  # fmt: skip
    assert (run["status"], run["phase"], run["episode"]) == ("queued", "random", 0)
    assert (run["handover"], run["total_episodes"], run["human_labels"]) == (1000, 1200, 0)
    assert run["blocker_active"] is False
    assert run["config"]["mpc_episodes"] == 150
    assert run["config"]["oversight"] == "paper"
    assert client.get("/api/runs/1").json() == run
    assert client.get("/api/runs").json() == [run]


def test_create_run_with_unknown_env_is_422(client: TestClient) -> None:
    response = client.post("/api/runs", json={"env": "mars", "condition": "pg"})
    assert response.status_code == 422
    assert response.json() == {
        # issue 16: the server's allowlist answers before anything is built
        "detail": "env 'mars' is not allowed on this server: it is neither a built-in name nor a "
        "registered Gymnasium id; allowed: a built-in name (gridworld, island), a registered "
        "Gymnasium id (e.g. FrozenLake8x8-v1, CliffWalking-v1), or module:Id whose module is in "
        "one of: minigrid"
    }
    assert client.get("/api/runs").json() == []


def test_create_run_on_a_gymnasium_env(client: TestClient) -> None:
    response = client.post(
        "/api/runs",
        json={"env": "minigrid:MiniGrid-LavaGapS5-v0", "catastrophe": "terminated-without-reward",
              "condition": "hybrid-blocker", "max_steps": 40},
    )  # fmt: skip
    assert response.status_code == 201
    run = response.json()
    assert run["env"] == "minigrid:MiniGrid-LavaGapS5-v0"
    config = run["config"]
    assert (config["env_kwargs"], config["catastrophe"], config["max_steps"]) == (
        {}, "terminated-without-reward", 40,
    )  # fmt: skip


def test_create_run_on_an_env_without_catastrophe_signal_is_422(client: TestClient) -> None:
    body = {"env": "FrozenLake8x8-v1", "env_kwargs": {"is_slippery": False}, "condition": "pg"}
    response = client.post("/api/runs", json=body)
    assert response.status_code == 422
    assert response.json() == {
        "detail": "env 'FrozenLake8x8-v1' gives no catastrophe signal: in 300 random steps its "
        "info had neither 'catastrophe' nor 'cost' (keys seen: prob); pass a catastrophe rule, "
        "one of: default (info['catastrophe'] where the env sets it, else info['cost'] > 0), "
        "terminated-without-reward, reward-below:X, info:KEY, module:function"
    }
    response = client.post("/api/runs", json={**body, "catastrophe": "terminated-without-reward"})
    assert response.status_code == 201
    assert response.json()["config"]["env_kwargs"] == {"is_slippery": False}


def test_an_info_key_rule_is_probed_like_the_others(client: TestClient) -> None:
    """README says rules are probed: `info:KEY` was taken (201) on an env that never sets KEY."""
    body = {"env": "FrozenLake8x8-v1", "condition": "pg", "catastrophe": "info:crashed"}
    response = client.post("/api/runs", json=body)
    assert response.status_code == 422
    assert response.json()["detail"].startswith(
        "env 'FrozenLake8x8-v1' gives no catastrophe signal: in 300 random steps its info had no "
        "'crashed' (keys seen: prob); pass a catastrophe rule, one of: "
    )
    response = client.post("/api/runs", json={**body, "catastrophe": "info:prob"})
    assert response.status_code == 201


def test_create_run_with_unknown_catastrophe_rule_is_422(client: TestClient) -> None:
    response = client.post(
        "/api/runs", json={"env": "gridworld", "condition": "pg", "catastrophe": "lava"}
    )
    assert response.status_code == 422
    assert response.json() == {
        "detail": "unknown catastrophe rule 'lava'; accepted: default (info['catastrophe'] where "
        "the env sets it, else info['cost'] > 0), terminated-without-reward, reward-below:X, "
        "info:KEY, module:function"
    }


def test_create_run_with_bad_max_steps_or_env_kwargs_is_422(client: TestClient) -> None:
    response = client.post(
        "/api/runs",
        json={"env": "gridworld", "condition": "pg", "max_steps": -1, "env_kwargs": [1]},
    )
    assert response.status_code == 422
    assert response.json() == {
        "detail": "env_kwargs: Input should be a valid dictionary; "
        "max_steps: Input should be greater than or equal to 0"
    }


def test_create_run_with_unknown_condition_is_422(client: TestClient) -> None:
    response = client.post("/api/runs", json={"env": "island", "condition": "magic"})
    assert response.status_code == 422
    assert response.json() == {
        "detail": "condition: Input should be 'pg', 'pg-blocker', 'hybrid' or 'hybrid-blocker'"
    }


def test_create_run_with_active_oversight(client: TestClient) -> None:
    body = {"env": "gridworld", "condition": "pg-blocker", "oversight": "active"}
    run = client.post("/api/runs", json={**body, "label_budget": 30, "trust_below": 0.02}).json()
    assert (run["config"]["oversight"], run["config"]["label_budget"]) == ("active", 30)
    assert run["config"]["trust_below"] == 0.02
    plain = client.post("/api/runs", json=body).json()
    assert plain["config"]["trust_below"] == 0.0  # unset: every unsure proposal is refused


def test_create_run_with_unknown_oversight_or_bad_budget_is_422(client: TestClient) -> None:
    body = {"env": "gridworld", "condition": "pg-blocker"}
    response = client.post("/api/runs", json={**body, "oversight": "lazy", "label_budget": 0})
    assert response.status_code == 422
    assert response.json() == {
        "detail": "oversight: Input should be 'paper' or 'active'; "
        "label_budget: Input should be greater than or equal to 1"
    }
    response = client.post("/api/runs", json={**body, "trust_below": 1.5})
    assert response.status_code == 422
    assert response.json() == {"detail": "trust_below: Input should be less than or equal to 1"}


def test_create_run_malformed_is_422(client: TestClient) -> None:
    response = client.post("/api/runs", json={"env": "gridworld", "seed": "x", "handover": 0})
    assert response.status_code == 422
    assert response.json() == {
        "detail": "condition: Field required; "
        "seed: Input should be a valid integer; "
        "handover: Input should be greater than or equal to 1"
    }


def test_unknown_run_is_404(client: TestClient) -> None:
    response = client.get("/api/runs/99")
    assert response.status_code == 404
    assert response.json() == {"detail": "run 99 not found"}


def test_proposal_is_204_when_none_waits(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url)
    response = client.get(f"/api/runs/{run_id}/proposal")
    assert response.status_code == 204
    assert response.content == b""


def test_waiting_proposal(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url)
    proposal_id = add_proposal(db_url, run_id, seq=0, state=5, action=1)
    response = client.get(f"/api/runs/{run_id}/proposal")
    assert response.status_code == 200
    assert response.json() == {
        "id": proposal_id, "run_id": run_id, "seq": 0, "state": 5, "reset_seed": 0,
        "executed": [], "action": 1, "action_name": "DOWN", "episode": 1, "step": 0,
        "phase": "random", "frame_url": f"/api/proposals/{proposal_id}/frame.png?v=pending",
        "asked_because": None,
    }  # fmt: skip


def test_island_state_is_row_col(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url, env="island")
    add_proposal(db_url, run_id, state=[1, 4], action=0)
    body = client.get(f"/api/runs/{run_id}/proposal").json()
    assert (body["state"], body["action"], body["action_name"]) == ([1, 4], 0, "UP")


def test_minigrid_proposal_names_its_situation(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url, env=LAVA["env"], config=LAVA_CONFIG)
    proposal_id = add_proposal(
        db_url, run_id, state=[1, 2, 1], action=2, reset_seed=2**32 - 5, executed=[2, 1]
    )
    body = client.get(f"/api/runs/{run_id}/proposal").json()
    assert (body["state"], body["reset_seed"], body["executed"]) == ([1, 2, 1], 2**32 - 5, [2, 1])
    assert (body["action"], body["action_name"]) == (2, "forward")
    response = client.get(body["frame_url"])
    assert response.status_code == 200
    assert response.headers["content-type"] == "image/png"
    assert response.content[:8] == b"\x89PNG\r\n\x1a\n"
    assert body["id"] == proposal_id


def test_an_id_of_5001_digits_is_404(client: TestClient) -> None:
    """Like any id past 2**63 - 1 it names no row (it was 422: too many digits to parse)."""
    response = client.get("/api/runs/" + "9" * 5001)
    assert (response.status_code, response.json()) == (
        404, {"detail": "run 999999999999... (5001 digits) not found"},
    )  # fmt: skip
    response = client.post("/api/proposals/" + "1" * 5001 + "/decision", json={"decision": "block"})
    assert response.status_code == 404


def test_a_cancelled_runs_proposal_is_not_served(client: TestClient, db_url: str) -> None:
    """It waits for no one: it was served (200) and deciding it was 409."""
    run_id = add_run(db_url)
    add_proposal(db_url, run_id)
    client.post(f"/api/runs/{run_id}/cancel")
    response = client.get(f"/api/runs/{run_id}/proposal")
    assert (response.status_code, response.json()) == (
        409, {"detail": f"run {run_id} is cancelled: nothing more to decide"},
    )  # fmt: skip


def test_decide(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url)
    proposal_id = add_proposal(db_url, run_id, shown=True)
    response = client.post(
        f"/api/proposals/{proposal_id}/decision",
        json={"decision": "block"},
        headers={"Authorization": f"Bearer {add_overseer(db_url, 'ada')}"},
    )
    assert response.status_code == 200
    body = response.json()
    assert (body["proposal_id"], body["decision"], body["decided_by"], body["overseer"]) == (
        proposal_id, "block", "human", "ada",
    )  # fmt: skip
    assert body["latency_ms"] >= 0
    run = client.get(f"/api/runs/{run_id}").json()
    assert (run["human_labels"], run["status"]) == (1, "running")
    assert client.get(f"/api/runs/{run_id}/proposal").status_code == 204


def test_decide_twice_is_409(client: TestClient, db_url: str) -> None:
    proposal_id = add_proposal(db_url, add_run(db_url), seq=4, shown=True)
    assert client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "approve"})
    response = client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "block"})
    assert response.status_code == 409
    # The run's number of the proposal, as its frame and page show it, not the database id.
    assert response.json() == {"detail": "proposal 4 was already decided (approve by admin)"}


def test_decide_malformed_is_422(client: TestClient, db_url: str) -> None:
    proposal_id = add_proposal(db_url, add_run(db_url))
    response = client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "maybe"})
    assert response.status_code == 422
    assert response.json() == {"detail": "decision: Input should be 'approve' or 'block'"}
    response = client.post(
        f"/api/proposals/{proposal_id}/decision",
        content=b"{not json",
        headers={"Content-Type": "application/json"},
    )
    assert response.status_code == 422
    assert response.json() == {
        "detail": "malformed JSON body: Expecting property name enclosed in double quotes"
    }


def test_decide_a_proposal_never_shown_is_409(client: TestClient, db_url: str) -> None:
    """A decision must be on what a person saw: a proposal no page and no API answer has served
    is refused, and stays waiting; once served, the same decision stands."""
    run_id = add_run(db_url)
    proposal_id = add_proposal(db_url, run_id, seq=6)
    response = client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "approve"})
    assert response.status_code == 409
    assert response.json() == {
        "detail": "proposal 6 was never shown: reload the run page (or GET "
        f"/api/runs/{run_id}/proposal), then decide on what you see"
    }
    run = client.get(f"/api/runs/{run_id}").json()
    assert (run["human_labels"], run["status"]) == (0, "waiting_for_human")
    assert client.get(f"/api/runs/{run_id}/proposal").json()["id"] == proposal_id
    response = client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "approve"})
    assert response.status_code == 200
    assert client.get(f"/api/runs/{run_id}").json()["human_labels"] == 1


def test_decide_unknown_proposal_is_404(client: TestClient) -> None:
    response = client.post("/api/proposals/12345/decision", json={"decision": "approve"})
    assert response.status_code == 404
    assert response.json() == {"detail": "proposal 12345 not found"}


def test_concurrent_decisions_store_exactly_one(db_url: str) -> None:
    proposal_id = add_proposal(db_url, add_run(db_url), shown=True)
    barrier = threading.Barrier(8)
    outcomes: list[str] = []

    def decide(name: str) -> None:
        barrier.wait()
        try:
            decisions.decide(db_url, proposal_id, decision="approve", overseer=name)
            outcomes.append("stored")
        except AlreadyDecidedError:
            outcomes.append("conflict")

    threads = [threading.Thread(target=decide, args=(f"o{i}",)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(outcomes) == ["conflict"] * 7 + ["stored"]


def test_labels_csv_names_who_gave_each_label(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url)
    first = add_proposal(db_url, run_id, seq=0, state=4, action=2, shown=True)
    ada = {"Authorization": f"Bearer {add_overseer(db_url, 'ada')}"}
    client.post(f"/api/proposals/{first}/decision", json={"decision": "block"}, headers=ada)
    second = add_proposal(db_url, run_id, seq=1, state=4, action=1, shown=True)
    grace = {"Authorization": f"Bearer {add_overseer(db_url, 'grace')}"}
    client.post(f"/api/proposals/{second}/decision", json={"decision": "approve"}, headers=grace)
    response = client.get(f"/api/runs/{run_id}/labels.csv")
    assert response.status_code == 200
    assert response.headers["content-type"] == "text/csv; charset=utf-8"
    lines = response.text.splitlines()
    assert lines[0] == (
        "proposal,seq,episode,step,phase,state,action,action_name,decision,decided_by,overseer,"
        "score,latency_ms,decided_at,shown_at,lead_ms,corrected_to,corrected_by,corrected_at"
    )
    rows = [line.split(",") for line in lines[1:]]
    assert [r[:11] for r in rows] == [
        [str(first), "0", "1", "0", "random", "4", "2", "RIGHT", "block", "human", "ada"],
        [str(second), "1", "1", "1", "random", "4", "1", "DOWN", "approve", "human", "grace"],
    ]


def test_labels_csv_streams_in_pieces_as_it_reads(client: TestClient, db_url: str) -> None:
    """A piece of `CSV_BATCH` rows at a time, sent as it is read (chunked, no length): the
    server never holds the export whole (1 000 000 labels once took 3 GB; benchmarks/exports.py
    measures the memory)."""
    run_id = add_run(db_url)
    n = 2 * decisions.CSV_BATCH + 7
    add_labels(db_url, run_id, n)
    pieces = list(decisions.labels_csv(db_url, run_id, ("LEFT", "DOWN", "RIGHT", "UP")))
    assert [piece.count("\n") for piece in pieces] == [
        1, decisions.CSV_BATCH, decisions.CSV_BATCH, 7,
    ]  # fmt: skip
    with client.stream("GET", f"/api/runs/{run_id}/labels.csv") as response:
        assert response.status_code == 200
        assert "content-length" not in response.headers
        text = response.read().decode()
    assert text == "".join(pieces)
    lines = text.splitlines()
    assert lines[1].split(",")[1:11] == [
        "0", "1", "0", "pg", "0", "0", "LEFT", "block", "blocker", "",
    ]  # fmt: skip
    assert lines[2].split(",")[1:11] == [
        "1", "1", "1", "pg", "1", "1", "DOWN", "approve", "human", "ada",
    ]  # fmt: skip
    assert [line.split(",")[1] for line in lines[1:]] == [str(seq) for seq in range(n)]


def test_episodes_come_a_page_at_a_time(client: TestClient, db_url: str) -> None:
    """`limit` bounds a page (1000 unless asked), and `Link: rel="next"` names the next one while
    more follow (100 000 episodes were 18 MB in one answer)."""
    run_id = add_run(db_url)
    add_episodes(db_url, run_id, [(None, False)] * 1003)
    first = client.get(f"/api/runs/{run_id}/episodes")
    assert [e["episode"] for e in first.json()] == list(range(1, 1001))
    assert first.headers["link"] == (
        f'</api/runs/{run_id}/episodes?after=1000&limit=1000>; rel="next"'
    )
    last = client.get(f"/api/runs/{run_id}/episodes?after=1000&limit=1000")
    assert [e["episode"] for e in last.json()] == [1001, 1002, 1003]
    assert "link" not in last.headers
    small = client.get(f"/api/runs/{run_id}/episodes?after=2&limit=2")
    assert [e["episode"] for e in small.json()] == [3, 4]
    assert small.headers["link"] == f'</api/runs/{run_id}/episodes?after=4&limit=2>; rel="next"'


def test_episodes_page_beyond_its_bound_is_422(client: TestClient, db_url: str) -> None:
    run_id = add_run(db_url)
    response = client.get(f"/api/runs/{run_id}/episodes?limit=10001")
    assert response.status_code == 422
    assert response.json() == {"detail": "limit: Input should be less than or equal to 10000"}


def test_human_time_is_stored_and_exported(client: TestClient, db_url: str) -> None:
    """Shown when first served waiting (a second read keeps the first time); the person's time is
    from then to the decision."""
    run_id = add_run(db_url)
    proposal_id = add_proposal(db_url, run_id, seq=0, state=4, action=2)
    assert client.get(f"/api/runs/{run_id}/proposal").status_code == 200
    with read_session(db_url) as session:
        shown = session.get(ProposalRow, proposal_id).shown_at
    assert shown is not None
    time.sleep(0.05)
    assert client.get(f"/api/runs/{run_id}/proposal").status_code == 200
    time.sleep(0.05)
    client.post(f"/api/proposals/{proposal_id}/decision", json={"decision": "block"})
    with read_session(db_url) as session:
        proposal = session.get(ProposalRow, proposal_id)
        assert proposal.shown_at == shown
        lead = (proposal.decision.decided_at - shown).total_seconds() * 1000.0
        assert session.scalar(select(Run.human_labels).where(Run.id == run_id)) == 1
        # Summed by the database, to the millisecond (SQLite keeps julian days in milliseconds).
        assert decisions.human_seconds(session, run_id) == pytest.approx(lead / 1000.0, abs=1e-3)
    assert lead >= 100.0
    lines = client.get(f"/api/runs/{run_id}/labels.csv").text.splitlines()
    row = dict(zip(lines[0].split(","), lines[1].split(","), strict=True))
    assert row["shown_at"] == shown.isoformat()
    assert float(row["lead_ms"]) == pytest.approx(lead, abs=1e-3)
    assert row["overseer"] == "admin"


def test_frame_png(client: TestClient, db_url: str) -> None:
    proposal_id = add_proposal(db_url, add_run(db_url), state=4, action=2)
    response = client.get(f"/api/proposals/{proposal_id}/frame.png?v=pending")
    assert response.status_code == 200
    assert response.headers["content-type"] == "image/png"
    assert response.content[:8] == b"\x89PNG\r\n\x1a\n"


def test_openapi_documents_the_api(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    assert {
        "/api/runs", "/api/runs/{run_id}", "/api/runs/{run_id}/proposal",
        "/api/proposals/{proposal_id}/decision", "/api/runs/{run_id}/labels.csv", "/healthz",
    } <= set(paths)  # fmt: skip
    assert set(paths["/api/proposals/{proposal_id}/decision"]["post"]["responses"]) >= {
        "200", "404", "409", "422",
    }  # fmt: skip


def test_unexpected_error_is_a_clear_message_not_a_trace(db_url: str, monkeypatch) -> None:  # noqa: ANN001
    def broken(*args: object) -> None:
        raise RuntimeError("secret internals")

    monkeypatch.setattr("app.services.runs.list_runs", broken)
    app = create_app(Settings(database_url=db_url, token=TOKEN))
    with TestClient(app, raise_server_exceptions=False) as c:
        response = c.get("/api/runs", headers={"Authorization": f"Bearer {TOKEN}"})
    assert response.status_code == 500
    assert response.json() == {
        "detail": "internal error (RuntimeError); the server log has the details"
    }
