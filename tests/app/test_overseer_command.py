"""The `overseer` command: the trainer's and the app's commands; `serve` with a generated token."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from app.cli import build_parser, main
from tests.support.factories import wait_for
from tests.support.servers import REPO, free_port
from trainer.errors import EXIT_USAGE


def test_parser_has_the_trainer_and_app_commands() -> None:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert {"run", "serve", "worker", "replay"} <= set(sub.choices)


@pytest.mark.slow
def test_serve_generates_a_token_and_prints_a_sign_in_link(tmp_path: Path) -> None:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("OVERSEER_")}
    env |= {"PYTHONPATH": str(REPO), "OVERSEER_DATABASE_URL": f"sqlite:///{tmp_path}/o.sqlite"}
    serve = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(port)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        assert serve.stdout is not None
        assert (
            serve.stdout.readline() == f"Overseer is running: open http://127.0.0.1:{port}/runs\n"
        )
        link = serve.stdout.readline().strip()
        match = re.fullmatch(
            rf"sign in with this link: (http://127.0.0.1:{port}/signin\?token=\S+)", link
        )
        assert match, link
        for _ in range(100):
            try:
                response = httpx.get(match.group(1), follow_redirects=False)
                break
            except httpx.TransportError:
                time.sleep(0.1)
        assert response.status_code == 200  # the form, filled in: a press signs in
        token = match.group(1).split("token=", 1)[1]
        response = httpx.post(f"http://127.0.0.1:{port}/signin", data={"token": token})
        assert response.status_code == 303
        assert response.headers["set-cookie"].startswith("overseer_session=")
        assert httpx.get(f"http://127.0.0.1:{port}/api/runs").status_code == 401
        children = subprocess.run(
            ["pgrep", "-P", str(serve.pid), "-f", "app.cli worker"], capture_output=True, text=True
        ).stdout.split()
        assert len(children) == 2  # the workers (beside them, a render process)
        lower = min(os.getpriority(os.PRIO_PROCESS, serve.pid) + 10, 19)
        for child in children:  # at a lower priority than the server, once it has started
            wait_for(lambda c=child: os.getpriority(os.PRIO_PROCESS, int(c)) == lower, 120)
    finally:
        serve.terminate()
        # uvicorn re-raises the SIGTERM it handled once it has shut down cleanly.
        assert serve.wait(20) in (0, -15)
    worker = int(children[0])
    # A worker follows its parent out: within a second once it runs, but a loaded machine may
    # still be importing it when `serve` ends (it watches its parent only once imported).
    for _ in range(600):
        if not Path(f"/proc/{worker}").exists():
            break
        time.sleep(0.1)
    else:
        os.kill(worker, 9)
        raise AssertionError("the worker outlived `overseer serve`")


def test_a_short_token_is_one_line_saying_so(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("OVERSEER_TOKEN", "short")
    assert main(["serve"]) == EXIT_USAGE
    assert capsys.readouterr().err == (
        "overseer: error: OVERSEER_TOKEN must be at least 16 characters; unset it to have one "
        "generated\n"
    )


def test_a_setting_out_of_range_is_one_line_naming_it(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("OVERSEER_PORT", "70000")
    assert main(["serve"]) == EXIT_USAGE
    assert capsys.readouterr().err == (
        "overseer: error: OVERSEER_PORT: Input should be less than or equal to 65535\n"
    )
