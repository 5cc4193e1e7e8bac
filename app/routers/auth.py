"""Signing in and out of the pages with the overseer token (a session cookie, HttpOnly)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form, Request, status
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from app.db import write_session
from app.deps import (
    SESSION_COOKIE,
    PageSessionDep,
    SettingsDep,
    check_csrf,
    open_session,
    token_matches,
)
from app.models import OverseerSession
from app.templating import templates

router = APIRouter(tags=["auth"], include_in_schema=False)


def _local(next_url: str | None) -> str:
    """Only same-site paths: `next` must not send a person to another site."""
    if next_url and next_url.startswith("/") and not next_url.startswith("//"):
        return next_url
    return "/runs"


def _signed_in(request: Request, settings: SettingsDep, name: str, next_url: str) -> Response:
    row = open_session(settings, name)
    response = RedirectResponse(_local(next_url), status.HTTP_303_SEE_OTHER)
    response.set_cookie(
        SESSION_COOKIE,
        row.id,
        httponly=True,
        samesite="lax",
        secure=request.url.scheme == "https",
        max_age=30 * 24 * 3600,
    )
    return response


@router.get("/signin", response_class=HTMLResponse)
def signin_page(
    request: Request,
    settings: SettingsDep,
    next: str = "/runs",
    token: str | None = None,
    name: str = "overseer",
) -> Response:
    """The sign-in form; the link printed at start (`?token=...`) signs in directly."""
    if token is not None and token_matches(settings, token):
        return _signed_in(request, settings, name, next)
    error = "that token is not the overseer token" if token is not None else None
    return templates.TemplateResponse(
        request,
        "signin.html",
        {"next": _local(next), "error": error, "name": name, "token": "", "overseer": None},
        status_code=status.HTTP_401_UNAUTHORIZED if error else status.HTTP_200_OK,
    )


@router.post("/signin", response_class=HTMLResponse)
def signin(
    request: Request,
    settings: SettingsDep,
    token: Annotated[str, Form()],
    name: Annotated[str, Form()] = "overseer",
    next: Annotated[str, Form()] = "/runs",
) -> Response:
    if token_matches(settings, token):
        return _signed_in(request, settings, name, next)
    return templates.TemplateResponse(
        request,
        "signin.html",
        {
            "next": _local(next),
            "error": "that token is not the overseer token",
            "name": name,
            "token": "",
            "overseer": None,
        },
        status_code=status.HTTP_401_UNAUTHORIZED,
    )


@router.post("/signout")
def signout(
    settings: SettingsDep, session_row: PageSessionDep, csrf_token: Annotated[str, Form()] = ""
) -> Response:
    check_csrf(session_row, csrf_token)
    with write_session(settings.database_url) as session:
        row = session.get(OverseerSession, session_row.id)
        if row is not None:
            session.delete(row)
    response = RedirectResponse("/signin", status.HTTP_303_SEE_OTHER)
    response.delete_cookie(SESSION_COOKIE)
    return response
