"""A throwaway PostgreSQL server on a temporary directory, for the tests and the benchmarks.

`initdb` on a fresh directory, `pg_ctl start` on a free loopback port with the socket in the same
directory, a fresh database per test, `pg_ctl stop` at the end. PostgreSQL refuses to run as root:
under root the server runs as the `postgres` user Debian's package creates.
"""

from __future__ import annotations

import glob
import os
import shutil
import signal
import subprocess
import tempfile
import threading
from dataclasses import dataclass, field
from itertools import count
from pathlib import Path

import pytest

from tests.support.servers import free_port

SAMPLE_EVERY_S = 0.2
"""How often `PostgresServer` counts its connections while it runs."""

SUPERUSER = "overseer"


def postgres_bindir() -> Path:
    """Where `initdb` and `pg_ctl` live: on PATH, else Debian's `/usr/lib/postgresql/N/bin`."""
    found = shutil.which("pg_ctl")
    if found:
        return Path(found).resolve().parent
    versions = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"))
    if not versions:
        raise RuntimeError(
            "PostgreSQL is not installed: `make test` installs Debian's `postgresql` package, "
            "or install it yourself (apt-get install postgresql)"
        )
    return Path(versions[-1]).parent


def _as_postgres_user() -> list[str]:
    return ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []


@dataclass
class PostgresServer:
    """One PostgreSQL cluster; `new_database()` hands out an empty database's URL.

    While it runs, a thread counts the cluster's client connections every `SAMPLE_EVERY_S` (and
    `new_database()` counts once more): `peak_connections` is the most seen at once, so a test
    suite can report whether the connections it opens stay bounded.
    """

    root: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="overseer-pg-")))
    port: int = field(default_factory=free_port)
    peak_connections: int = 0
    """The most client connections seen at once, not counting the sampler's own."""
    _names: count = field(default_factory=count)
    _stop_sampling: threading.Event = field(default_factory=threading.Event)
    _sampler: threading.Thread | None = None
    _sample_lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def data(self) -> Path:
        return self.root / "data"

    def _run(self, *args: str) -> None:
        bindir = postgres_bindir()
        command = [*_as_postgres_user(), str(bindir / args[0]), *args[1:]]
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} failed:\n{done.stdout}\n{done.stderr}")

    def start(self) -> PostgresServer:
        if os.geteuid() == 0:
            shutil.chown(self.root, "postgres")
        self._run("initdb", "-D", str(self.data), "-U", SUPERUSER, "--auth=trust",
                  "--encoding=UTF8", "--no-sync")  # fmt: skip
        self.resume()
        self._sampler = threading.Thread(target=self._sample_until_stopped, daemon=True)
        self._sampler.start()
        return self

    def resume(self) -> None:
        """Starts the server on its data (again, after `pause`), on the same port."""
        options = (
            f"-c listen_addresses=127.0.0.1 -c port={self.port} -k {self.root} "
            "-c fsync=off -c synchronous_commit=off -c full_page_writes=off "
            "-c max_connections=300"
        )
        self._run("pg_ctl", "start", "-w", "-D", str(self.data), "-o", options,
                  "-l", str(self.root / "server.log"))  # fmt: skip

    def pause(self) -> None:
        """Stops the server, keeping its data (a database outage; `resume` ends it): every
        connection is cut and new ones are refused."""
        self._run("pg_ctl", "stop", "-D", str(self.data), "-m", "fast", "-t", "30")

    def terminate_connections(self, url: str) -> int:
        """Ends every connection to `url`'s database from the server's side
        (`pg_terminate_backend`, as an administrator or a failover would); returns how many."""
        import psycopg

        database = url.rsplit("/", 1)[1]
        with psycopg.connect(self._dsn(), autocommit=True) as conn:
            rows = conn.execute(
                "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                "WHERE datname = %s AND pid <> pg_backend_pid()",
                (database,),
            ).fetchall()
        return sum(1 for (ended,) in rows if ended)

    def _dsn(self, database: str = "postgres") -> str:
        return f"host=127.0.0.1 port={self.port} user={SUPERUSER} dbname={database}"

    def connections(self, conn) -> int:  # noqa: ANN001 - a psycopg connection
        """The cluster's client connections now, besides `conn`; raises the peak to it."""
        count_now = conn.execute(
            "SELECT count(*) FROM pg_stat_activity "
            "WHERE backend_type = 'client backend' AND pid <> pg_backend_pid()"
        ).fetchone()[0]
        with self._sample_lock:
            self.peak_connections = max(self.peak_connections, count_now)
        return count_now

    def _sample_until_stopped(self) -> None:
        import psycopg

        try:
            with psycopg.connect(self._dsn(), autocommit=True) as conn:
                while not self._stop_sampling.wait(SAMPLE_EVERY_S):
                    self.connections(conn)
        except psycopg.Error:
            pass  # the cluster stopped under it; the peak so far stands

    def stop(self) -> None:
        self._stop_sampling.set()
        if self._sampler is not None:
            self._sampler.join(5)
        pidfile = self.data / "postmaster.pid"
        if pidfile.exists():
            try:
                self._run("pg_ctl", "stop", "-D", str(self.data), "-m", "immediate", "-t", "10")
            except RuntimeError:  # not down in 10 s: the postmaster and its backends go at once
                postmaster = int(pidfile.read_text().split()[0])
                subprocess.run(["pkill", "-KILL", "-P", str(postmaster)], check=False)
                os.kill(postmaster, signal.SIGKILL)
        shutil.rmtree(self.root, ignore_errors=True)

    def url(self, database: str = "postgres") -> str:
        return f"postgresql+psycopg://{SUPERUSER}@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        """Creates an empty database and returns its SQLAlchemy URL."""
        import psycopg

        name = f"overseer_{os.getpid()}_{next(self._names)}"
        with psycopg.connect(self._dsn(), autocommit=True) as conn:
            self.connections(conn)
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)


PEAKS_KEY = "pg_peak_connections"
"""Where a test process leaves its peak: xdist's `workeroutput`, or the config's stash."""
PEAKS = pytest.StashKey[list[int]]()


def record_peak_connections(config: pytest.Config, peak: int) -> None:
    """Hands a test process's peak connections to the terminal summary (`tests/conftest.py`),
    through xdist's `workeroutput` when the process is one of its workers."""
    workeroutput = getattr(config, "workeroutput", None)
    if workeroutput is not None:
        workeroutput[PEAKS_KEY] = peak
    else:
        config.stash.setdefault(PEAKS, []).append(peak)
