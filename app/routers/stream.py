"""The live stream of a run page (Server-Sent Events, FastAPI's `fastapi.sse`).

It polls the database, and when something changed sends one unnamed message of HTML that htmx's SSE
extension swaps into the page: the frame panel, plus `<hx-partial>`s for the counters and charts.
When the run ends it sends a named `done` event, on which the page closes the stream.
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator
from typing import Annotated

import anyio
from fastapi import APIRouter, Depends
from fastapi.sse import EventSourceResponse, ServerSentEvent

from app import live, services
from app.db import read_session
from app.deps import PageSessionDep, SessionDep, SettingsDep

router = APIRouter(prefix="/runs", tags=["stream"], include_in_schema=False)

CHART_REFRESH_S = 1.0
KEEPALIVE_S = 15.0
FINAL_STATUSES = ("finished", "failed")


def _partial(target: str, html: str) -> str:
    return f'<hx-partial hx-target="#{target}" hx-swap="innerHTML">{html}</hx-partial>'


async def known_run(run_id: int, session: SessionDep) -> int:
    """The run id, or 404 before the stream starts (the generator's body runs only once the
    response has begun, too late for a status code)."""
    services.get_run(session, run_id)
    return run_id


@router.get("/{run_id}/stream", response_class=EventSourceResponse)
async def stream(
    run_id: Annotated[int, Depends(known_run)], settings: SettingsDep, me: PageSessionDep
) -> AsyncIterator[ServerSentEvent]:
    url, csrf = settings.database_url, me.csrf_token
    last_frame = last_stats = None
    last_episode, charts_at, sent_at = -1, 0.0, time.monotonic()

    def read() -> tuple[str | None, bool]:
        """One poll: the HTML to send (None when nothing changed) and whether the run is over."""
        nonlocal last_frame, last_stats, last_episode, charts_at
        with read_session(url) as db:
            snap = live.snapshot(db, run_id)
            parts: list[str] = []
            frame_key, stats_key = snap.frame_key(), snap.stats_key()
            if frame_key != last_frame:
                parts.append(live.render("_frame.html", live.frame_context(snap, csrf)))
                last_frame = frame_key
                if snap.waiting and snap.proposal is not None:
                    services.mark_shown(url, snap.proposal)
            if stats_key != last_stats:
                stats = {"run": snap.run, "human_seconds": services.human_seconds(db, run_id)}
                parts.append(_partial("stats", live.render("_stats.html", stats)))
                last_stats = stats_key
            now = time.monotonic()
            over = snap.run.status in FINAL_STATUSES
            if snap.run.episode != last_episode and (now - charts_at >= CHART_REFRESH_S or over):
                charts = live.render("_charts.html", live.chart_context(db, snap.run))
                parts.append(_partial("charts", charts))
                last_episode, charts_at = snap.run.episode, now
            return ("".join(parts) or None), over

    while True:
        html, over = await anyio.to_thread.run_sync(read)
        if html is not None:
            yield ServerSentEvent(raw_data=html)
            sent_at = time.monotonic()
        elif time.monotonic() - sent_at > KEEPALIVE_S:
            yield ServerSentEvent(comment="keep-alive")
            sent_at = time.monotonic()
        if over:
            yield ServerSentEvent(event="done", raw_data="")
            return
        await anyio.sleep(settings.stream_interval_s)
