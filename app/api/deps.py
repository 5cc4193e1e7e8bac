"""Request dependencies, as `Annotated` aliases so endpoint signatures read as sentences.

The ones that touch the database are plain `def`: FastAPI runs them in its thread pool, so a slow
query never stalls the event loop (and with it every open page).
"""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Iterator
from datetime import timedelta
from typing import Annotated

import anyio
from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.core.db import read_session, write_session
from app.models import Account, OverseerSession, utcnow
from app.services.accounts import ADMIN, Identity, identify, is_admin_token, token_hash
from app.settings import Settings

SESSION_COOKIE = "overseer_session"
CSRF_HEADER = "X-CSRF-Token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
INVALID_TOKEN = "invalid or revoked overseer token"
SIGN_IN_FIRST = "sign in first: send 'Authorization: Bearer <your overseer token>'"
DATABASE_AWAY = "the database is busy or away; try again"
"""The 503's message, from a route or from the guard (`Retry-After` says when)."""
RETRY_AFTER_S = 1
BEARER_IDENTITY = "bearer_identity"
"""Where `app.api.guard` leaves the owner of a write's Bearer token in the request's state."""
GUARD_SESSION = "guard_session"
"""Where `app.api.guard` leaves the browser session it found valid for a write, so the route
does not read it again (a decision's round trip read it twice)."""


class SignInRequired(Exception):  # noqa: N818 - a redirect signal for pages
    """A page was asked for without a valid session; the app redirects to the sign-in page."""


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


def get_session(settings: SettingsDep) -> Iterator[Session]:
    session = read_session(settings.database_url)
    try:
        yield session
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(get_session)]
"""A read session; writes go through `app.core.db.write_session` so they commit before the reply."""


def open_session(settings: Settings, token: str, who: Identity) -> OverseerSession:
    """Stores a new browser session for the person `token` belongs to; it expires on the server
    after `settings.session_ttl_s`."""
    row = OverseerSession(
        id=secrets.token_urlsafe(32),
        overseer=who.name,
        role=who.role,
        csrf_token=secrets.token_urlsafe(24),
        token_fingerprint=token_hash(token),
        expires_at=utcnow() + timedelta(seconds=settings.session_ttl_s),
    )
    with write_session(settings.database_url) as session:
        session.add(row)
    return row


def browser_session(
    request: Request, settings: Settings, session: Session
) -> OverseerSession | None:
    """The signed-in session named by the cookie, while it is unexpired and its token valid (the
    admin token unchanged, the overseer's account not revoked)."""
    key = request.cookies.get(SESSION_COOKIE)
    if not key:
        return None
    row = session.get(OverseerSession, key)
    if row is None or row.expires_at is None or row.expires_at <= utcnow():
        return None
    assert settings.token is not None
    if row.overseer == ADMIN:
        valid = hmac.compare_digest(row.token_fingerprint, token_hash(settings.token))
    else:
        valid = _account_valid(session, row)
    return row if valid else None


def _account_valid(session: Session, row: OverseerSession) -> bool:
    account = session.scalar(
        select(Account).where(
            Account.token_hash == row.token_fingerprint, Account.revoked_at.is_(None)
        )
    )
    return account is not None and account.name == row.overseer


_bearer_scheme = HTTPBearer(
    auto_error=False, description="your overseer token (the admin's is OVERSEER_TOKEN)"
)


BearerDep = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer_scheme)]
"""The request's Bearer credentials, if any (and the security scheme in the OpenAPI schema)."""


async def api_overseer(request: Request, settings: SettingsDep, credentials: BearerDep) -> Identity:
    """Who is calling the API: a Bearer token, or a browser session (with its CSRF token in
    `X-CSRF-Token` on writes).

    The admin's token, a write's token or session the guard already looked up, are known without
    the database; only an account's token on a read, or a session, is read in the thread pool. (A
    session dependency here cost every API request three thread hand-offs, on the path of a
    person's round trip.)"""
    if credentials is not None:
        token = credentials.credentials
        who = _known_token(request, settings, token)
        if who is None:
            who = await anyio.to_thread.run_sync(_token_owner, settings, token)
        return _token_identity(request, who)
    row = getattr(request.state, GUARD_SESSION, None)
    if row is None:
        row = await anyio.to_thread.run_sync(_signed_in, request, settings)
    return _session_identity(request, row)


def identify_caller(
    request: Request,
    settings: Settings,
    session: Session,
    credentials: HTTPAuthorizationCredentials | None,
) -> Identity:
    """`api_overseer`'s check, for a route that reads in one thread of its own with `session`
    (a frame: each dependency run in the thread pool is one more hop on a busy machine)."""
    if credentials is not None:
        token = credentials.credentials
        who = _known_token(request, settings, token) or identify(session, settings, token)
        return _token_identity(request, who)
    row = getattr(request.state, GUARD_SESSION, None) or browser_session(request, settings, session)
    return _session_identity(request, row)


def _known_token(request: Request, settings: Settings, token: str) -> Identity | None:
    """The caller a token names without the database: the guard's lookup, or the admin's."""
    who = getattr(request.state, BEARER_IDENTITY, None)
    if who is None and is_admin_token(settings, token):
        who = Identity(ADMIN, "admin")
    return who


def _token_identity(request: Request, who: Identity | None) -> Identity:
    if who is None:
        refuse_token(request)
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            INVALID_TOKEN,
            headers={"WWW-Authenticate": "Bearer"},
        )
    return who


def _session_identity(request: Request, row: OverseerSession | None) -> Identity:
    if row is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            SIGN_IN_FIRST,
            headers={"WWW-Authenticate": "Bearer"},
        )
    if request.method not in SAFE_METHODS and not hmac.compare_digest(
        request.headers.get(CSRF_HEADER, ""), row.csrf_token
    ):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "missing or wrong CSRF token")
    return Identity(row.overseer, row.role)


def _token_owner(settings: Settings, token: str) -> Identity | None:
    with read_session(settings.database_url) as session:
        return identify(session, settings, token)


def _signed_in(request: Request, settings: Settings) -> OverseerSession | None:
    with read_session(settings.database_url) as session:
        return browser_session(request, settings, session)


OverseerDep = Annotated[Identity, Depends(api_overseer)]
"""The signed-in person calling the API (an overseer or the admin)."""


def require_admin(who: Identity) -> Identity:
    if not who.is_admin:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            f"{who.name} is an overseer: only an admin starts and cancels runs and manages "
            "overseers",
        )
    return who


def api_admin(who: OverseerDep) -> Identity:
    return require_admin(who)


AdminDep = Annotated[Identity, Depends(api_admin)]
"""The signed-in admin calling the API (403 for an overseer)."""


async def page_session(request: Request, settings: SettingsDep) -> OverseerSession:
    """The browser session of a page request, or a redirect to the sign-in page. A write's was
    checked by the guard a moment ago (`GUARD_SESSION`); anything else is read in the thread
    pool."""
    row = getattr(request.state, GUARD_SESSION, None)
    if row is None:
        row = await anyio.to_thread.run_sync(_read_browser_session, request, settings)
    if row is None:
        raise SignInRequired()
    return row


def _read_browser_session(request: Request, settings: Settings) -> OverseerSession | None:
    with read_session(settings.database_url) as session:
        return browser_session(request, settings, session)


PageSessionDep = Annotated[OverseerSession, Depends(page_session)]


def check_csrf(row: OverseerSession, given: str | None) -> None:
    """Forms carry the session's CSRF token in a hidden field (htmx sends the header too)."""
    if not given or not hmac.compare_digest(given, row.csrf_token):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "missing or wrong CSRF token")


class SignInLimiter:
    """At most `limit` wrong tokens (sign-in form or API) per client address in any `window_s`
    seconds (per server process); past it, a wrong token is 429 until the oldest failure leaves
    the window. A right token always passes: the limit slows wrong guesses, and cannot lock out
    a person who shares an address (a proxy, a NAT) with someone guessing.

    The address is the connection's, or the one a trusted proxy forwarded
    (`Settings.trusted_proxies`: by default no forwarded header is believed, so a spoofed
    `X-Forwarded-For` is one more failure from the sender). At most `max_clients` addresses are
    remembered, the least recently failed forgotten first (20 000 spoofed ones grew an unbounded
    table by 23 MB).
    """

    def __init__(self, limit: int, window_s: float, max_clients: int = 10_000) -> None:
        self.limit, self.window_s, self.max_clients = limit, window_s, max_clients
        self._failures: OrderedDict[str, deque[float]] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._failures)

    def _recent(self, client: str, now: float) -> deque[float]:
        failures = self._failures.get(client)
        if failures is None:
            failures = self._failures[client] = deque(maxlen=self.limit)
            while len(self._failures) > self.max_clients:
                self._failures.popitem(last=False)
        while failures and failures[0] <= now - self.window_s:
            failures.popleft()
        return failures

    def refuse(self, client: str) -> None:
        """Counts a wrong token from `client`; raises 429 once it has had `limit` of them in the
        window (the failure is not counted then: the window ends as announced)."""
        now = time.monotonic()
        with self._lock:
            failures = self._recent(client, now)
            if len(failures) >= self.limit:
                wait = int(failures[0] + self.window_s - now) + 1
                raise HTTPException(
                    status.HTTP_429_TOO_MANY_REQUESTS,
                    f"too many wrong tokens from {client}: try again in {wait} s",
                    headers={"Retry-After": str(wait)},
                )
            failures.append(now)
            self._failures.move_to_end(client)


def client_address(request: Request) -> str:
    """The caller's address, as the limiter counts it (see `SignInLimiter`)."""
    return request.client.host if request.client else "unknown"


def refuse_token(request: Request) -> None:
    """A wrong token: counted against the caller's address, 429 past the limit."""
    request.app.state.signin_limiter.refuse(client_address(request))
