"""Whether the sessions of a server's open streams are still signed in, checked for all of them
at once: a stream outlived its session's sign-out, revocation and expiry (232, 174 and 290 data
lines after the cookie got 303 elsewhere).

Every `CHECK_S` one worker thread reads the distinct sessions of the open streams (a person's ten
pages are one session, one read), and each stream whose session ended sees its `ended` event set.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Callable, Collection
from dataclasses import dataclass, field
from typing import Any

import anyio

log = logging.getLogger("overseer.sessions")

CHECK_S = 2.0
"""How often the open streams' sessions are checked: a stream ends this long after its session
did, or a little more."""

Check = Callable[[dict[str, Any]], Collection[str]]
"""Given {session key: something to check it by}, the keys still signed in (in a worker thread)."""


@dataclass
class _Watch:
    check: Check
    by_key: dict[str, Any] = field(default_factory=dict)
    ended: dict[str, set[asyncio.Event]] = field(default_factory=dict)
    task: asyncio.Task | None = None

    async def follow(self) -> None:
        while self.ended:
            await asyncio.sleep(CHECK_S)
            asked = dict(self.by_key)
            try:
                valid = set(await anyio.to_thread.run_sync(self.check, asked))
            except Exception:  # noqa: BLE001 - the database away: check again next time
                log.warning("checking the open streams' sessions failed", exc_info=True)
                continue
            for key in asked.keys() - valid:
                for event in self.ended.get(key, ()):
                    event.set()


_watches: dict[tuple[int, str], _Watch] = {}


@contextlib.asynccontextmanager
async def watch_session(
    scope: str, key: str, by: Any, check: Check
) -> AsyncIterator[asyncio.Event]:
    """An event set once the session `key` is no longer signed in, for as long as the caller is
    inside; `by` is what `check` checks it by, and sessions are watched together per `scope`
    (the database URL) in this event loop."""
    loop_key = (id(asyncio.get_running_loop()), scope)
    watch = _watches.get(loop_key)
    if watch is None:
        watch = _watches[loop_key] = _Watch(check)
    ended = asyncio.Event()
    watch.by_key.setdefault(key, by)
    watch.ended.setdefault(key, set()).add(ended)
    if watch.task is None or watch.task.done():
        watch.task = asyncio.create_task(watch.follow())
    try:
        yield ended
    finally:
        events = watch.ended[key]
        events.discard(ended)
        if not events:
            del watch.ended[key], watch.by_key[key]
        if not watch.ended:
            _watches.pop(loop_key, None)
            watch.task.cancel()
