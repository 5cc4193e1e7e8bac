"""ASGI middleware in front of every route: security headers, a body size limit, and
authentication of every write before its body is read.

`SecurityHeaders` is the outermost layer (`GuardedApp`), so the headers are on every answer,
the 500 of an error no handler took included (uvicorn's own 500 carried none).

FastAPI reads and parses a request's body before it resolves the route's dependencies, so a check
in a dependency comes too late: four unauthenticated 200 MB POSTs once took the server from 0.33
to 1.82 GB. Here a write is refused before a byte of its body is taken: too large by its
`Content-Length` (413), or from a caller with no valid credential (401, or the sign-in page for a
browser). A body without a length is counted as it arrives and cut off at the limit.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any
from urllib.parse import quote

import anyio
from fastapi import FastAPI, HTTPException, status
from sqlalchemy.exc import DBAPIError
from starlette.requests import Request

from app.api.deps import (
    BEARER_IDENTITY,
    DATABASE_AWAY,
    GUARD_SESSION,
    INVALID_TOKEN,
    RETRY_AFTER_S,
    SAFE_METHODS,
    SIGN_IN_FIRST,
    browser_session,
    refuse_token,
)
from app.core.db import is_unreachable_error, read_session
from app.services.accounts import identify, is_admin_token
from app.settings import Settings

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

MAX_BODY_BYTES = 64 * 1024
"""The largest request body taken: a run's settings or a decision are well under 4 KiB."""

OPEN_WRITES = frozenset({"/signin"})
"""Writes that carry their own credential in the body (the sign-in form)."""

CONTENT_SECURITY_POLICY = (
    # Scripts, styles, frames and connections from this origin only, and no inline script or
    # handler: markup injected into a page cannot run. Frames are PNGs (Swagger's icons data:).
    "default-src 'self'; img-src 'self' data:; object-src 'none'; base-uri 'none'; "
    # No page may be framed: a framed Approve button could be clicked by a hidden overlay.
    "form-action 'self'; frame-ancestors 'none'"
)
SECURITY_HEADERS = [
    (b"content-security-policy", CONTENT_SECURITY_POLICY.encode()),
    (b"x-frame-options", b"DENY"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"same-origin"),
]


class SecurityHeaders:
    """Adds `SECURITY_HEADERS` to every answer; an exception that escapes the app before it
    answered gets a plain 500 with them (then goes on to the server, which logs it)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def send_with_headers(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                message["headers"] = [*message.get("headers", []), *SECURITY_HEADERS]
            await send(message)

        try:
            await self.app(scope, receive, send_with_headers)
        except Exception:
            if not started:
                await _answer(scope, send_with_headers, 500, "internal error")
            raise


class GuardedApp(FastAPI):
    """FastAPI with `SecurityHeaders` outside everything, its error middleware included."""

    def build_middleware_stack(self) -> ASGIApp:
        return SecurityHeaders(super().build_middleware_stack())


def _too_large_message(limit: int) -> str:
    return f"request body too large: at most {limit} bytes are accepted"


class Guard:
    """Size and authentication checks on every write."""

    def __init__(self, app: ASGIApp, settings: Settings, max_body: int = MAX_BODY_BYTES) -> None:
        self.app, self.settings, self.max_body = app, settings, max_body

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        if scope["method"] in SAFE_METHODS:
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        length = request.headers.get("content-length")
        if length is not None and not length.isdigit():
            await _answer(scope, send, 400, f"malformed Content-Length {length!r}")
            return
        if length is not None and int(length) > self.max_body:
            await _answer(scope, send, 413, _too_large_message(self.max_body))
            return
        if scope["path"] not in OPEN_WRITES:
            try:
                authenticated = await self._authenticated(request)
            except HTTPException as exc:  # too many wrong tokens
                headers = [(k.lower().encode(), v.encode()) for k, v in (exc.headers or {}).items()]
                await _answer(scope, send, exc.status_code, exc.detail, headers)
                return
            except DBAPIError as exc:
                if not is_unreachable_error(exc):
                    raise
                # Outside the app's handlers: the same 503 a route gives, not uvicorn's 500.
                retry = [(b"retry-after", str(RETRY_AFTER_S).encode())]
                await _answer(scope, send, 503, DATABASE_AWAY, retry)
                return
            if not authenticated:
                await self._refuse(request, scope, send)
                return
        await self.app(scope, self._limited(receive), send)

    def _limited(self, receive: Receive) -> Receive:
        taken = 0

        async def limited_receive() -> Message:
            nonlocal taken
            message = await receive()
            if message["type"] == "http.request":
                taken += len(message.get("body", b""))
                if taken > self.max_body:
                    # FastAPI passes an HTTPException from reading the body through as it is.
                    raise HTTPException(
                        status.HTTP_413_CONTENT_TOO_LARGE, _too_large_message(self.max_body)
                    )
            return message

        return limited_receive

    async def _authenticated(self, request: Request) -> bool:
        """A valid Bearer token, else a valid browser session (the routes then check the
        session's CSRF token, and everything else, as before). The token's owner, or the
        session, is kept in the request's state (`BEARER_IDENTITY`, `GUARD_SESSION`), so the
        route does not look it up again."""
        scheme, _, credentials = request.headers.get("authorization", "").partition(" ")
        bearer = scheme.lower() == "bearer" and bool(credentials)

        def lookup() -> bool:
            with read_session(self.settings.database_url) as session:
                if bearer:
                    who = identify(session, self.settings, credentials)
                    setattr(request.state, BEARER_IDENTITY, who)
                    if who is None:
                        refuse_token(request)  # 429 past the limit
                    return who is not None
                row = browser_session(request, self.settings, session)
                setattr(request.state, GUARD_SESSION, row)
                return row is not None

        if bearer and is_admin_token(self.settings, credentials):
            return True  # known without the database (the routes name it: `deps._known_token`)
        return await anyio.to_thread.run_sync(lookup)

    async def _refuse(self, request: Request, scope: Scope, send: Send) -> None:
        if _is_api(scope["path"]):
            bearer = request.headers.get("authorization", "").lower().startswith("bearer ")
            message = INVALID_TOKEN if bearer else SIGN_IN_FIRST
            await _answer(scope, send, 401, message, [(b"www-authenticate", b"Bearer")])
            return
        target = quote(scope["path"])
        await _answer(scope, send, 303, "", [(b"location", f"/signin?next={target}".encode())])


def _is_api(path: str) -> bool:
    return path.startswith("/api") or path in ("/healthz", "/readyz")


async def _answer(
    scope: Scope,
    send: Send,
    code: int,
    message: str,
    headers: list[tuple[bytes, bytes]] | None = None,
) -> None:
    """A complete answer without reading the request: JSON for the API, text for pages."""
    if _is_api(scope["path"]):
        body, kind = json.dumps({"detail": message}).encode(), b"application/json"
    else:
        body, kind = message.encode(), b"text/plain; charset=utf-8"
    await send(
        {
            "type": "http.response.start",
            "status": code,
            "headers": [
                (b"content-type", kind),
                (b"content-length", str(len(body)).encode()),
                # The unread body must not be taken as the next request on this connection.
                (b"connection", b"close"),
                *(headers or []),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
