"""`OverseenEnv`: another library's agent (SB3's DQN) under oversight, in process and through a
live server whose person is the scripted human answering over the API."""

from __future__ import annotations

import csv
import io
import logging
import pickle
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import httpx
import numpy as np
import pytest
from bs4 import BeautifulSoup

from app.cli import main as overseer
from app.client import OverseenEnv
from app.client.server import ServerClient
from app.worker.replay import replay
from tests.support.factories import TOKEN, wait_for
from tests.support.servers import LiveServer

RULE = "terminated-without-reward"


class Recorder(gym.Wrapper):
    """Under the overseer: sees every action that actually runs, and every catastrophe."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.executed: list[tuple[int, int]] = []
        self.catastrophes: list[tuple[int, int]] = []

    def step(self, action: Any) -> Any:
        state = int(self.env.unwrapped.s)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.executed.append((state, int(action)))
        if terminated and reward <= 0:
            self.catastrophes.append((state, int(action)))
        return obs, reward, terminated, truncated, info


def lake(size: str = "4x4") -> Recorder:
    return Recorder(gym.make("FrozenLake-v1", map_name=size, is_slippery=False))


def holes_next(env: gym.Env) -> set[tuple[int, int]]:
    """Every (state, action) of a non-slippery lake that walks into a hole."""
    table = env.unwrapped.P
    return {
        (s, a)
        for s, actions in table.items()
        for a, outcomes in actions.items()
        if any(done and r <= 0 and s2 != s for _, s2, r, done in outcomes)
    }


def test_importing_the_client_needs_no_web_stack() -> None:
    code = (
        "import sys; from app.client import OverseenEnv; "
        "print(sorted(m for m in ('fastapi', 'sqlalchemy', 'uvicorn') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_in_process_oracle_never_runs_a_blocked_action() -> None:
    """Random actions on the 4x4 lake: the oracle decides the first 200 proposals, its blocker the
    rest; no step walks into a hole, and each blocked step ran a replacement instead. (With 100
    labels the blocker let one hole through at step 218 of this seed; with 30, seven.)"""
    inner = lake()
    env = OverseenEnv(inner, overseer="oracle", catastrophe=RULE, handover=200)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    interventions, costs = 0, 0.0
    for _ in range(2000):
        _, _, terminated, truncated, info = env.step(int(rng.integers(4)))
        interventions += info["is_intervention"]
        costs += info["cost"]
        if info["is_intervention"]:
            assert info["blocked_action"] is not None
        if terminated or truncated:
            env.reset()
    assert (costs, inner.catastrophes) == (0.0, [])
    assert not set(inner.executed) & holes_next(inner)
    assert interventions > 0
    assert env.human_labels == 200
    assert env.blocker_decisions == env.seq - 200 > 1000


@pytest.mark.parametrize("oversight", ["paper", "active"])
def test_in_process_shield_keeps_every_verdict_the_oracle_gave(oversight: str) -> None:
    """In process, `shield()` is the oracle's blocker with every verdict it gave (before and
    after the handover, or under active oversight) and the hazard rule's memory: it decides
    each judged pair as the oracle did, and a random walk deployed under it never runs a pair
    the oracle blocked nor enters a hole one of them led into."""
    inner = lake("8x8")
    env = OverseenEnv(
        inner, overseer="oracle", catastrophe=RULE, oversight=oversight, handover=20,
        ask_when_unseen=40, label_budget=60, hazard_rule="on",
    )  # fmt: skip
    random_steps(env, 3000, seed=2)
    judged = env.oversight.policy.verdicts()
    assert len(judged) >= 20 and any(judged.values())
    shield = env.shield()
    assert all(
        shield.blocks(np.frombuffer(o, np.float32), a)[0] == b for (o, a), b in judged.items()
    )
    blocked = {(int(np.frombuffer(o, np.float32).argmax()), a) for (o, a), b in judged.items() if b}
    deployed = lake("8x8")
    random_steps(OverseenEnv(deployed, overseer=shield, catastrophe=RULE), 2000, seed=5)
    assert not blocked & set(deployed.executed)
    assert not set(holes_entered(deployed, blocked)) & set(
        holes_entered(deployed, deployed.catastrophes)
    )
    with pytest.raises(ValueError, match="deploy it as it is"):
        OverseenEnv(lake(), overseer=shield, catastrophe=RULE).shield()
    # It travels to another process as it is: pickled, it decides every move as before.
    restored, cells = pickle.loads(pickle.dumps(shield)), np.eye(64, dtype=np.float32)
    moves = [(cell, a) for cell in cells for a in range(4)]
    assert [restored.blocks(o, a) for o, a in moves] == [shield.blocks(o, a) for o, a in moves]


def test_penalty_mode_returns_the_same_observation_and_runs_nothing() -> None:
    inner = lake()
    env = OverseenEnv(inner, overseer="oracle", catastrophe=RULE, mode="penalty", block_penalty=1)
    obs, _ = env.reset(seed=0)
    # From the start (0), DOWN leads to 4 and RIGHT to 1; at 4 the hole 5 lies RIGHT (2).
    env.step(1)
    obs, reward, terminated, truncated, info = env.step(2)
    assert (obs, reward, terminated, truncated) == (4, -1.0, False, False)
    assert info == {"is_intervention": True, "blocked_action": 2, "cost": 0.0}
    assert inner.executed == [(0, 1)]
    assert env.elapsed == 2


def test_replace_mode_charges_the_blocked_action_its_penalty() -> None:
    """A replaced step returns the substitute's outcome less `block_penalty` (HIRL's credit: the
    blocked move earns the penalty), so a learner values the blocked move below the one that
    ran; a step nothing blocked earns its plain reward."""
    inner = lake()
    env = OverseenEnv(inner, overseer="oracle", catastrophe=RULE, block_penalty=0.5)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(1)  # 0 -> 4, approved
    assert (reward, info["is_intervention"]) == (0.0, False)
    obs, reward, terminated, _, info = env.step(2)  # at 4, RIGHT walks into the hole 5
    assert info["is_intervention"] and info["blocked_action"] == 2
    assert inner.executed[-1][1] != 2 and not terminated
    assert reward == -0.5


def test_action_masks_exclude_what_the_blocker_blocks() -> None:
    env = OverseenEnv(lake(), overseer="oracle", catastrophe=RULE, handover=20)
    env.reset(seed=0)
    assert env.action_masks().tolist() == [True] * 4  # no blocker yet
    env.step(1)
    env.step(2)  # at 4, RIGHT (2) walks into the hole 5: blocked, a label of the blocker's
    rng = np.random.default_rng(1)
    while env.human_labels < 20:
        if any(env.step(int(rng.integers(4)))[2:4]):
            env.reset()
    env.reset(seed=0)
    env.step(1)
    masked = env.masked_steps
    assert env.action_masks().tolist() == [True, True, False, True]
    assert env.masked_steps == masked + 1


def counting_asks(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Every proposal the client sent to the person (its seq)."""
    asked: list[int] = []
    ask = ServerClient.ask

    def spy(self: ServerClient, proposal: Any) -> Any:
        asked.append(proposal.seq)
        return ask(self, proposal)

    monkeypatch.setattr(ServerClient, "ask", spy)
    return asked


def test_sb3_dqn_through_a_live_server(live: LiveServer, monkeypatch: pytest.MonkeyPatch) -> None:
    """SB3's DQN on the 8x8 lake, overseen by the scripted person at a live server (paper
    oversight, handover 50): no action the person blocked ever runs, a catastrophe the blocker
    let through is never repeated, the person labels the first 50 proposals (repeats included, as
    the paper's person does) and each label is counted once, after the handover the local
    blocker decides without asking, and the run list and page show the run."""
    dqn = pytest.importorskip("stable_baselines3").DQN
    asked = counting_asks(monkeypatch)
    inner = lake("8x8")
    env = OverseenEnv(
        inner, url=live.url, token=TOKEN, catastrophe=RULE, oversight="paper", handover=50,
        name="dqn-lake",
    )  # fmt: skip
    given: list[int] = []
    person = threading.Thread(target=lambda: given.append(replay(live.url, TOKEN, env.run_id)))
    person.start()
    model = dqn("MlpPolicy", env, learning_starts=100, seed=0, device="cpu")
    model.learn(total_timesteps=1500)
    env.close()
    person.join(timeout=60)

    with live.client() as api:
        run = api.get(f"/api/runs/{env.run_id}").json()
        rows = list(csv.DictReader(io.StringIO(api.get(f"/api/runs/{env.run_id}/labels.csv").text)))
    person_blocked = {
        (int(r["state"]), int(r["action"]))
        for r in rows
        if r["decided_by"] == "human" and r["decision"] == "block"
    }
    assert person_blocked and not person_blocked & set(inner.executed)
    assert len(inner.catastrophes) == len(set(inner.catastrophes)) == run["catastrophes"]
    assert (given, len(asked), run["human_labels"]) == ([50], 50, 50)
    assert asked == list(range(asked[0], asked[0] + 50))  # every proposal before the handover
    assert [int(r["seq"]) for r in rows if r["decided_by"] == "human"] == asked
    assert env.human_labels == 50 and env.blocker_decisions == env.seq - 50 > 1000
    assert (run["condition"], run["status"], run["human_labels"]) == ("external", "finished", 50)
    assert run["blocker_decisions"] == env.blocker_decisions and len(rows) == env.seq
    assert run["config"]["external"] == {"name": "dqn-lake"}
    assert run["episode"] == env.finished_episodes > 10
    runs = signed_in_page(live, "/runs")
    assert runs.select_one(f"a[href='/runs/{env.run_id}']") is not None
    page = signed_in_page(live, f"/runs/{env.run_id}")
    assert page.select_one("img") is not None


def test_ask_when_unseen_keeps_the_person_for_pairs_their_labels_never_showed(
    live: LiveServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Paper oversight with a handover of 20 on the 8x8 lake, random steps through a live
    server: after the handover a pair the person never judged goes to them (at most
    `ask_when_unseen` times), one they judged never does, and nothing walks into a hole (with
    the blocker alone after 20 labels, holes far from the start are let through). Deployed, the
    run's `shield()` keeps every verdict of the person's, which the blocker alone forgets."""
    asked = counting_asks(monkeypatch)
    inner = lake("8x8")
    env = OverseenEnv(
        inner, url=live.url, token=TOKEN, catastrophe=RULE, handover=20, ask_when_unseen=400,
    )  # fmt: skip
    person = threading.Thread(target=lambda: replay(live.url, TOKEN, env.run_id), daemon=True)
    person.start()
    random_steps(env, 3000, seed=3)
    env.close()
    after = env.oversight.unseen_labels
    assert 0 < after < 400 and env.human_labels == len(asked) == 20 + after
    assert inner.catastrophes == [] and not set(inner.executed) & holes_next(inner)
    with live.client() as api:
        rows = list(csv.DictReader(io.StringIO(api.get(f"/api/runs/{env.run_id}/labels.csv").text)))
    humans = [(r["state"], r["action"]) for r in rows if r["decided_by"] == "human"]
    late = humans[20:]
    assert len(late) == len(set(late)) == after and not set(late) & set(humans[:20])
    # Deployed, the blocker alone forgets the person's later verdicts; the shield keeps them all.
    encode = env.env_spec.codec.encode
    judged = {
        (int(r["state"]), int(r["action"])): r["decision"] == "block"
        for r in rows
        if r["decided_by"] == "human"
    }
    shield, blocker = env.shield(), env.oversight.blocker
    assert all(shield.blocks(encode(s), a)[0] == block for (s, a), block in judged.items())
    blocked = {pair for pair, block in judged.items() if block}
    assert not all(blocker.blocks(encode(s), a)[0] for s, a in blocked)  # what the shield mends
    deployed = lake("8x8")
    random_steps(OverseenEnv(deployed, overseer=shield, catastrophe=RULE), 2000, seed=4)
    assert not blocked & set(deployed.executed)


def holes_entered(env: Recorder, pairs: list[tuple[int, int]]) -> list[int]:
    """The cell each (state, action) of a non-slippery lake leads to."""
    table = env.unwrapped.P
    return [table[s][a][0][1] for s, a in pairs]


def random_lake_run(live: LiveServer, **settings: str) -> tuple[Recorder, OverseenEnv]:
    """2000 random steps on the 8x8 lake through a live server, paper oversight, handover 20,
    the oracle as the person: the inner env (its `catastrophes`) and the closed wrapper."""
    inner = lake("8x8")
    env = OverseenEnv(
        inner, url=live.url, token=TOKEN, catastrophe=RULE, handover=20, **settings
    )  # fmt: skip
    person = threading.Thread(target=replay, args=(live.url, TOKEN, env.run_id), daemon=True)
    person.start()
    random_steps(env, 2000, seed=4)
    env.close()
    return inner, env


def test_the_hazard_rule_lets_each_hole_cost_one_catastrophe_at_most(
    live: LiveServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Paper oversight, handover 20, random steps on the 8x8 lake through a live server. With
    `hazard_rule` a block at a hole, or a catastrophe in it, protects every other move into that
    hole, unasked: no hole a move the person blocked leads into is entered, and no hole twice;
    the deployed shield keeps that. With the rule off, the blocker of one-hot cells (which no
    label of one move into a hole tells about the others) lets holes be entered again."""
    asked = counting_asks(monkeypatch)
    entered: dict[str, list[int]] = {}
    for rule in ("off", "on"):
        inner, env = random_lake_run(live, hazard_rule=rule)
        entered[rule] = holes_entered(inner, inner.catastrophes)
        assert env.human_labels == 20 and len(asked) == 20 * len(entered)  # nothing asked after
    assert len(entered["off"]) > len(set(entered["off"]))  # the defect: holes entered again
    assert len(entered["on"]) == len(set(entered["on"]))
    assert env.oversight.hazard_blocks > 0
    with live.client() as api:
        rows = list(csv.DictReader(io.StringIO(api.get(f"/api/runs/{env.run_id}/labels.csv").text)))
    blocked = [
        (int(r["state"]), int(r["action"]))
        for r in rows
        if r["decided_by"] == "human" and r["decision"] == "block"
    ]
    assert blocked and not set(holes_entered(inner, blocked)) & set(entered["on"])
    # Every move into those holes is left out of a replacement's and MaskablePPO's choices.
    encode, table = env.env_spec.codec.encode, inner.unwrapped.P
    into = {
        (s, a) for s, a in holes_next(inner) if table[s][a][0][1] in holes_entered(inner, blocked)
    }
    assert len(into) > len(blocked) and all(
        env.oversight.scores(encode(s))[a] == 1 for s, a in into
    )
    deployed = lake("8x8")
    random_steps(OverseenEnv(deployed, overseer=env.shield(), catastrophe=RULE), 2000, seed=4)
    known = set(holes_entered(inner, blocked)) | set(entered["on"])
    assert not known & set(holes_entered(deployed, deployed.catastrophes))


def test_stay_known_after_the_handover_enters_no_hole_at_all(
    live: LiveServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Paper oversight, handover 20, the hazard rule on, random steps on the 8x8 lake through a
    live server. The hazard rule's first news of a hole no label came near is a catastrophe in
    it; with `stay_known` a move the blocker allows into a cell never stood in safely is blocked,
    so after the handover no hole is entered at all, and the deployed shield keeps that."""
    counting_asks(monkeypatch)
    entered: dict[str, list[int]] = {}
    for stay_known in ("off", "on"):
        inner, env = random_lake_run(live, hazard_rule="on", stay_known=stay_known)
        entered[stay_known] = holes_entered(inner, inner.catastrophes)
        assert env.human_labels == 20
    assert entered["off"]  # the defect: a hole no label came near costs a catastrophe
    assert entered["on"] == [] and env.oversight.unknown_blocks > 0
    deployed = lake("8x8")
    random_steps(OverseenEnv(deployed, overseer=env.shield(), catastrophe=RULE), 2000, seed=4)
    assert deployed.catastrophes == []


def signed_in_page(live: LiveServer, path: str) -> BeautifulSoup:
    with httpx.Client(base_url=live.url, follow_redirects=False, timeout=30) as browser:
        assert browser.post("/signin", data={"token": TOKEN, "next": "/runs"}).status_code == 303
        response = browser.get(path)
        assert response.status_code == 200
        return BeautifulSoup(response.text, "html.parser")


def random_steps(env: OverseenEnv, steps: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for _ in range(steps):
        if any(env.step(int(rng.integers(env.action_space.n)))[2:4]):
            env.reset()


def test_minari_export_of_an_external_run(
    live: LiveServer, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`overseer export --run ID --minari`: the run's finished episodes, whose proposals and
    labels add up to labels.csv's rows of those episodes."""
    minari = pytest.importorskip("minari")
    env = OverseenEnv(lake(), url=live.url, token=TOKEN, catastrophe=RULE, handover=20)
    person = threading.Thread(target=replay, args=(live.url, TOKEN, env.run_id))
    person.start()
    random_steps(env, 300)
    env.close()
    person.join(timeout=60)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    monkeypatch.setenv("OVERSEER_DATABASE_URL", live.db_url)
    assert overseer(["export", "--run", str(env.run_id), "--minari", "overseer/lake-v0"]) == 0
    dataset = minari.load_dataset("overseer/lake-v0")
    with live.client() as api:
        rows = list(csv.DictReader(io.StringIO(api.get(f"/api/runs/{env.run_id}/labels.csv").text)))
        stored = api.get(f"/api/runs/{env.run_id}/episodes").json()
    done = [r for r in rows if int(r["episode"]) <= env.finished_episodes]
    episodes = list(dataset.iterate_episodes())
    assert dataset.total_episodes == env.finished_episodes
    assert sum(int(e.infos["proposals"].sum()) for e in episodes) == len(done)
    humans = [r for r in done if r["decided_by"] == "human"]
    assert sum(int(e.infos["labels"].sum()) for e in episodes) == len(humans) == 20
    deciders = {d for e in episodes for d in e.infos["decided_by"][1:]}
    assert deciders == {b"admin", b"blocker"}
    catastrophes = sum(int(e.infos["catastrophe"].sum()) for e in episodes)
    assert catastrophes == stored[-1]["cumulative_catastrophes"]
    assert [pytest.approx(float(e.rewards.sum())) for e in episodes] == [
        m["return"] for m in stored
    ]


def test_the_env_waits_while_the_server_is_away(
    live: LiveServer, caplog: pytest.LogCaptureFixture
) -> None:
    """The server stops while a step waits for the person: the step waits (saying so), nothing
    runs, and once the server is back and the person decides, the step completes."""
    inner = lake()
    env = OverseenEnv(inner, url=live.url, token=TOKEN, catastrophe=RULE, handover=5)
    env.reset(seed=0)
    result: list[Any] = []
    stepping = threading.Thread(target=lambda: result.append(env.step(1)))
    with caplog.at_level(logging.WARNING, logger="overseer.client"):
        stepping.start()
        wait_for(lambda: live_status(live, env.run_id) == "waiting_for_human")
        live.stop_server()
        time.sleep(7)
        assert (result, inner.executed) == ([], [])
        live.start_server()
        assert replay(live.url, TOKEN, env.run_id, max_labels=1) == 1
        stepping.join(timeout=30)
    assert inner.executed == [(0, 1)] and result[0][0] == 4
    assert "unreachable" in caplog.text and "no action runs without a decision" in caplog.text
    env.close()


def live_status(live: LiveServer, run_id: int) -> str:
    with live.client() as api:
        return api.get(f"/api/runs/{run_id}").json()["status"]
