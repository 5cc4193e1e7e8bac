"""A run's best return (the reward chart's top) is searched for in a child process under limits,
never in a page view (issue 16): gridworld at 100 000 steps took hours, a 250 x 250 FrozenLake
81 s for three views. The page says "computing..." until it is known, "too large to compute"
when a limit stopped the search."""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import pytest
from bs4 import BeautifulSoup

from app.core.db import upgrade_database
from tests.app.conftest import release
from tests.support.factories import TOKEN, add_run
from tests.support.servers import LiveServer
from tests.support.streams import StreamReader
from trainer.envs import resolve_env
from trainer.envs.registry import spec_optimum

SEARCH_LIMIT_S = 3
LAKE = {"env_kwargs": {"is_slippery": False}, "catastrophe": "terminated-without-reward"}


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A real server, no worker, whose searches may take `SEARCH_LIMIT_S` each."""
    server = LiveServer(
        tmp_path_factory.mktemp("best-return"),
        token=TOKEN,
        settings={"OVERSEER_BEST_RETURN_TIMEOUT_S": str(SEARCH_LIMIT_S)},
    )
    upgrade_database(server.db_url)
    server.start_server()
    try:
        yield server
    finally:
        server.stop()
        release(server.db_url)


@pytest.fixture(scope="module")
def browser(live: LiveServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=live.url, timeout=60) as client:
        signed_in = client.post("/signin", data={"token": TOKEN, "next": "/runs"})
        assert signed_in.status_code == 303
        yield client


def best_return_label(browser: httpx.Client, run_id: int) -> str | None:
    page = browser.get(f"/runs/{run_id}")
    assert page.status_code == 200
    label = BeautifulSoup(page.text, "html.parser").select_one("#best-return")
    return label.get_text(strip=True) if label is not None else None


def label_once_found(browser: httpx.Client, run_id: int, wait_s: float = 240.0) -> str | None:
    """The label once it no longer says "computing..." (the child may take a minute to start on
    a loaded machine)."""
    deadline = time.monotonic() + wait_s
    while (label := best_return_label(browser, run_id)) == "best return: computing...":
        assert time.monotonic() < deadline, "the search neither ended nor was stopped"
        time.sleep(0.5)
    return label


def test_a_slow_best_return_does_not_hold_the_page(live: LiveServer, browser: httpx.Client) -> None:
    run_id = add_run(live.db_url, config={"max_steps": 100_000})
    started = time.perf_counter()
    label = best_return_label(browser, run_id)
    took = time.perf_counter() - started
    assert label == "best return: computing..."
    assert took < 5.0  # the search itself takes hours
    # A second view does not start a second search, nor wait for the first.
    assert best_return_label(browser, run_id) == "best return: computing..."


def test_a_search_past_its_time_limit_is_too_large_to_compute(
    live: LiveServer, browser: httpx.Client
) -> None:
    run_id = add_run(live.db_url, config={"max_steps": 100_000})
    assert label_once_found(browser, run_id) == "best return: too large to compute"
    assert "best return of" in live.logs() and "not found: time" in live.logs()


def test_an_open_page_shows_the_best_return_once_found(live: LiveServer) -> None:
    """Without waiting for the run's next episode (a person may be deciding for minutes)."""
    run_id = add_run(live.db_url, status="running", config={"max_steps": 2000})
    reader = StreamReader(live.url, TOKEN, run_id)
    reader.start()
    try:
        assert reader.opened.wait(15) and reader.status == 200, reader.error
        _, first = reader.wait_for(lambda e: e[0] == "message", timeout=15)
        assert "best return: computing..." in first
        with httpx.Client(base_url=live.url, timeout=60) as browser:
            browser.post("/signin", data={"token": TOKEN, "next": "/runs"})
            assert label_once_found(browser, run_id) == "best return: 45"
        _, data = reader.wait_for(lambda e: "best return: 45" in e[1], timeout=3.0)
        label = BeautifulSoup(data, "html.parser").select_one("#best-return")
        assert label is not None and label.get_text(strip=True) == "best return: 45"
    finally:
        reader.close()


def test_a_table_envs_best_return_is_found_in_the_child(
    live: LiveServer, browser: httpx.Client
) -> None:
    run_id = add_run(live.db_url, env="FrozenLake-v1", config=LAKE)
    assert label_once_found(browser, run_id) == "best return: 1"


def test_a_built_in_world_at_its_own_time_limit_is_known_at_once(
    live: LiveServer, browser: httpx.Client
) -> None:
    run_id = add_run(live.db_url, config={})
    assert best_return_label(browser, run_id) == "best return: 45"


def test_an_env_without_an_exact_optimum_shows_no_label(
    live: LiveServer, browser: httpx.Client
) -> None:
    config = {"catastrophe": "terminated-without-reward"}
    run_id = add_run(live.db_url, env="minigrid:MiniGrid-LavaGapS5-v0", config=config)
    assert best_return_label(browser, run_id) is None


def test_a_spec_built_without_its_optimum_says_it_has_one_to_find() -> None:
    long = resolve_env("gridworld", max_steps=100_000, optimum=False)
    assert (long.optimum, long.optimum_deferred) == (None, True)
    lake = resolve_env("FrozenLake-v1", LAKE["env_kwargs"], LAKE["catastrophe"], optimum=False)
    assert (lake.optimum, lake.optimum_deferred) == (None, True)
    assert spec_optimum(**lake.settings()) == 1.0
    lava = resolve_env("minigrid:MiniGrid-LavaGapS5-v0", None, "terminated-without-reward")
    assert resolve_env("gridworld", optimum=False).optimum == 45.0
    assert (lava.optimum, lava.optimum_deferred) == (None, False)
