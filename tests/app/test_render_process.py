"""Frames are drawn in render processes under time and memory limits: many at once on a fresh
server draw without an error on every kind of env, and a frame past a limit is a 503 that says
why, with the server still answering."""

from __future__ import annotations

import io
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from PIL import Image

from app.core.db import upgrade_database
from app.live.frames import render_frame, spec_key
from app.live.renderer import Renderer, RenderError
from tests.app.conftest import release
from tests.support.factories import TOKEN, add_proposal, add_run
from tests.support.servers import LiveServer
from trainer.envs import resolve_env

AT_ONCE = 20
ENVS = {
    # env: (catastrophe rule, an action that keeps the agent safe wherever it is)
    "gridworld": (None, 0),
    "island": (None, 0),
    "FrozenLake8x8-v1": ("terminated-without-reward", 0),
    "minigrid:MiniGrid-LavaGapS5-v0": ("terminated-without-reward", 0),
    "CliffWalking-v1": ("reward-below:-50", 0),
    "Taxi-v4": ("reward-below:-5", 0),
}


@pytest.fixture
def fresh_server(tmp_path: Path) -> Iterator[LiveServer]:
    """A real server on SQLite, no worker, nothing drawn yet (pygame's first use is the racy
    one: its modules are imported lazily, and two threads importing at once broke FrozenLake)."""
    live = LiveServer(tmp_path, token=TOKEN)
    upgrade_database(live.db_url)
    live.start_server()
    try:
        yield live
    finally:
        live.stop()
        release(live.db_url)


@pytest.mark.slow
@pytest.mark.parametrize("env", ENVS)
def test_twenty_frames_at_once_all_draw(fresh_server: LiveServer, env: str) -> None:
    rule, safe = ENVS[env]
    config = {"env_kwargs": {}, "catastrophe": rule, "max_steps": 0}
    run_id = add_run(fresh_server.db_url, env=env, config=config)
    # Each proposal a different situation, so every request draws (none is served from a cache).
    ids = [
        add_proposal(fresh_server.db_url, run_id, seq=k, state=0, action=1, executed=[safe] * k)
        for k in range(AT_ONCE)
    ]

    def fetch(proposal_id: int) -> tuple[int, bytes]:
        with httpx.Client(headers={"Authorization": f"Bearer {TOKEN}"}, timeout=120) as c:
            got = c.get(f"{fresh_server.url}/api/proposals/{proposal_id}/frame.png")
            return got.status_code, got.content

    with ThreadPoolExecutor(AT_ONCE) as pool:
        answers = list(pool.map(fetch, ids))
    assert [status for status, _ in answers] == [200] * AT_ONCE, answers[0][1][:300]
    expected = render_frame(spec_key(resolve_env(env, None, rule)), 0, (safe,) * 3, 1, "pending")
    assert answers[3][1] == expected  # the same PNG the drawing code gives in this process
    assert Image.open(io.BytesIO(answers[0][1])).format == "PNG"


def test_a_frame_past_the_time_limit_is_refused_and_the_next_one_draws() -> None:
    renderer = Renderer(1, timeout_s=0.001, memory_mb=512)
    spec = spec_key(resolve_env("gridworld"))
    try:
        renderer.warm()
        with pytest.raises(RenderError, match=r"^drawing took more than 0.001 s \(the limit\)$"):
            renderer.frame(spec, 0, [1], 2, "pending", None, None)
        renderer.timeout_s = 60.0
        png = renderer.frame(spec, 0, [1], 2, "pending", None, None)
    finally:
        renderer.close()
    assert png == render_frame(spec, 0, (1,), 2, "pending")


def test_a_frame_past_the_memory_limit_is_refused() -> None:
    # A Minigrid of size 120 draws a 3840 x 3840 board: 44 MB of pixels and more to encode.
    spec = spec_key(
        resolve_env("minigrid:MiniGrid-Empty-8x8-v0", {"size": 120}, "terminated-without-reward")
    )
    renderer = Renderer(1, timeout_s=120.0, memory_mb=64)
    try:
        with pytest.raises(RenderError, match="more memory than the render process's limit"):
            renderer.frame(spec, 0, [], 2, "pending", None, None)
    finally:
        renderer.close()


def test_render_processes_end_with_the_renderer(tmp_path: Path) -> None:
    renderer = Renderer(2, timeout_s=60.0, memory_mb=512)
    renderer.warm()
    child = renderer._idle.queue[-1].process
    renderer.close()
    assert child.poll() is not None


def test_served_frozen_lake_frames_leave_no_xdg_complaint_in_the_log(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """pygame drawing without a display logged `XDG_RUNTIME_DIR is invalid` for frames (549
    lines in one server log): FrozenLake frames served by a server started without the
    variable leave none in its log, which holds its render processes' stderr too."""
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)  # as a container or a service has it
    live = LiveServer(tmp_path, token=TOKEN)
    upgrade_database(live.db_url)
    live.start_server()
    try:
        config = {"env_kwargs": {}, "catastrophe": "terminated-without-reward", "max_steps": 0}
        run_id = add_run(live.db_url, env="FrozenLake8x8-v1", config=config)
        ids = [
            add_proposal(live.db_url, run_id, seq=k, state=0, action=1, executed=[0] * k)
            for k in range(3)
        ]
        with httpx.Client(headers={"Authorization": f"Bearer {TOKEN}"}, timeout=120) as c:
            answers = [c.get(f"{live.url}/api/proposals/{i}/frame.png") for i in ids]
    finally:
        live.stop()
        release(live.db_url)
    assert [a.status_code for a in answers] == [200] * 3
    assert all(Image.open(io.BytesIO(a.content)).format == "PNG" for a in answers)
    log = (tmp_path / "server.log").read_text(errors="replace")
    assert "XDG_RUNTIME_DIR" not in log, log[-2000:]
