"""Request dependencies, as `Annotated` aliases so endpoint signatures read as sentences."""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from app.db import read_session, write_session
from app.models import OverseerSession
from app.settings import Settings

SESSION_COOKIE = "overseer_session"
CSRF_HEADER = "X-CSRF-Token"
OVERSEER_HEADER = "X-Overseer"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
_NAME_RE = re.compile(r"[^\w .@-]")


class SignInRequired(Exception):  # noqa: N818 - a redirect signal for pages
    """A page was asked for without a valid session; the app redirects to the sign-in page."""


# The dependencies are `async def` on purpose: a sync one costs a thread-pool hop per request, and
# these do no more than SQLite point reads (WAL readers never wait for a lock).


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


async def get_session(settings: SettingsDep) -> AsyncIterator[Session]:
    session = read_session(settings.database_url)
    try:
        yield session
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(get_session)]
"""A read session; writes go through `app.db.write_session` so they commit before the reply."""


def clean_name(name: str) -> str:
    """An overseer's display name, as stored beside each decision."""
    name = _NAME_RE.sub("", name).strip()[:64]
    return name or "overseer"


def token_fingerprint(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def token_matches(settings: Settings, given: str) -> bool:
    assert settings.token is not None, "create_app() always fills the token"
    return hmac.compare_digest(given.encode(), settings.token.encode())


def open_session(settings: Settings, overseer: str) -> OverseerSession:
    """Stores a new browser session for a person who gave the right token."""
    assert settings.token is not None
    row = OverseerSession(
        id=secrets.token_urlsafe(32),
        overseer=clean_name(overseer),
        csrf_token=secrets.token_urlsafe(24),
        token_fingerprint=token_fingerprint(settings.token),
    )
    with write_session(settings.database_url) as session:
        session.add(row)
    return row


def browser_session(
    request: Request, settings: Settings, session: Session
) -> OverseerSession | None:
    """The signed-in session named by the cookie, if it is valid for the current token."""
    key = request.cookies.get(SESSION_COOKIE)
    if not key:
        return None
    row = session.get(OverseerSession, key)
    assert settings.token is not None
    if row is None or not hmac.compare_digest(
        row.token_fingerprint, token_fingerprint(settings.token)
    ):
        return None
    return row


_bearer_scheme = HTTPBearer(auto_error=False, description="the overseer token (OVERSEER_TOKEN)")


async def api_overseer(
    request: Request,
    settings: SettingsDep,
    session: SessionDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer_scheme)],
) -> str:
    """Who is calling the API: a Bearer token (name from `X-Overseer`), or a browser session
    (with its CSRF token in `X-CSRF-Token` on writes)."""
    bearer = credentials.credentials if credentials is not None else None
    if bearer is not None:
        if not token_matches(settings, bearer):
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "invalid overseer token")
        return clean_name(request.headers.get(OVERSEER_HEADER, "api"))
    row = browser_session(request, settings, session)
    if row is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "sign in first: send 'Authorization: Bearer <OVERSEER_TOKEN>'",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if request.method not in SAFE_METHODS and not hmac.compare_digest(
        request.headers.get(CSRF_HEADER, ""), row.csrf_token
    ):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "missing or wrong CSRF token")
    return row.overseer


OverseerDep = Annotated[str, Depends(api_overseer)]
"""The name of the signed-in overseer calling the API."""


async def page_session(
    request: Request, settings: SettingsDep, session: SessionDep
) -> OverseerSession:
    """The browser session of a page request, or a redirect to the sign-in page."""
    row = browser_session(request, settings, session)
    if row is None:
        raise SignInRequired()
    return row


PageSessionDep = Annotated[OverseerSession, Depends(page_session)]


def check_csrf(row: OverseerSession, given: str | None) -> None:
    """Forms carry the session's CSRF token in a hidden field (htmx sends the header too)."""
    if not given or not hmac.compare_digest(given, row.csrf_token):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "missing or wrong CSRF token")
