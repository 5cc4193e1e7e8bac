"""Fixtures sized to their cost: a fresh database per in-process test, a live server per module."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from apptools import TOKEN, serve_live
from fastapi.testclient import TestClient

from app.db import upgrade_database
from app.devserver import LiveServer
from app.main import create_app
from app.settings import Settings


@pytest.fixture
def db_url(tmp_path: Path) -> str:
    url = f"sqlite:///{tmp_path / 'overseer.sqlite'}"
    upgrade_database(url)
    return url


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    """The app in-process on a fresh database, with the token as a Bearer header."""
    app = create_app(Settings(database_url=db_url, token=TOKEN))
    with TestClient(app, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        yield c


@pytest.fixture
def anon(db_url: str) -> Iterator[TestClient]:
    """The app in-process with no credentials (a browser before sign-in)."""
    app = create_app(Settings(database_url=db_url, token=TOKEN))
    with TestClient(app, follow_redirects=False) as c:
        yield c


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A live server shared by a test module."""
    yield from serve_live(tmp_path_factory.mktemp("live"))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):  # noqa: ANN201
    """A failing test that used a live server reports the server's and the workers' logs."""
    outcome = yield
    report = outcome.get_result()
    server = getattr(item, "funcargs", {}).get("live")
    if report.failed and isinstance(server, LiveServer):
        report.sections.append(("live server and worker logs", server.logs()))
