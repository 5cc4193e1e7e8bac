"""The database engine and sessions, on SQLite (the embedded default) or PostgreSQL.

On SQLite the server and the worker processes share one file, so every connection runs in WAL mode
(readers never wait for the writer) with a busy timeout (a writer waits for the lock instead of
failing), and write transactions start with `BEGIN IMMEDIATE` (they take the write lock up front, so
two writers never deadlock upgrading a read lock). Reads start with a plain, deferred `BEGIN`.
On PostgreSQL (`postgresql+psycopg://...`) transactions are READ COMMITTED; the statements that
must not race lock their rows (`SELECT ... FOR UPDATE SKIP LOCKED`) or update conditionally.

Leases are timed by the database's clock (`db_time`), so workers on several hosts agree on it.
"""

from __future__ import annotations

import hashlib
import logging
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple, TypeVar

from sqlalchemy import Engine, Float, create_engine, event, text
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.sql.expression import FunctionElement
from sqlalchemy.sql.visitors import InternalTraversal

from app.models import UTCDateTime

log = logging.getLogger("overseer.db")
T = TypeVar("T")

BUSY_TIMEOUT_MS = 10_000
WRITE_LOCK_LOOK_S = (0.0005, 0.002)
"""How often a SQLite writer looks again for the write lock while another holds it: from the
first to the second, doubling. SQLite's own busy handler backs off to 100 ms between looks, so
among five writers the one that has waited longest looks least often and is overtaken by each
newcomer: its waits reached seconds (the ten-people benchmark's p99). Looking every 2 ms at most
hands the lock on within about that of its release."""
CONNECT_TIMEOUT_S = 5
"""How long a PostgreSQL connection attempt may take: a host that does not answer at all must
not hold a request (or a readiness check) for the TCP timeout of minutes."""
RECONNECT_LOOK_S = 0.25
"""How often `retry_database` looks whether an unreachable database is back: the next proposal
follows within about this of its return."""
RETRIES_WHILE_ANSWERING = 3
"""How many times `retry_database` runs work again that failed while the database answers (a
connection dropped under it, a lock timeout), before it takes the error as the work's own."""
CHECKPOINT_EVERY_S = 1.0
"""How often each process copies SQLite's write-ahead log into the database file, from a thread of
its own (`_Checkpointer`). SQLite's own checkpoint runs inside the commit that grows the log past
1 000 pages and syncs the file to disk there: about 1 commit in 200 took 15-20 ms longer, and a
person's round trip has three commits (its p99)."""
RESTART_FRAMES = 4_000
"""A log longer than this (16 MB of 4 KiB pages) is restarted from its beginning by the
checkpointer (`RESTART`, waiting up to `RESTART_WAIT_MS` meanwhile), instead of waiting for a
moment with no commit during a checkpoint (the moment SQLite restarts it by itself)."""
RESTART_WAIT_MS = 20
"""The longest a restart of the log holds writers back (writers wait for it as for any writer)."""
MIGRATIONS_DIR = Path(__file__).resolve().parents[2] / "migrations"


def _is_sqlite(url: str) -> bool:
    return url.startswith("sqlite")


def _install_sqlite_hooks(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection, _record) -> None:  # noqa: ANN001 (DBAPI objects)
        # pysqlite's own transaction handling would issue a deferred BEGIN behind our back.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA synchronous=NORMAL")  # durable across process kills in WAL mode
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA wal_autocheckpoint=0")  # the `_Checkpointer` thread's work
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection) -> None:  # noqa: ANN001
        if connection.get_execution_options().get("sqlite_immediate", False):
            _begin_immediate(connection)
        else:
            connection.exec_driver_sql("BEGIN")


def _begin_immediate(connection) -> None:  # noqa: ANN001 - SQLAlchemy's Connection
    """`BEGIN IMMEDIATE`, looking for a held write lock every `WRITE_LOCK_LOOK_S` (with SQLite's
    busy handler off meanwhile) for up to the busy timeout; a last try then waits in SQLite's own
    handler, so a lock held too long fails as it always did (`database is locked`)."""
    raw = connection.connection.driver_connection
    deadline = time.monotonic() + BUSY_TIMEOUT_MS / 1000
    pause, longest = WRITE_LOCK_LOOK_S
    raw.execute("PRAGMA busy_timeout=0")
    try:
        while time.monotonic() < deadline:
            try:
                connection.exec_driver_sql("BEGIN IMMEDIATE")
                return
            except OperationalError as exc:
                if getattr(exc.orig, "sqlite_errorcode", None) != sqlite3.SQLITE_BUSY:
                    raise
            time.sleep(pause)
            pause = min(2 * pause, longest)
    finally:
        raw.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
    connection.exec_driver_sql("BEGIN IMMEDIATE")


class db_time(FunctionElement):  # noqa: N801 - reads as a SQL function
    """The database's current time plus `offset_s` seconds, as a SQL expression."""

    type = UTCDateTime()
    inherit_cache = True
    _traverse_internals = [("offset_s", InternalTraversal.dp_plain_obj)]  # in the cache key

    def __init__(self, offset_s: float = 0.0) -> None:
        self.offset_s = float(offset_s)
        super().__init__()


@compiles(db_time, "sqlite")
def _db_time_sqlite(element: db_time, compiler, **kw) -> str:  # noqa: ANN001
    # In the text format SQLAlchemy stores datetimes in (microseconds; SQLite's %f has millis).
    return f"strftime('%Y-%m-%d %H:%M:%f000', 'now', '{element.offset_s:+.3f} seconds')"


@compiles(db_time, "postgresql")
def _db_time_postgresql(element: db_time, compiler, **kw) -> str:  # noqa: ANN001
    return f"(clock_timestamp() + interval '{element.offset_s:.3f} seconds')"


class elapsed_ms(FunctionElement):  # noqa: N801 - reads as a SQL function
    """Milliseconds from the datetime expression `earlier` to `later`, at least 0, in SQL."""

    type = Float()
    inherit_cache = True

    def __init__(self, later, earlier) -> None:  # noqa: ANN001 - column expressions
        super().__init__(later, earlier)


@compiles(elapsed_ms, "sqlite")
def _elapsed_ms_sqlite(element: elapsed_ms, compiler, **kw) -> str:  # noqa: ANN001
    later, earlier = (compiler.process(c, **kw) for c in element.clauses)
    return f"max((julianday({later}) - julianday({earlier})) * 86400000.0, 0.0)"


@compiles(elapsed_ms, "postgresql")
def _elapsed_ms_postgresql(element: elapsed_ms, compiler, **kw) -> str:  # noqa: ANN001
    later, earlier = (compiler.process(c, **kw) for c in element.clauses)
    return f"greatest(extract(epoch from ({later} - {earlier})) * 1000.0, 0.0)"


class _Checkpointer:
    """Checkpoints a SQLite file's write-ahead log every `CHECKPOINT_EVERY_S`, off the commits'
    path. PASSIVE: it waits for no reader or writer; a checkpoint another process is running
    meanwhile (each process has its checkpointer) makes this one a no-op."""

    def __init__(self, path: str) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(path,), name="sqlite-checkpoint", daemon=True
        )
        self._thread.start()

    def _run(self, path: str) -> None:
        connection = None
        try:
            while not self._stop.wait(CHECKPOINT_EVERY_S):
                try:
                    if connection is None:  # `mode=rw`: a file not made yet is not made here
                        uri = f"{Path(path).resolve().as_uri()}?mode=rw"
                        connection = sqlite3.connect(uri, uri=True, timeout=0, isolation_level=None)
                    self._checkpoint(connection)
                except sqlite3.Error as exc:  # another checkpoint is running; the next tries
                    log.debug("checkpoint of %s skipped: %s", path, exc)
        finally:
            if connection is not None:
                connection.close()

    @staticmethod
    def _checkpoint(connection: sqlite3.Connection) -> None:
        # Each statement is run to its end: one left open would hold a read of the log.
        _, frames, _ = connection.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()[0]
        if frames > RESTART_FRAMES:
            connection.execute(f"PRAGMA busy_timeout={RESTART_WAIT_MS}").fetchall()
            try:
                connection.execute("PRAGMA wal_checkpoint(RESTART)").fetchall()
            finally:
                connection.execute("PRAGMA busy_timeout=0").fetchall()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


class _Cached(NamedTuple):
    """What a process keeps per database URL."""

    engine: Engine
    reader: sessionmaker[Session]
    writer: sessionmaker[Session]
    checkpointer: _Checkpointer | None  # SQLite files only


_engines: dict[str, _Cached] = {}
_engines_lock = threading.Lock()


def _make_engine(url: str) -> Engine:
    if _is_sqlite(url):
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 10})
        _install_sqlite_hooks(engine)
        return engine
    return create_engine(
        url,
        pool_pre_ping=True,  # a connection the server dropped is replaced at checkout
        pool_size=10,
        max_overflow=20,
        connect_args={"connect_timeout": CONNECT_TIMEOUT_S},
    )


def _cached(url: str) -> _Cached:
    with _engines_lock:
        found = _engines.get(url)
        if found is None:
            engine = _make_engine(url)
            writer = engine.execution_options(sqlite_immediate=True)
            path = engine.url.database if _is_sqlite(url) else None
            found = _engines[url] = _Cached(
                engine,
                sessionmaker(engine, expire_on_commit=False),
                sessionmaker(writer, expire_on_commit=False),
                _Checkpointer(path) if path and path != ":memory:" else None,
            )
        return found


def get_engine(url: str) -> Engine:
    """One engine per database URL per process."""
    return _cached(url).engine


def dispose_engine(url: str) -> None:
    """Closes the pooled connections of `url`'s engine and forgets it (a later session makes a new
    one). A process that opens many databases (the tests: one per test) calls it for each one it
    is done with; the server and the worker keep theirs for life."""
    with _engines_lock:
        found = _engines.pop(url, None)
    if found is not None:
        if found.checkpointer is not None:
            found.checkpointer.stop()
        found.engine.dispose()


def read_session(url: str) -> Session:
    """A session whose transactions begin deferred: for reads."""
    return _cached(url).reader()


@contextmanager
def write_session(url: str) -> Iterator[Session]:
    """A session in one `BEGIN IMMEDIATE` transaction: committed on success, else rolled back."""
    session = _cached(url).writer()
    try:
        with session.begin():
            yield session
    finally:
        session.close()


def lock_name(session: Session, name: str) -> None:
    """Holds a lock on `name` until the session's transaction ends, so writers that read before
    they write (find what is stored, add what is missing) take turns. PostgreSQL: a transaction
    advisory lock on the name's 64-bit hash; SQLite: nothing more is needed, a write session's
    `BEGIN IMMEDIATE` already holds the database's one write lock."""
    if session.get_bind().dialect.name != "postgresql":
        return
    key = int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "big", signed=True)
    session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": key})


def is_unreachable_error(exc: BaseException) -> bool:
    """Whether `exc` says the database could not be reached or dropped the connection (or, on
    SQLite, stayed locked): worth trying again later, as opposed to a statement it refused."""
    if not isinstance(exc, DBAPIError):
        return False
    return exc.connection_invalidated or isinstance(exc, OperationalError | InterfaceError)


def database_answers(url: str) -> bool:
    """Whether the database answers a trivial query now."""
    try:
        with get_engine(url).connect() as conn:
            conn.exec_driver_sql("SELECT 1")
    except DBAPIError:
        return False
    return True


def retry_database(
    url: str, work: Callable[[], T], *, between: Callable[[], None] | None = None
) -> T:
    """Runs `work` until it succeeds, waiting out a database that is away.

    `work` must be one transaction (it commits whole or not at all) that may be run again: its
    effect must be the same whether an earlier try committed or not (a try whose commit landed
    but whose answer was lost is the one case the database cannot tell us about). While the
    database does not answer, this waits without limit, looking every `RECONNECT_LOOK_S`, and
    calls `between` on each look (the worker's safe point: a shutdown or a lost lease raises
    there). An error that comes while the database answers is retried `RETRIES_WHILE_ANSWERING`
    times (a dropped connection, a lock timeout), then raised; any other error at once.
    """
    tries_while_answering = 0
    while True:
        try:
            return work()
        except DBAPIError as exc:
            if not is_unreachable_error(exc):
                raise
            if database_answers(url):
                tries_while_answering += 1
                if tries_while_answering > RETRIES_WHILE_ANSWERING:
                    raise
                log.warning("database error, trying again: %s", exc.orig)
                continue
            _wait_for_database(url, exc, between)


def _wait_for_database(url: str, exc: DBAPIError, between: Callable[[], None] | None) -> None:
    log.warning("the database is away (%s); waiting for it", exc.orig)
    started = last_said = time.monotonic()
    while True:
        if between is not None:
            between()
        time.sleep(RECONNECT_LOOK_S)
        if database_answers(url):
            log.warning("the database is back after %.1f s", time.monotonic() - started)
            return
        if time.monotonic() - last_said >= 10.0:
            last_said = time.monotonic()
            log.warning("still waiting for the database (%.0f s)", last_said - started)


def _alembic_config(url: str):  # noqa: ANN202 - alembic's Config
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def schema_is_current(url: str) -> bool:
    """Whether the database answers and is at the newest Alembic revision."""
    from alembic.runtime.migration import MigrationContext
    from alembic.script import ScriptDirectory

    head = ScriptDirectory.from_config(_alembic_config(url)).get_current_head()
    with get_engine(url).connect() as conn:
        return MigrationContext.configure(conn).get_current_revision() == head


def upgrade_database(url: str) -> None:
    """Brings the schema to the newest Alembic revision (creates it on an empty database)."""
    from alembic import command

    command.upgrade(_alembic_config(url), "head")
