"""Change signals across processes: SQLite's Unix datagram sockets, PostgreSQL's LISTEN/NOTIFY."""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from app.core.notify import PostgresNotifier, SocketNotifier, get_notifier, signal_folder
from tests.support.servers import REPO, free_port

NOTIFY = (
    "import sys; from app.core.notify import notify_run; notify_run(sys.argv[1], int(sys.argv[2]))"
)


def notify_in_subprocess(url: str, run_id: int) -> None:
    """`notify_run` from a separate process, as the worker sends it."""
    subprocess.run(
        [sys.executable, "-c", NOTIFY, url, str(run_id)],
        env={**os.environ, "PYTHONPATH": str(REPO)},
        check=True,
        timeout=60,
    )  # fmt: skip


async def wait_for_signal(url: str, run_id: int, other_run: int) -> tuple[bool, bool]:
    """(whether the subscription to `run_id` woke, whether the one to `other_run` did)."""
    notifier = get_notifier(url)
    with notifier.subscribe(run_id) as mine, notifier.subscribe(other_run) as other:
        await notifier.listening()  # PostgreSQL's LISTEN connects in the background
        await asyncio.gather(mine.wait(0.01), other.wait(0.01))  # and then wakes everyone once
        await asyncio.to_thread(notify_in_subprocess, url, run_id)
        woke = await mine.wait(10.0)
        return woke, await other.wait(0.2)


def test_sqlite_signal_from_another_process_wakes_its_run_only(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'overseer.sqlite'}"
    assert isinstance(get_notifier(url), SocketNotifier)
    assert asyncio.run(wait_for_signal(url, 7, 8)) == (True, False)


def test_sqlite_signal_skips_a_dead_listener(tmp_path: Path) -> None:
    database = tmp_path / "overseer.sqlite"
    folder = signal_folder(database)
    folder.mkdir()
    (folder / "999999-dead.sock").write_bytes(b"")  # a listener whose process is gone
    get_notifier(f"sqlite:///{database}").notify(3)
    assert not (folder / "999999-dead.sock").exists()
    folder.rmdir()  # it may lie under /tmp (a long pytest path)


def test_blocking_listener_wakes_on_a_signal(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'overseer.sqlite'}"
    listener = get_notifier(url).listener()
    try:
        assert listener.wait(0.05) == set()
        notify_in_subprocess(url, 11)
        started = time.monotonic()
        assert listener.wait(5.0) == {11}
        assert time.monotonic() - started < 1.0
    finally:
        listener.close()


def test_long_database_paths_put_their_sockets_under_tmp(tmp_path: Path) -> None:
    deep = tmp_path / ("d" * 120) / "overseer.sqlite"
    assert str(signal_folder(deep)).startswith("/tmp/overseer-notify-")
    short = Path("/srv/overseer.sqlite")
    assert signal_folder(short) == Path("/srv/overseer.sqlite.notify")


@pytest.fixture(scope="module")
def postgres() -> Iterator[str]:
    """A throwaway PostgreSQL server (run as the `postgres` user when this is root)."""
    initdb = shutil.which("initdb") or "/usr/lib/postgresql/15/bin/initdb"
    if not Path(initdb).exists():
        pytest.skip("PostgreSQL is not installed (apt-get install postgresql)")
    pytest.importorskip("psycopg", reason="pip install 'psycopg[binary]'")
    # Not under pytest's tmp folder: the `postgres` user cannot enter root's.
    home = Path(tempfile.mkdtemp(prefix="overseer-pg-"))
    data = home / "data"
    port = free_port()
    as_postgres = ["su", "postgres", "-c"] if os.geteuid() == 0 else ["sh", "-c"]
    if os.geteuid() == 0:
        shutil.chown(home, "postgres")
    bin_dir = Path(initdb).parent
    subprocess.run(
        [*as_postgres, f"{bin_dir / 'initdb'} -D {data} -A trust -U postgres >/dev/null"],
        check=True,
        timeout=120,
    )
    options = f"-p {port} -k {home} -c listen_addresses=127.0.0.1"
    subprocess.run(
        [*as_postgres, f"{bin_dir / 'pg_ctl'} -D {data} -o '{options}' -w -l {data}.log start"],
        check=True,
        timeout=120,
    )
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run(
            [*as_postgres, f"{bin_dir / 'pg_ctl'} -D {data} -m immediate stop"], timeout=60
        )
        shutil.rmtree(home, ignore_errors=True)


def test_postgres_notify_from_another_process_wakes_its_run_only(postgres: str) -> None:
    assert isinstance(get_notifier(postgres), PostgresNotifier)
    assert asyncio.run(wait_for_signal(postgres, 5, 6)) == (True, False)


def test_postgres_blocking_listener_wakes_on_a_signal(postgres: str) -> None:
    listener = get_notifier(postgres).listener()
    try:
        notify_in_subprocess(postgres, 12)
        assert listener.wait(5.0) == {12}
        assert listener.wait(0.05) == set()
    finally:
        listener.close()
