"""Fixtures sized to their cost: a fresh database per in-process test, a live server per module."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.core.db import dispose_engine, upgrade_database
from app.core.notify import close_notifier
from app.main import create_app
from app.settings import Settings
from tests.support.factories import TOKEN, serve_live
from tests.support.postgres import PostgresServer, record_peak_connections
from tests.support.servers import LiveServer

ENGINES = ("sqlite", "postgresql")
"""Every test of the web app and the worker runs on a real SQLite file and a real PostgreSQL."""


@pytest.fixture(scope="session")
def postgres(request: pytest.FixtureRequest) -> Iterator[PostgresServer]:
    """One throwaway PostgreSQL cluster for the whole test session, started when first needed.
    A SIGTERM to the test run still stops it (as an interrupt, so the teardown runs)."""
    server = PostgresServer().start()
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield server
    finally:
        signal.signal(signal.SIGTERM, previous)
        server.stop()
        record_peak_connections(request.config, server.peak_connections)


def release(url: str) -> None:
    """This process lets go of the database: its engine's pooled connections and its notifier."""
    dispose_engine(url)
    close_notifier(url)


def fresh_database(request: pytest.FixtureRequest, engine: str, tmp: Path) -> str:
    """The URL of an empty, migrated database on `engine`, released when the fixture that asked
    for it ends (so connections stay bounded however many tests run)."""
    if engine == "sqlite":
        url = f"sqlite:///{tmp / 'overseer.sqlite'}"
    else:
        url = request.getfixturevalue("postgres").new_database()
    request.addfinalizer(lambda: release(url))
    upgrade_database(url)
    return url


@pytest.fixture
def sqlite_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """For the tests of what only SQLite has (pragmas, BEGIN IMMEDIATE)."""
    return fresh_database(request, "sqlite", tmp_path)


@pytest.fixture(params=ENGINES)
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    return fresh_database(request, request.param, tmp_path)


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


@pytest.fixture(scope="module", params=ENGINES)
def live(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """A live server and worker shared by a test module, on each engine."""
    tmp = tmp_path_factory.mktemp("live")
    yield from serve_live(tmp, fresh_database(request, request.param, tmp))


@pytest.fixture(scope="module", params=ENGINES)
def server(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """A real uvicorn server and no worker, shared by a test module, on each engine: what a client
    on the network talks to (the test writes rows and signals as a worker would)."""
    tmp = tmp_path_factory.mktemp("server")
    live = LiveServer(tmp, token=TOKEN, database_url=fresh_database(request, request.param, tmp))
    live.start_server()
    try:
        yield live
    finally:
        live.stop()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):  # noqa: ANN201
    """A failing test that used a live server reports the server's and the workers' logs."""
    outcome = yield
    report = outcome.get_result()
    server = getattr(item, "funcargs", {}).get("live")
    if report.failed and isinstance(server, LiveServer):
        report.sections.append(("live server and worker logs", server.logs()))
