"""The live stream of a run page (Server-Sent Events, FastAPI's `fastapi.sse`).

It sends one unnamed message of HTML that htmx's SSE extension swaps into the page when something
changed: the frame panel, plus `<hx-partial>`s for the counters and charts, each only when it
changed since this stream last sent it. The run's state is read once per change for all of its
streams (`app.live.fanout`); a stream that waits holds no database connection. When the run ends it
sends a named `done` event, on which the page closes the stream. A server shutting down ends
every stream at once (`fanout.close_all`); a stream whose session ends (signed out, revoked,
expired) sends `signed-out` and `done` within seconds (`app.live.sessions`).
"""

from __future__ import annotations

import functools
import time
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, Request
from fastapi.sse import EventSourceResponse, ServerSentEvent

from app.api.deps import SettingsDep, SignInRequired, browser_session
from app.core.db import read_session
from app.live import fanout, sessions
from app.models import OverseerSession
from app.services import runs
from app.settings import Settings

router = APIRouter(prefix="/runs", tags=["stream"], include_in_schema=False)

KEEPALIVE_S = 15.0


def _partial(target: str, html: str) -> str:
    return f'<hx-partial hx-target="#{target}" hx-swap="innerHTML">{html}</hx-partial>'


# No `SessionDep` here: a dependency's session stays open, holding a pooled connection, until
# the response ends, and a stream's response lasts as long as the page is open (16 open pages
# once took the pool's 15 connections and froze the server). Each check reads in its own
# short-lived session instead. Plain `def`s: FastAPI runs them in its thread pool.


def stream_session(request: Request, settings: SettingsDep) -> OverseerSession:
    """The page's browser session, or the sign-in answer (the same for every run id)."""
    with read_session(settings.database_url) as db:
        row = browser_session(request, settings, db)
    if row is None:
        raise SignInRequired()
    return row


StreamSessionDep = Annotated[OverseerSession, Depends(stream_session)]


def known_run(run_id: int, me: StreamSessionDep, settings: SettingsDep) -> int:
    """The run id, or 404 before the stream starts (the generator's body runs only once the
    response has begun, too late for a status code). The session is checked first, so a
    stranger gets one answer whatever the id."""
    with read_session(settings.database_url) as db:
        runs.get_run(db, run_id)
    return run_id


def _still_signed_in(settings: Settings, requests: dict[str, Request]) -> set[str]:
    """The session keys whose stream's cookie still signs in (one short-lived session)."""
    with read_session(settings.database_url) as db:
        return {key for key, r in requests.items() if browser_session(r, settings, db) is not None}


@router.get("/{run_id}/stream", response_class=EventSourceResponse)
async def stream(
    run_id: Annotated[int, Depends(known_run)],
    request: Request,
    settings: SettingsDep,
    me: StreamSessionDep,
) -> AsyncIterator[ServerSentEvent]:
    csrf = me.csrf_token
    sent = fanout.Pieces()
    version = 0
    quiet_since = time.monotonic()
    check = functools.partial(_still_signed_in, settings)
    async with (
        sessions.watch_session(settings.database_url, me.id, request, check) as signed_out,
        fanout.watch(
            settings.database_url,
            run_id,
            settings.stream_interval_s,
            getattr(request.app.state, "renderer", None),
        ) as view,
    ):
        while True:
            changed = await view.wait_newer(version, sessions.CHECK_S)
            if signed_out.is_set():
                # The page says so and closes the stream (`done`) instead of reconnecting.
                yield ServerSentEvent(event="signed-out", raw_data="")
                yield ServerSentEvent(event="done", raw_data="")
                return
            if not changed:
                if time.monotonic() - quiet_since >= KEEPALIVE_S:
                    yield ServerSentEvent(comment="keep-alive")
                    quiet_since = time.monotonic()
                continue
            if view.closed:
                return  # the server is shutting down; the page reconnects to its successor
            version, now = view.version, view.pieces
            parts: list[str] = []
            if now.frame_key != sent.frame_key:
                parts.append(now.frame_html.replace(fanout.CSRF_MARK, csrf))
            if now.stats_key != sent.stats_key:
                parts.append(_partial("stats", now.stats_html))
            if now.charts_version != sent.charts_version:
                parts.append(_partial("charts", now.charts_html))
            sent = now
            if parts:
                yield ServerSentEvent(raw_data="".join(parts))
                quiet_since = time.monotonic()
            if now.over:
                yield ServerSentEvent(event="done", raw_data="")
                return
