"""Signing in and out of the pages with a personal token (a session cookie, HttpOnly), and the
admin's API for overseer accounts."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form, Request, status
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from app.api.deps import (
    SESSION_COOKIE,
    AdminDep,
    PageSessionDep,
    SessionDep,
    SettingsDep,
    check_csrf,
    open_session,
    refuse_token,
)
from app.core.db import write_session
from app.core.templating import templates
from app.models import OverseerSession
from app.schemas import ErrorOut, OverseerCreate, OverseerOut
from app.services import accounts

router = APIRouter(tags=["auth"], include_in_schema=False)
BAD_TOKEN = "that token is not an overseer's token (or it was revoked)"


def _local(next_url: str | None) -> str:
    """Only same-site paths: `next` must not send a person to another site."""
    if next_url and next_url.startswith("/") and not next_url.startswith("//"):
        return next_url
    return "/runs"


def _sign_in(
    request: Request, settings: SettingsDep, session: SessionDep, token: str, next_url: str
) -> Response:
    """Signs the token's owner in, or shows the form again (429 after too many failures)."""
    who = accounts.identify(session, settings, token)
    if who is None:
        refuse_token(request)
        return _form(request, next_url, BAD_TOKEN)
    row = open_session(settings, token, who)
    response = RedirectResponse(_local(next_url), status.HTTP_303_SEE_OTHER)
    response.set_cookie(
        SESSION_COOKIE,
        row.id,
        httponly=True,
        samesite="lax",
        # Behind a TLS proxy on another host the app sees plain HTTP: the setting says so.
        secure=settings.secure_cookies or request.url.scheme == "https",
        max_age=int(settings.session_ttl_s),
    )
    return response


def _form(request: Request, next_url: str, error: str | None, token: str = "") -> Response:
    response = templates.TemplateResponse(
        request,
        "signin.html",
        {"next": _local(next_url), "error": error, "overseer": None, "token": token},
        status_code=status.HTTP_401_UNAUTHORIZED if error else status.HTTP_200_OK,
    )
    if token:
        response.headers["Cache-Control"] = "no-store"  # the token is in the page
    return response


@router.get("/signin", response_class=HTMLResponse)
def signin_page(
    request: Request,
    next: str = "/runs",
    token: str | None = None,
) -> Response:
    """The sign-in form. A link with `?token=...` (printed at start) fills it in, and the person
    presses Sign in: a GET never signs in (a link on another site could sign a visitor in as
    someone else, and the token would sit in the history as a session's key)."""
    return _form(request, next, None, token or "")


@router.post("/signin", response_class=HTMLResponse)
def signin(
    request: Request,
    settings: SettingsDep,
    session: SessionDep,
    token: Annotated[str, Form()],
    next: Annotated[str, Form()] = "/runs",
) -> Response:
    return _sign_in(request, settings, session, token, next)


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


api = APIRouter(
    prefix="/api/overseers",
    tags=["overseers"],
    responses={
        401: {"model": ErrorOut, "description": "no or wrong overseer token"},
        403: {"model": ErrorOut, "description": "the caller is not an admin"},
    },
)


class NewOverseerOut(OverseerOut):
    token: str
    """The account's token: shown this once, stored only as a hash."""


@api.post(
    "",
    status_code=status.HTTP_201_CREATED,
    responses={
        409: {"model": ErrorOut, "description": "an overseer of that name exists already"},
        422: {"model": ErrorOut},
    },
)
def add_overseer(body: OverseerCreate, settings: SettingsDep, admin: AdminDep) -> NewOverseerOut:
    """Makes an account (admin only); the reply holds its token, shown only this once."""
    token = accounts.add_overseer(settings.database_url, body.name, body.role)
    return NewOverseerOut(name=body.name, role=body.role, revoked=False, token=token)


@api.get("")
def list_overseers(session: SessionDep, admin: AdminDep) -> list[OverseerOut]:
    return [
        OverseerOut(name=row.name, role=row.role, revoked=row.revoked_at is not None)
        for row in accounts.list_overseers(session)
    ]


@api.post(
    "/{name}/revoke", status_code=status.HTTP_204_NO_CONTENT, responses={404: {"model": ErrorOut}}
)
def revoke_overseer(name: str, settings: SettingsDep, admin: AdminDep) -> Response:
    """Ends the account's API access and browser sessions at once; its labels are kept."""
    accounts.revoke_overseer(settings.database_url, name)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
