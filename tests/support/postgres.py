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
from dataclasses import dataclass, field
from itertools import count
from pathlib import Path

from tests.support.servers import free_port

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
    """One PostgreSQL cluster; `new_database()` hands out an empty database's URL."""

    root: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="overseer-pg-")))
    port: int = field(default_factory=free_port)
    _names: count = field(default_factory=count)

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
        options = (
            f"-c listen_addresses=127.0.0.1 -c port={self.port} -k {self.root} "
            "-c fsync=off -c synchronous_commit=off -c full_page_writes=off "
            "-c max_connections=300"
        )
        self._run("pg_ctl", "start", "-w", "-D", str(self.data), "-o", options,
                  "-l", str(self.root / "server.log"))  # fmt: skip
        return self

    def stop(self) -> None:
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
        dsn = f"host=127.0.0.1 port={self.port} user={SUPERUSER} dbname=postgres"
        with psycopg.connect(dsn, autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)
