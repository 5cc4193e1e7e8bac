"""Change signals: "run N changed", sent by whoever wrote to the run (the worker, a decision) to
every server process, so a live page wakes when something changed instead of polling.

- `notify_run(url, run_id)`, called after a commit, from any process or thread.
- `subscribe(url, run_id)`, in a server's event loop: a `Subscription` whose `wait` returns when
  the run changed (or on timeout).
- `listener(url)`, in a plain thread (the worker waiting for a person's decision): a
  `BlockingListener` whose `wait` returns the runs signalled.

Two transports behind one interface (`Notifier`):
- SQLite (every process on one host): each listening process binds a Unix datagram socket in a
  folder beside the database file; a notifier sends the run id to every socket there. A socket
  whose process is gone is removed by the first sender that finds it dead.
- PostgreSQL: `NOTIFY overseer_runs, 'N'`, and one `LISTEN` connection per server process
  (psycopg 3, async).

A signal carries nothing but the run id: the listener reads the run's state itself, so a lost or
merged signal costs at most a late refresh (the stream also refreshes on a slow timer).
"""

from __future__ import annotations

import asyncio
import atexit
import contextlib
import hashlib
import logging
import os
import select
import socket
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Protocol, TypeVar

import anyio

log = logging.getLogger("overseer.notify")

CHANNEL = "overseer_runs"
"""The PostgreSQL channel."""
_MAX_SOCKET_PATH = 100
"""Unix socket paths are limited to 107 bytes; longer folders fall back to one under /tmp."""


class Subscription:
    """Wakes one waiter when its run changes; changes while it was busy are remembered."""

    def __init__(self, hub: _Hub, run_id: int) -> None:
        self.hub, self.run_id = hub, run_id
        self._changed = asyncio.Event()

    def signal(self) -> None:
        self._changed.set()

    async def wait(self, timeout: float) -> bool:
        """True when the run changed since the last wait, False on timeout."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._changed.wait(), timeout)
        changed = self._changed.is_set()
        self._changed.clear()
        return changed

    def close(self) -> None:
        self.hub.remove(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Hub:
    """The subscriptions of one process's event loop, by run id."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.by_run: dict[int, set[Subscription]] = defaultdict(set)
        self.listening = asyncio.Event()
        """Set once signals from other processes arrive."""

    def add(self, run_id: int) -> Subscription:
        subscription = Subscription(self, run_id)
        self.by_run[run_id].add(subscription)
        return subscription

    def remove(self, subscription: Subscription) -> None:
        waiting = self.by_run.get(subscription.run_id)
        if waiting is not None:
            waiting.discard(subscription)
            if not waiting:
                del self.by_run[subscription.run_id]

    def dispatch(self, run_id: int) -> None:
        """In the loop's thread: wakes every subscription of the run."""
        for subscription in list(self.by_run.get(run_id, ())):
            subscription.signal()

    def dispatch_threadsafe(self, run_id: int) -> None:
        with contextlib.suppress(RuntimeError):  # the loop has closed
            self.loop.call_soon_threadsafe(self.dispatch, run_id)


class Notifier(Protocol):
    """A transport of change signals (see the module docstring)."""

    def notify(self, run_id: int) -> None:
        """Tells every listening process that the run changed; never raises."""

    def subscribe(self, run_id: int) -> Subscription:
        """In a running event loop: a subscription to the run's changes."""

    async def listening(self) -> None:
        """Returns once this event loop receives other processes' signals."""

    def listener(self) -> BlockingListener:
        """For a thread outside any event loop (the worker): signals by blocking waits."""

    def close(self) -> None:
        """Lets go of what sending holds; the notifier is not used after."""


class BlockingListener:
    """Signals for a plain thread: `wait` returns the run ids signalled, or none on timeout.

    This base class receives nothing (a database no other process shares): `wait` sleeps.
    """

    receives = False
    """Whether signals arrive at all (else a waiter must look for itself at its own pace)."""

    def wait(self, timeout: float) -> set[int]:
        time.sleep(max(timeout, 0.0))
        return set()

    def close(self) -> None:
        """Stops receiving."""


class _SocketListener(BlockingListener):
    receives = True

    def __init__(self, folder: Path) -> None:
        self.path = folder / f"{os.getpid()}-t{threading.get_ident():x}.sock"
        self.sock = _bound_socket(self.path)

    def wait(self, timeout: float) -> set[int]:
        ready, _, _ = select.select([self.sock], [], [], max(timeout, 0.0))
        got: set[int] = set()
        while ready:
            data = self.sock.recv(64)
            if data.isdigit():
                got.add(int(data))
            ready, _, _ = select.select([self.sock], [], [], 0)
        return got

    def close(self) -> None:
        self.sock.close()
        _remove_socket(self.path)


class _PostgresListener(BlockingListener):
    """`LISTEN` on a connection of its own; a connection the server dropped (or a server that
    is away) is made again at the next wait, and a wait without one sleeps (the waiter looks for
    itself then: signals sent in between are lost)."""

    receives = True

    def __init__(self, conninfo: str) -> None:
        self.conninfo = conninfo
        self.conn = None
        self._connect()

    def _connect(self) -> bool:
        import psycopg

        try:
            self.conn = psycopg.connect(self.conninfo, autocommit=True, connect_timeout=5)
            self.conn.execute(f"LISTEN {CHANNEL}")
        except psycopg.Error as exc:
            log.warning("LISTEN %s failed (%s); trying again at the next wait", CHANNEL, exc)
            self.close()
            return False
        return True

    def wait(self, timeout: float) -> set[int]:
        import psycopg

        if (self.conn is None or self.conn.closed) and not self._connect():
            time.sleep(max(timeout, 0.0))
            return set()
        got = set()
        try:
            for note in self.conn.notifies(timeout=max(timeout, 0.0), stop_after=1):
                if note.payload.isdigit():
                    got.add(int(note.payload))
        except psycopg.Error as exc:
            log.warning("LISTEN %s lost (%s); reconnecting", CHANNEL, exc)
            self.close()
        return got

    def close(self) -> None:
        if self.conn is not None:
            with contextlib.suppress(Exception):
                self.conn.close()
            self.conn = None


class LocalNotifier:
    """Within one process only (an in-memory SQLite database), and the base of the others."""

    def __init__(self) -> None:
        self._hubs: dict[asyncio.AbstractEventLoop, _Hub] = {}
        self._lock = threading.Lock()

    def _hub(self) -> _Hub:
        loop = asyncio.get_running_loop()
        with self._lock:
            hub = self._hubs.get(loop)
            if hub is None:
                hub = self._hubs[loop] = _Hub(loop)
                self._listen(hub)
        return hub

    def _listen(self, hub: _Hub) -> None:
        """Starts receiving other processes' signals into `hub` (nothing to do locally)."""
        hub.listening.set()

    def _dispatch_local(self, run_id: int) -> None:
        with self._lock:
            hubs = list(self._hubs.values())
        for hub in hubs:
            hub.dispatch_threadsafe(run_id)

    def notify(self, run_id: int) -> None:
        self._dispatch_local(run_id)

    def subscribe(self, run_id: int) -> Subscription:
        return self._hub().add(run_id)

    async def listening(self) -> None:
        """Returns once this loop receives other processes' signals (PostgreSQL's LISTEN
        connects in the background; a signal sent before that reaches no one)."""
        await self._hub().listening.wait()

    def listener(self) -> BlockingListener:
        return BlockingListener()

    def close(self) -> None:
        """Lets go of what sending holds (a socket, a connection); listeners close themselves."""


def signal_folder(database: Path) -> Path:
    """Where the listening processes of a SQLite database keep their sockets."""
    beside = database.with_name(database.name + ".notify")
    if len(str(beside)) + 40 <= _MAX_SOCKET_PATH:  # room for the socket names
        return beside
    digest = hashlib.sha256(str(database.resolve()).encode()).hexdigest()[:16]
    return Path("/tmp") / f"overseer-notify-{digest}"


def _bound_socket(path: Path) -> socket.socket:
    """A datagram socket bound at `path` (its folder made; again if an exiting process removed
    it in between)."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    for attempt in range(3):
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        try:
            sock.bind(str(path))
            break
        except FileNotFoundError:
            if attempt == 2:
                raise
    atexit.register(_remove_socket, path)
    return sock


def _remove_socket(path: Path) -> None:
    """At exit: this process's socket, and its folder once empty."""
    with contextlib.suppress(OSError):
        path.unlink()
        path.parent.rmdir()


class SocketNotifier(LocalNotifier):
    """SQLite: Unix datagram sockets in `signal_folder(database)`, one per listening process."""

    def __init__(self, database: Path) -> None:
        super().__init__()
        self.folder = signal_folder(database)
        self._sender = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sender.setblocking(False)
        self._send_lock = threading.Lock()

    def _listen(self, hub: _Hub) -> None:
        receiver = _bound_socket(self.folder / f"{os.getpid()}-{id(hub):x}.sock")
        receiver.setblocking(False)

        def readable() -> None:
            while True:
                try:
                    data = receiver.recv(64)
                except BlockingIOError:
                    return
                if data.isdigit():
                    hub.dispatch(int(data))

        hub.loop.add_reader(receiver.fileno(), readable)
        hub.receiver = receiver  # type: ignore[attr-defined]  # kept open for the loop's life
        hub.listening.set()

    def listener(self) -> BlockingListener:
        return _SocketListener(self.folder)

    def close(self) -> None:
        with self._send_lock:
            self._sender.close()

    def notify(self, run_id: int) -> None:
        try:
            names = os.listdir(self.folder)
        except FileNotFoundError:
            return  # nobody listens yet
        data = str(run_id).encode()
        with self._send_lock:
            for name in names:
                path = self.folder / name
                try:
                    self._sender.sendto(data, str(path))
                except (ConnectionRefusedError, FileNotFoundError):
                    with contextlib.suppress(FileNotFoundError):
                        path.unlink()  # its process is gone
                except (BlockingIOError, OSError) as exc:
                    # A full queue: that listener has signals pending and will read the run anyway.
                    log.debug("signal to %s dropped: %s", path, exc)


class PostgresNotifier(LocalNotifier):
    """PostgreSQL: `NOTIFY overseer_runs` on one connection, `LISTEN` on one per event loop."""

    def __init__(self, url: str) -> None:
        super().__init__()
        self.conninfo = _psycopg_conninfo(url)
        self._conn = None
        self._conn_lock = threading.Lock()

    def notify(self, run_id: int) -> None:
        import psycopg

        with self._conn_lock:
            for attempt in (1, 2):  # a connection the server dropped: once more on a new one
                try:
                    if self._conn is None or self._conn.closed:
                        self._conn = psycopg.connect(
                            self.conninfo, autocommit=True, connect_timeout=5
                        )
                    self._conn.execute("SELECT pg_notify(%s, %s)", (CHANNEL, str(run_id)))
                    return
                except psycopg.Error as exc:
                    if self._conn is not None:
                        with contextlib.suppress(psycopg.Error):
                            self._conn.close()
                    self._conn = None
                    if attempt == 2:
                        log.warning("NOTIFY for run %s failed: %s", run_id, exc)

    def listener(self) -> BlockingListener:
        return _PostgresListener(self.conninfo)

    def close(self) -> None:
        with self._conn_lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def _listen(self, hub: _Hub) -> None:
        hub.task = hub.loop.create_task(self._receive(hub))  # type: ignore[attr-defined]

    async def _receive(self, hub: _Hub) -> None:
        import psycopg

        while True:
            try:
                async with await psycopg.AsyncConnection.connect(
                    self.conninfo, autocommit=True
                ) as conn:
                    await conn.execute(f"LISTEN {CHANNEL}")
                    hub.listening.set()
                    # Signals sent while this connection was down are lost: wake everyone once.
                    for run_id in list(hub.by_run):
                        hub.dispatch(run_id)
                    async for note in conn.notifies():
                        if note.payload.isdigit():
                            hub.dispatch(int(note.payload))
            except psycopg.Error as exc:
                log.warning("LISTEN %s lost (%s); reconnecting", CHANNEL, exc)
                await asyncio.sleep(1.0)


def _psycopg_conninfo(url: str) -> str:
    """A libpq URL from a SQLAlchemy one (`postgresql+psycopg://` -> `postgresql://`)."""
    scheme, _, rest = url.partition("://")
    return f"{scheme.split('+')[0]}://{rest}"


def _make_notifier(url: str) -> LocalNotifier:
    if url.startswith("postgresql"):
        return PostgresNotifier(url)
    if url.startswith("sqlite"):
        path = url.partition(":///")[2].split("?")[0]
        if path and path != ":memory:":
            return SocketNotifier(Path(path))
    return LocalNotifier()


_notifiers: dict[str, LocalNotifier] = {}
_notifiers_lock = threading.Lock()


def get_notifier(url: str) -> Notifier:
    """The notifier of a database URL, one per process."""
    with _notifiers_lock:
        found = _notifiers.get(url)
        if found is None:
            found = _notifiers[url] = _make_notifier(url)
        return found


def close_notifier(url: str) -> None:
    """Closes the notifier of `url` and forgets it (for a process done with that database, as the
    tests are with each of theirs; see `app.core.db.dispose_engine`)."""
    with _notifiers_lock:
        found = _notifiers.pop(url, None)
    if found is not None:
        found.close()


def notify_run(url: str, run_id: int) -> None:
    """Tells every listening process that the run changed (call it after the commit)."""
    get_notifier(url).notify(run_id)


def subscribe(url: str, run_id: int) -> Subscription:
    return get_notifier(url).subscribe(run_id)


def listener(url: str) -> BlockingListener:
    return get_notifier(url).listener()


T = TypeVar("T")


async def poll_until_found(
    url: str, run_id: int, read: Callable[[], T | None], wait_s: float
) -> T | None:
    """A long poll: `read()` (blocking: run in a thread) until it finds something or `wait_s`
    has passed, woken at once by the run's signal. Subscribed before the first read, so
    something stored in between still wakes the wait."""
    deadline = time.monotonic() + wait_s
    with subscribe(url, run_id) as signal:
        while True:
            found = await anyio.to_thread.run_sync(read)
            left = deadline - time.monotonic()
            if found is not None or left <= 0:
                return found
            await signal.wait(left)
