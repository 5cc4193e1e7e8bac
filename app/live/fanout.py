"""What the live streams of one run share in a server process: the run's page state, read once
per change for all of them.

A `RunView` wakes on the run's change signal (`app.core.notify`), reads the run in a worker thread
with a short-lived database session (no connection is held between reads), renders the pieces
that changed, and wakes its streams; each stream then sends only what it has not sent. So 100
open pages of one run cost one read per change, an idle page costs nothing, and a message holds
the change (the charts are thinned to `page.MAX_POINTS` points, refreshed once a second at most).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import anyio

from app.core.db import read_session
from app.core.notify import subscribe
from app.live import page
from app.models import ProposalRow
from app.services import decisions

log = logging.getLogger("overseer.watch")

FINAL_STATUSES = ("finished", "failed", "cancelled")
CHART_REFRESH_S = 1.0
VERDICT_PACE_S = 0.5
"""After the handover the blocker decides hundreds of proposals a second: a page shows its
latest verdict this often (a person can watch that; a new frame every 30 ms left the image
unloaded in 30 of 40 samples, and most frames drawn were never seen)."""
PERSON_VERDICT_HOLD_S = 0.3
"""After a person's decision the next proposal usually follows within a tenth of a second: the
decided frame is shown only if it has not come by then (a refit, the run's end, no worker)."""
FETCH_POLL_S = 0.05
"""How often a verdict waiting for the last frame's fetch looks again."""
FETCH_WAIT_S = 3.0
"""The longest a blocker's verdict waits for a page to fetch the frame sent before it (a page
that went away, or one whose frame failed, does not hold the stream up for longer)."""
FALLBACK_REFRESH_S = 5.0
"""A view also rereads its run this often without a signal, in case one was lost."""
CSRF_MARK = f"csrf-{secrets.token_hex(8)}"
"""Stands for each stream's own CSRF token in the shared frame markup."""


@dataclass
class Pieces:
    """The rendered parts of a run page, each with the key that changes when it does."""

    frame_key: tuple = ()
    frame_html: str = ""
    stats_key: tuple = ()
    stats_html: str = ""
    charts_version: int = 0
    charts_html: str = ""
    over: bool = False


@dataclass
class RunView:
    """One run's page state, kept fresh while some stream watches it."""

    url: str
    run_id: int
    min_interval_s: float
    renderer: Any = None
    """The server's `app.live.renderer.Renderer`: each frame sent is drawn as it goes out."""
    pieces: Pieces = field(default_factory=Pieces)
    version: int = 0
    streams: int = 0
    closed: bool = False
    """Set when the server shuts down: its streams end (see `close_all`)."""
    _changed: asyncio.Condition = field(default_factory=asyncio.Condition)
    _task: asyncio.Task | None = None
    _curves: page.Curves | None = None
    _chart_episode: int = -1
    _charts_at: float = 0.0
    _charts_due: float | None = None
    """When the charts lag behind the run: the time their next refresh is allowed."""
    _next_due: bool = False
    """A person just decided: the next proposal is what they wait for, read it at once."""
    _frame_at: float = 0.0
    _frame_due: float | None = None
    """When a newer verdict waits for its turn (`VERDICT_PACE_S`): the time it may show."""
    _sent: tuple | None = None
    """The frame sent last (its `frame_args`): a blocker's next verdict waits for a page to
    fetch it (`FETCH_WAIT_S` at most), then for the pace."""
    _shown: ProposalRow | None = None
    """A waiting proposal just sent: to be marked shown (`decisions.mark_shown`)."""
    _best_found: bool = False
    """The run's best return was found since the charts were drawn (`_on_best_found`)."""
    _signal: Any = None
    """The run's change signal while the view follows it (`_follow`), and its loop."""
    _loop: Any = None
    _held: tuple[int, float] | None = None
    """(decision id, since when) of a person's decision whose frame is held back for the next
    proposal (`PERSON_VERDICT_HOLD_S`)."""

    def _read(self) -> Pieces:
        """In a worker thread: reads the run and renders what changed."""
        old = self.pieces
        with read_session(self.url) as db:
            snap = page.snapshot(db, self.run_id)
            run = snap.run
            new = Pieces(
                frame_key=snap.frame_key(),
                stats_key=snap.stats_key(),
                frame_html=old.frame_html,
                stats_html=old.stats_html,
                charts_version=old.charts_version,
                charts_html=old.charts_html,
                over=run.status in FINAL_STATUSES,
            )
            now = time.monotonic()
            self._frame_due = None
            self._next_due = snap.decision is not None and snap.decision.decided_by == "human"
            if new.frame_key != old.frame_key:
                self._new_frame(snap, old, new, now)
            if new.stats_key != old.stats_key:
                stats = {"run": run, "human_seconds": decisions.human_seconds(db, self.run_id)}
                new.stats_html = page.render("_stats.html", stats)
            due = now - self._charts_at >= CHART_REFRESH_S or new.over
            self._charts_due = None
            if run.episode != self._chart_episode and not due:
                self._charts_due = self._charts_at + CHART_REFRESH_S
            elif run.episode != self._chart_episode or not old.charts_html or self._best_found:
                if self._curves is None:
                    self._curves = page.Curves.empty(run.total_episodes)
                self._curves.read_new(db, self.run_id)  # only the episodes since the last read
                self._best_found = False
                charts = page.chart_context(db, run, self._curves, self._on_best_found)
                new.charts_html = page.render("_charts.html", charts)
                new.charts_version += 1
                self._chart_episode, self._charts_at = run.episode, now
        return new

    def _on_best_found(self) -> None:
        """From the best-return search's thread: the charts' label changes, show it now (not at
        the run's next episode, which may be minutes away while a person decides)."""
        self._best_found = True
        if self._signal is not None:
            with contextlib.suppress(RuntimeError):  # the server's loop has closed
                self._loop.call_soon_threadsafe(self._signal.signal)

    def _new_frame(self, snap: page.Snapshot, old: Pieces, new: Pieces, now: float) -> None:
        """Renders the new frame panel into `new`, or keeps the old one while a blocker's
        verdicts come faster than `VERDICT_PACE_S` (the latest is shown when its turn comes)."""
        if self._holds_persons_verdict(snap, old, new, now):
            return
        by_blocker = snap.decision is not None and snap.decision.decided_by == "blocker"
        if by_blocker and old.frame_html and not new.over:
            # A frame whose drawing or fetch outlasts the pace (a cold render process, a busy
            # machine or browser) is still shown for the pace before the next: the pace counts
            # from when a page got it; else the page would drop it unseen, drawn for nothing.
            since = self._frame_at
            if self._sent is not None and self.renderer is not None:
                fetched = self.renderer.fetched_at(*self._sent)
                if fetched is None and now - self._frame_at < FETCH_WAIT_S:
                    since = now
                elif fetched is not None:
                    since = max(since, fetched)
            if now - since < VERDICT_PACE_S:
                new.frame_key = old.frame_key
                self._frame_due = max(since + VERDICT_PACE_S, now + FETCH_POLL_S)
                return
        self._frame_at = now
        self._sent = None
        if snap.proposal is not None and self.renderer is not None:
            # Drawing starts first: it overlaps the markup and the message's way to the page.
            args = page.frame_args(snap.run, snap.proposal, snap.decision)
            self.renderer.draw_ahead(*args)
            self._sent = args
        new.frame_html = page.render("_frame.html", page.frame_context(snap, CSRF_MARK))
        if snap.waiting and snap.proposal is not None:
            self._shown = snap.proposal  # marked once the pages have it (`refresh`)

    def _holds_persons_verdict(
        self, snap: page.Snapshot, old: Pieces, new: Pieces, now: float
    ) -> bool:
        """Keeps the old frame panel (the proposal the person just decided, its buttons off)
        for up to `PERSON_VERDICT_HOLD_S` while the next proposal is on its way: then the
        decided frame, which the page would show for a moment, is neither drawn nor fetched
        (it competed with the next frame for the render processes)."""
        decision = snap.decision
        if decision is None or decision.decided_by != "human" or not old.frame_html or new.over:
            return False
        if self._held is None or self._held[0] != decision.id:
            self._held = (decision.id, now)
        until = self._held[1] + PERSON_VERDICT_HOLD_S
        if now >= until:
            return False
        new.frame_key = old.frame_key
        self._frame_due = until
        return True

    async def refresh(self) -> None:
        pieces = await anyio.to_thread.run_sync(self._read)
        async with self._changed:
            self.pieces, self.version = pieces, self.version + 1
            self._changed.notify_all()
        shown, self._shown = self._shown, None
        if shown is not None:
            # The pages have it now: the start of the person's time on it. Written after the
            # streams were woken, not before (a write on the way to every page cost 5-20 ms of
            # each decision's round trip); a decision comes a dwell later at the soonest.
            try:
                await anyio.to_thread.run_sync(decisions.mark_shown, self.url, shown)
            except BaseException:
                self._shown = self._shown or shown  # tried again after the next read
                raise

    async def _follow(self) -> None:
        """While streams watch: reread the run on each change signal, at most every
        `min_interval_s` (signals in between are merged into one read)."""
        with subscribe(self.url, self.run_id) as signal:
            self._signal, self._loop = signal, asyncio.get_running_loop()
            while True:
                started = time.monotonic()
                try:
                    await self.refresh()
                except Exception:  # noqa: BLE001 - a failed read is retried on the next signal
                    log.exception("run %s: reading the live view failed", self.run_id)
                if self.pieces.over:
                    return
                if not self._next_due:  # merge a burst of signals into one read
                    await asyncio.sleep(
                        max(0.0, self.min_interval_s - (time.monotonic() - started))
                    )
                dues = [d for d in (self._charts_due, self._frame_due) if d is not None]
                await signal.wait(min(dues) - time.monotonic() if dues else FALLBACK_REFRESH_S)

    async def wait_newer(self, version: int, timeout: float) -> bool:
        """True once the view is newer than `version` or closed; False after `timeout` seconds."""
        async with self._changed:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(
                    self._changed.wait_for(lambda: self.version > version or self.closed), timeout
                )
            return self.version > version or self.closed

    async def close(self) -> None:
        """Ends the view's streams (each returns once it sees `closed`)."""
        async with self._changed:
            self.closed = True
            self._changed.notify_all()


_views: dict[tuple[int, str, int], RunView] = {}
"""Views by (event loop, database URL, run id): one per run per server process."""
_closing: set[int] = set()
"""The event loops (by id) whose server is shutting down: their streams end, new ones too."""


async def close_all() -> None:
    """Ends every stream of this event loop, now and from now on: a server shutting down waits
    for its open responses, and a stream would otherwise last as long as its page (a `serve` with
    a run page open ignored SIGTERM for 90 s)."""
    loop = id(asyncio.get_running_loop())
    _closing.add(loop)
    for key, view in list(_views.items()):
        if key[0] == loop:
            await view.close()


@contextlib.asynccontextmanager
async def watch(
    url: str, run_id: int, min_interval_s: float, renderer: Any = None
) -> AsyncIterator[RunView]:
    """The run's view, followed for as long as some stream is inside (its first state is
    version 1: wait for it with `wait_newer(0, ...)`); `renderer` draws each frame it sends."""
    key = (id(asyncio.get_running_loop()), url, run_id)
    view = _views.get(key)
    if view is None:
        view = _views[key] = RunView(
            url, run_id, min_interval_s, renderer, closed=key[0] in _closing
        )
        view._task = asyncio.create_task(view._follow())
    view.streams += 1
    try:
        yield view
    finally:
        view.streams -= 1
        if view.streams == 0:
            del _views[key]
            if view._task is not None:
                view._task.cancel()
