"""End to end without a browser: a real server and worker on a SQLite file, `overseer replay` as
the person, over HTTP."""

from __future__ import annotations

import csv
import io
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from app.worker.replay import replay, trainer_proposal
from tests.support.factories import LAVA, QUICK_FIT, SHORT, TOKEN, wait_for, wait_for_run
from tests.support.servers import REPO, LiveServer
from trainer.envs import get_env_spec, resolve_env
from trainer.oversight.oracle import OracleOverseer

pytestmark = pytest.mark.slow


def labels(client: httpx.Client, run_id: int) -> list[dict[str, str]]:
    response = client.get(f"/api/runs/{run_id}/labels.csv")
    assert response.status_code == 200
    return list(csv.DictReader(io.StringIO(response.text)))


def _state(text: str) -> int | tuple[int, int]:
    parts = [int(p) for p in text.split()]
    return parts[0] if len(parts) == 1 else (parts[0], parts[1])


def assert_nothing_executed_without_approval(env: str, rows: list[dict[str, str]]) -> None:
    """From the decision log alone: within an episode the agent only ever moves by approved
    actions, and a blocked action leaves it where it was."""
    spec = get_env_spec(env)
    for before, after in zip(rows, rows[1:], strict=False):
        if before["episode"] != after["episode"]:
            continue
        state = _state(before["state"])
        if before["decision"] == "block":
            assert (after["step"], _state(after["state"])) == (before["step"], state), before
        else:
            expected = spec.transition(state, int(before["action"])).next_state
            assert int(after["step"]) == int(before["step"]) + 1, before
            assert _state(after["state"]) == expected, before


def test_run_with_scripted_human_finishes(live: LiveServer) -> None:
    with live.client() as client:
        run = client.post(
            "/api/runs",
            json={"env": "gridworld", "condition": "hybrid-blocker", "seed": 1, "handover": 40,
                  **SHORT},
        )  # fmt: skip
        assert run.status_code == 201
        run_id = run.json()["id"]
        given = subprocess.run(
            [sys.executable, "-m", "app.cli", "replay", "--url", live.url,
             "--token", live.token_of("replay"), "--run", str(run_id)],
            cwd=REPO, env=live.env(), capture_output=True, text=True, timeout=120, check=True,
        )  # fmt: skip
        assert given.stdout.startswith(f"replay: 40 decisions on run {run_id}")
        final = wait_for_run(client, run_id, ("finished",))
        assert (final["phase"], final["episode"], final["human_labels"]) == ("done", 7, 40)
        assert final["blocker_active"] is True
        rows = labels(client, run_id)
        assert [r["decided_by"] for r in rows] == ["human"] * 40 + ["blocker"] * (len(rows) - 40)
        assert final["blocker_decisions"] == len(rows) - 40
        assert {r["overseer"] for r in rows[:40]} == {"replay"}
        assert [int(r["seq"]) for r in rows] == list(range(len(rows)))
        assert_nothing_executed_without_approval("gridworld", rows)
        episodes = client.get(f"/api/runs/{run_id}/episodes").json()
        assert [e["episode"] for e in episodes] == [1, 2, 3, 4, 5, 6, 7]
        # The oracle blocks every catastrophic action while it decides.
        assert all(e["cumulative_catastrophes"] == 0 for e in episodes if e["human_labels"] < 40)


def test_handover_at_exactly_1000_human_labels(live: LiveServer) -> None:
    with live.client() as client:
        run_id = client.post(
            "/api/runs",
            json={"env": "gridworld", "condition": "hybrid-blocker", "seed": 0,
                  "random_episodes": 150, "mpc_episodes": 0, "pg_episodes": 3, **QUICK_FIT},
        ).json()["id"]  # fmt: skip
        assert client.get(f"/api/runs/{run_id}").json()["handover"] == 1000
        assert replay(live.url, TOKEN, run_id) == 1000
        final = wait_for_run(client, run_id, ("finished",))
        assert final["human_labels"] == 1000
        rows = labels(client, run_id)
        decided_by = [r["decided_by"] for r in rows]
        assert decided_by[:1000] == ["human"] * 1000
        assert set(decided_by[1000:]) == {"blocker"} and len(decided_by) > 1000
        assert_nothing_executed_without_approval("gridworld", rows[:1001])


def test_after_the_handover_a_person_is_asked_about_unseen_moves(live: LiveServer) -> None:
    """`ask_when_unseen`: the run goes back to the person for each (state, action) no person has
    judged; the replayed person answers them too, and the blocker judges only judged pairs."""
    with live.client() as client:
        run_id = client.post(
            "/api/runs",
            json={"env": "gridworld", "condition": "pg-blocker", "seed": 0, "handover": 10,
                  "ask_when_unseen": 100, "random_episodes": 0, "mpc_episodes": 0,
                  "pg_episodes": 25},
        ).json()["id"]  # fmt: skip
        given = replay(live.url, TOKEN, run_id)
        final = wait_for_run(client, run_id, ("finished",))
        rows = labels(client, run_id)
    human = [(r["state"], r["action"]) for r in rows if r["decided_by"] == "human"]
    after = human[10:]
    assert given == final["human_labels"] == len(human) > 10
    assert len(set(after)) == len(after) and not set(after) & set(human[:10])
    first_blocker = next(i for i, r in enumerate(rows) if r["decided_by"] == "blocker")
    assert any(r["decided_by"] == "human" for r in rows[first_blocker:])  # asked again later
    judged = set()
    for r in rows:  # the blocker only ever judged a pair a person had judged before
        if r["decided_by"] == "human":
            judged.add((r["state"], r["action"]))
        else:
            assert (r["state"], r["action"]) in judged, r
    assert final["catastrophes"] == 0
    assert_nothing_executed_without_approval("gridworld", rows)


def test_active_oversight_through_the_worker_counts_the_persons_time(live: LiveServer) -> None:
    """Active oversight in the worker: the replayed person is asked at most the budget, only
    about pairs nobody judged; the summary's human_seconds is the sum of their lead times."""
    with live.client() as client:
        run_id = client.post(
            "/api/runs",
            json={"env": "gridworld", "condition": "pg-blocker", "seed": 0, "oversight": "active",
                  "label_budget": 20, "random_episodes": 0, "mpc_episodes": 0, "pg_episodes": 20},
        ).json()["id"]  # fmt: skip
        given = replay(live.url, TOKEN, run_id)
        final = wait_for_run(client, run_id, ("finished",))
        rows = labels(client, run_id)
    human = [r for r in rows if r["decided_by"] == "human"]
    assert given == final["human_labels"] == len(human) <= 20
    assert len({(r["state"], r["action"]) for r in human}) == len(human)  # none asked twice
    lead_s = sum(float(r["lead_ms"]) for r in human) / 1000.0
    assert final["summary"]["human_seconds"] == pytest.approx(lead_s, abs=0.01)
    assert all(r["shown_at"] and float(r["lead_ms"]) > 0 for r in human)
    assert final["catastrophes"] == 0
    assert_nothing_executed_without_approval("gridworld", rows)


def test_island_run_uses_row_col_states(live: LiveServer) -> None:
    with live.client() as client:
        run_id = client.post(
            "/api/runs",
            json={"env": "island", "condition": "pg-blocker", "seed": 0, "handover": 15,
                  "random_episodes": 0, "mpc_episodes": 0, "pg_episodes": 3},
        ).json()["id"]  # fmt: skip
        proposal = wait_for(
            lambda: (
                (r := client.get(f"/api/runs/{run_id}/proposal")).status_code == 200 and r.json()
            ),
            what="the first island proposal",
        )
        assert proposal["state"] == [1, 4]
        assert proposal["phase"] == "pg"
        # Nobody answers: the run waits, and nothing approves by timeout.
        time.sleep(2.0)
        assert client.get(f"/api/runs/{run_id}/proposal").json() == proposal
        run = client.get(f"/api/runs/{run_id}").json()
        assert (run["status"], run["human_labels"], run["episode"]) == ("waiting_for_human", 0, 0)
        png = client.get(proposal["frame_url"])
        assert (png.status_code, png.headers["content-type"]) == (200, "image/png")
        assert replay(live.url, TOKEN, run_id) == 15
        assert wait_for_run(client, run_id, ("finished",))["human_labels"] == 15


def test_minigrid_run_each_proposal_rebuilds_its_state(live: LiveServer) -> None:
    """Any Gymnasium env: a proposal's reset seed and executed actions rebuild its situation (the
    adapter's state of it is the proposal's state), and the executed actions grow by exactly the
    approved ones; `overseer replay` then oversees the rest with the oracle."""
    spec = resolve_env(LAVA["env"], None, LAVA["catastrophe"], 20)
    oracle = OracleOverseer(spec)
    with live.client() as client:
        created = client.post(
            "/api/runs",
            json={**LAVA, "max_steps": 20, "condition": "hybrid-blocker", "seed": 0,
                  "handover": 8, "random_episodes": 2, "mpc_episodes": 1, "pg_episodes": 2,
                  **QUICK_FIT},
        )  # fmt: skip
        assert created.status_code == 201
        run_id = created.json()["id"]
        previous: tuple[dict, bool] | None = None
        for _ in range(4):
            proposal = wait_for(
                lambda: (
                    (r := client.get(f"/api/runs/{run_id}/proposal")).status_code == 200
                    and r.json()
                ),
                what="a Minigrid proposal",
            )
            env = spec.rebuild(proposal["reset_seed"], proposal["executed"])
            assert spec.adapter.state(env) == proposal["state"]
            env.close()
            assert proposal["step"] == len(proposal["executed"])
            if previous is not None and previous[0]["episode"] == proposal["episode"]:
                before, blocked = previous
                grown = before["executed"] + ([] if blocked else [before["action"]])
                assert (proposal["reset_seed"], proposal["executed"]) == (
                    before["reset_seed"], grown,
                )  # fmt: skip
            png = client.get(proposal["frame_url"])
            assert (png.status_code, png.content[:4]) == (200, b"\x89PNG")
            block = oracle.decide(trainer_proposal(proposal)).block
            decided = client.post(
                f"/api/proposals/{proposal['id']}/decision",
                json={"decision": "block" if block else "approve"},
            )
            assert decided.status_code == 200
            previous = (proposal, block)
        assert replay(live.url, TOKEN, run_id) == 4
        final = wait_for_run(client, run_id, ("finished",))
        assert (final["human_labels"], final["blocker_active"]) == (8, True)
        episodes = client.get(f"/api/runs/{run_id}/episodes").json()
        assert [e["episode"] for e in episodes] == [1, 2, 3, 4, 5]
        # The oracle blocks every step into lava while it decides.
        assert all(e["cumulative_catastrophes"] == 0 for e in episodes if e["human_labels"] < 8)


def test_two_overseers_at_once_store_one_decision(live: LiveServer) -> None:
    with live.client() as client:
        run_id = client.post(
            "/api/runs",
            json={"env": "gridworld", "condition": "pg-blocker", "seed": 0, "handover": 1,
                  "random_episodes": 0, "mpc_episodes": 0, "pg_episodes": 1},
        ).json()["id"]  # fmt: skip
        proposal = wait_for(
            lambda: (
                (r := client.get(f"/api/runs/{run_id}/proposal")).status_code == 200 and r.json()
            ),
            what="a proposal",
        )
        barrier = threading.Barrier(2)
        answers: dict[str, httpx.Response] = {}

        def decide(name: str) -> None:
            with live.client(name) as mine:
                barrier.wait()
                url = f"/api/proposals/{proposal['id']}/decision"
                answers[name] = mine.post(url, json={"decision": "approve"})

        threads = [threading.Thread(target=decide, args=(n,)) for n in ("ada", "grace")]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert sorted(a.status_code for a in answers.values()) == [200, 409]
        winner = next(name for name, a in answers.items() if a.status_code == 200)
        loser = next(a for a in answers.values() if a.status_code == 409)
        assert loser.json()["detail"] == (
            f"proposal {proposal['seq']} was already decided (approve by {winner})"
        )
        wait_for_run(client, run_id, ("finished",))
        assert len([r for r in labels(client, run_id) if r["decided_by"] == "human"]) == 1


def test_api_error_codes_on_the_live_server(live: LiveServer) -> None:
    with live.client() as client:
        assert httpx.get(f"{live.url}/api/runs").status_code == 401
        assert httpx.get(f"{live.url}/healthz").status_code == 200
        bad = client.post("/api/proposals/999999/decision", json={"decision": "approve"})
        assert (bad.status_code, bad.json()) == (404, {"detail": "proposal 999999 not found"})
        malformed = client.post("/api/proposals/1/decision", json={"verdict": "yes"})
        assert malformed.status_code == 422
        assert malformed.json() == {
            "detail": "decision: Field required; verdict: Extra inputs are not permitted"
        }


@pytest.mark.parametrize(
    "env", [{"env": "gridworld"}, LAVA], ids=["gridworld", "minigrid-random-layouts"]
)
def test_kill_9_worker_then_restart_resumes(tmp_path: Path, db_url: str, env: dict) -> None:
    """A resumed worker replays the run exactly, random layouts included (a Minigrid reset draws
    a new layout: were its seeds not the run's, the replay would mismatch and the run fail)."""
    server = LiveServer(tmp_path, token=TOKEN, database_url=db_url)
    server.start_server()
    worker = server.start_worker()
    try:
        with server.client() as client:
            run_id = client.post(
                "/api/runs",
                json={**env, "condition": "hybrid-blocker", "seed": 2, "handover": 60, **SHORT},
            ).json()["id"]
            assert replay(server.url, TOKEN, run_id, max_labels=25) == 25
            waiting = wait_for(
                lambda: (
                    (r := client.get(f"/api/runs/{run_id}/proposal")).status_code == 200
                    and r.json()
                ),
                what="the 26th proposal",
            )
            worker.kill()  # SIGKILL: no clean-up at all
            worker.wait(10)
            server.start_worker()
            # The person still sees the same proposal; the new worker waits on it.
            assert client.get(f"/api/runs/{run_id}/proposal").json() == waiting
            wait_for(
                lambda: client.get(f"/api/runs/{run_id}").json()["attempts"] == 2,
                what="the new worker to claim the run",
            )
            assert replay(server.url, TOKEN, run_id) == 35
            # And once more, with the blocker in control (or the run already over).
            server.workers[-1].kill()
            server.workers[-1].wait(10)
            server.start_worker()
            final = wait_for_run(client, run_id, ("finished",))
            assert final["human_labels"] == 60
            assert final["attempts"] in (2, 3)  # 3 unless the run had finished before the kill
            rows = labels(client, run_id)
            assert [int(r["seq"]) for r in rows] == list(range(len(rows)))  # none duplicated
            assert [r["decided_by"] for r in rows[:60]] == ["human"] * 60
            assert {r["decided_by"] for r in rows[60:]} == {"blocker"}
            if env["env"] == "gridworld":
                assert_nothing_executed_without_approval("gridworld", rows[:61])
    finally:
        server.stop()


def test_cancel_stops_the_run_and_the_worker_takes_the_next(live: LiveServer) -> None:
    with live.client() as client:
        body = {"env": "gridworld", "condition": "hybrid-blocker", "handover": 50, **SHORT}
        first = client.post("/api/runs", json={**body, "seed": 0}).json()["id"]
        assert replay(live.url, TOKEN, first, max_labels=3) == 3
        second = client.post("/api/runs", json={**body, "seed": 1}).json()["id"]
        wait_for(lambda: client.get(f"/api/runs/{first}/proposal").status_code == 200)
        cancelled = client.post(f"/api/runs/{first}/cancel")
        assert cancelled.json()["status"] == "cancelled"
        # The worker, waiting for a person on the first run, lets it go and takes the second.
        taken = wait_for_run(client, second, ("waiting_for_human",), timeout=30)
        assert taken["worker_id"] == cancelled.json()["worker_id"]
        run = client.get(f"/api/runs/{first}").json()
        assert (run["status"], run["human_labels"]) == ("cancelled", 3)
        assert len(labels(client, first)) == 3
        assert client.get(f"/api/runs/{first}/episodes").status_code == 200
        client.post(f"/api/runs/{second}/cancel").raise_for_status()
