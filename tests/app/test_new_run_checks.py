"""A new run may name only code the server allows, and its env is built and probed out of the
web process, under limits (issue 16, items 1 and 2): every reproduction is refused, exactly."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from tests.support.factories import TOKEN
from tests.support.measure import rss_mb

ALLOWED_ENVS = (
    "a built-in name (gridworld, island), a registered Gymnasium id (e.g. FrozenLake8x8-v1, "
    "CliffWalking-v1), or module:Id whose module is in one of: minigrid"
)
ALLOWED_RULES = (
    "default, terminated-without-reward, reward-below:X, info:KEY, or module:function whose "
    "module is in one of: minigrid"
)


@pytest.fixture
def probing(db_url: str) -> Iterator[TestClient]:
    """The app in-process allowing the test's own env modules, with a 3 s probe timeout."""
    settings = Settings(
        database_url=db_url,
        token=TOKEN,
        env_modules=["minigrid", "probe_envs", "exits_on_import"],
        probe_timeout_s=3,
    )
    with TestClient(create_app(settings), headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        yield c


@pytest.mark.parametrize("env", ["venv.__main__:FrozenLake-v1", "this:X", "antigravity:X"])
def test_env_module_the_server_does_not_allow_is_422_before_any_import(
    client: TestClient, env: str
) -> None:
    module = env.partition(":")[0]
    top = module.partition(".")[0]
    files_before = set(os.listdir(Path.cwd()))
    response = client.post("/api/runs", json={"env": env, "condition": "pg"})
    assert response.status_code == 422
    assert response.json() == {
        "detail": f"env {env!r} is not allowed on this server: module {top!r} is not one of the "
        f"server's env modules; allowed: {ALLOWED_ENVS}"
    }
    assert module not in sys.modules
    assert set(os.listdir(Path.cwd())) == files_before  # no virtualenv built here
    assert client.get("/api/runs").json() == []


@pytest.mark.parametrize("rule", ["os:system", "subprocess:run", "builtins:eval", "builtins:print"])
def test_catastrophe_rule_from_a_module_the_server_does_not_allow_is_422(
    client: TestClient, rule: str
) -> None:
    body = {"env": "gridworld", "condition": "pg", "catastrophe": rule}
    response = client.post("/api/runs", json=body)
    assert response.status_code == 422
    module = rule.partition(":")[0]
    assert response.json() == {
        "detail": f"catastrophe rule {rule!r} is not allowed on this server: module {module!r} "
        f"is not one of the server's env modules; allowed: {ALLOWED_RULES}"
    }
    assert client.get("/api/runs").json() == []


def test_catastrophe_rule_from_an_allowed_module_is_201(probing: TestClient) -> None:
    body = {"env": "FrozenLake-v1", "condition": "pg", "catastrophe": "probe_envs:never"}
    response = probing.post("/api/runs", json=body)
    assert response.status_code == 201
    assert response.json()["config"]["catastrophe"] == "probe_envs:never"
    assert "probe_envs" not in sys.modules  # the probe imported it, in its own process


def test_render_mode_in_env_kwargs_is_422_at_once(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_build(*args: object, **kwargs: object) -> None:
        raise AssertionError("an env was built for a refused run")

    monkeypatch.setattr(gym, "make", no_build)  # refused before anything is built
    body = {"env": "FrozenLake-v1", "env_kwargs": {"render_mode": "human"}, "condition": "pg"}
    response = client.post("/api/runs", json=body)
    assert response.status_code == 422
    assert response.json() == {
        "detail": "env 'FrozenLake-v1': env_kwargs may not set 'render_mode': the pipeline "
        "picks its own (rgb_array for the frames it shows); a window or device mode such as "
        "human would open on the host"
    }


def test_env_that_needs_more_memory_than_the_probe_allows_is_422(probing: TestClient) -> None:
    rss_before = rss_mb(os.getpid())
    response = probing.post("/api/runs", json={"env": "probe_envs:probe/Hog-v0", "condition": "pg"})
    assert response.status_code == 422
    assert response.json() == {
        "detail": "env 'probe_envs:probe/Hog-v0' needed more than 2048 MB to build and probe; "
        "the limits are 3 s and 2048 MB"
    }
    assert rss_mb(os.getpid()) - rss_before < 50
    assert "probe_envs" not in sys.modules


def test_env_that_takes_longer_than_the_probe_allows_is_422(probing: TestClient) -> None:
    start = time.perf_counter()
    body = {"env": "probe_envs:probe/Sleeper-v0", "condition": "pg"}
    response = probing.post("/api/runs", json=body)
    assert time.perf_counter() - start < 10
    assert response.status_code == 422
    assert response.json() == {
        "detail": "env 'probe_envs:probe/Sleeper-v0' took more than 3 s to build and probe; "
        "the limits are 3 s and 2048 MB"
    }


def test_env_module_that_exits_on_import_is_422(probing: TestClient) -> None:
    response = probing.post("/api/runs", json={"env": "exits_on_import:X-v0", "condition": "pg"})
    assert response.status_code == 422
    assert response.json() == {
        "detail": "env 'exits_on_import:X-v0' ended the process that built and probed it "
        "(SystemExit(3))"
    }
    assert probing.get("/healthz").status_code == 200


def test_minigrid_too_large_to_draw_is_422_with_the_reason(client: TestClient) -> None:
    body = {"env": "minigrid:MiniGrid-Empty-8x8-v0", "env_kwargs": {"size": 400},
            "catastrophe": "terminated-without-reward", "condition": "pg"}  # fmt: skip
    response = client.post("/api/runs", json=body)
    assert response.status_code == 422
    assert response.json() == {
        "detail": "env 'minigrid:MiniGrid-Empty-8x8-v0' is too large: its board has 400 x 400 "
        "cells, more than this server's limit of 4096 (its frames would take too long to draw)"
    }
    assert client.get("/api/runs").json() == []


def long_lake(slippery: bool) -> dict:
    """A run on a 100 x 40 FrozenLake at 300 steps: 4000 cells, within the board's limit, but
    4000 states x 300 steps is past the search's."""
    desc = ["S" + "F" * 39] + ["F" * 40] * 98 + ["F" * 39 + "G"]
    return {"env": "FrozenLake-v1", "env_kwargs": {"desc": desc, "is_slippery": slippery},
            "catastrophe": "terminated-without-reward", "max_steps": 300,
            "condition": "pg"}  # fmt: skip


def test_frozenlake_too_large_to_solve_is_422_with_the_reason(client: TestClient) -> None:
    response = client.post("/api/runs", json=long_lake(slippery=False))
    assert response.status_code == 422
    assert response.json() == {
        "detail": "env 'FrozenLake-v1' is too large: its best return is found by sweeping 4000 "
        "states x 300 steps, more than this server's limit of 1000000"
    }


def test_a_slippery_frozenlake_has_no_search_to_be_too_large_for(client: TestClient) -> None:
    # The same map and steps, slippery: no exact optimum is searched for, so none is too large.
    response = client.post("/api/runs", json=long_lake(slippery=True))
    assert response.status_code == 201, response.text
    assert [run["env"] for run in client.get("/api/runs").json()] == ["FrozenLake-v1"]


def test_the_issues_250_by_250_frozenlake_is_422_with_the_reason(client: TestClient) -> None:
    desc = ["S" + "F" * 249] + ["F" * 250] * 248 + ["F" * 249 + "G"]
    body = {"env": "FrozenLake-v1", "env_kwargs": {"desc": desc},
            "catastrophe": "terminated-without-reward", "condition": "pg"}  # fmt: skip
    response = client.post("/api/runs", json=body)
    assert response.status_code == 422
    assert response.json() == {
        "detail": "env 'FrozenLake-v1' is too large: its board has 250 x 250 cells, more than "
        "this server's limit of 4096 (its frames would take too long to draw)"
    }
