"""Exception handlers: each error becomes one clear message, JSON for the API and a small page for
browsers; a page that needs a sign-in redirects to it."""

from __future__ import annotations

import logging
from urllib.parse import quote

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, RedirectResponse, Response
from sqlalchemy.exc import InterfaceError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.deps import DATABASE_AWAY, RETRY_AFTER_S, SignInRequired
from app.api.openapi import allowed_methods
from app.core.templating import templates
from app.errors import (
    AccountError,
    AccountExistsError,
    AlreadyDecidedError,
    AppError,
    NotFoundError,
    NothingToTakeBackError,
    NotShownError,
    RunFinishedError,
    UnknownActionError,
)
from trainer.errors import OverseerError

log = logging.getLogger("overseer")


def _wants_json(request: Request) -> bool:
    return request.url.path.startswith("/api") or request.url.path in ("/healthz", "/readyz")


def _error(request: Request, code: int, message: str) -> Response:
    """A clear message for the client: JSON for the API, a small page for browsers."""
    if _wants_json(request):
        return JSONResponse({"detail": message}, status_code=code)
    return templates.TemplateResponse(
        request, "error.html", {"code": code, "message": message}, status_code=code
    )


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for error in exc.errors():
        if error["type"] == "json_invalid":
            parts.append(f"malformed JSON body: {error.get('ctx', {}).get('error', error['msg'])}")
            continue
        where = ".".join(str(p) for p in error["loc"] if p not in ("body", "query", "path"))
        parts.append(f"{where}: {error['msg']}" if where else error["msg"])
    return "; ".join(parts) or "invalid request"


def _id_out_of_range(exc: RequestValidationError) -> str | None:
    """The 404 message when the only fault is a path id of digits too many to parse (5001 digits
    were a 422): like an id past 2**63 - 1, it names no row."""
    errors = exc.errors()
    if not errors or any(e["loc"][0] != "path" for e in errors):
        return None
    error = errors[0]
    value = error.get("input")
    if not (isinstance(value, str) and value.lstrip("-").isdigit()):
        return None
    shown = value if len(value) <= 24 else f"{value[:12]}... ({len(value)} digits)"
    return f"{str(error['loc'][-1]).removesuffix('_id')} {shown} not found"


def install_error_handlers(app: FastAPI) -> None:
    """Every error as a clear message: the domain's errors to their status codes, anything
    unexpected to a 500 that names only its type (the log has the trace)."""

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        response = _error(request, exc.status_code, str(exc.detail))
        response.headers.update(exc.headers or {})
        if exc.status_code == status.HTTP_405_METHOD_NOT_ALLOWED:
            response.headers["Allow"] = ", ".join(allowed_methods(request.app, request.scope))
        return response

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> Response:
        missing = _id_out_of_range(exc)
        if missing is not None:
            return _error(request, status.HTTP_404_NOT_FOUND, missing)
        return _error(request, status.HTTP_422_UNPROCESSABLE_CONTENT, _validation_message(exc))

    @app.exception_handler(NotFoundError)
    async def not_found(request: Request, exc: NotFoundError) -> Response:
        return _error(request, status.HTTP_404_NOT_FOUND, str(exc))

    @app.exception_handler(AccountExistsError)
    @app.exception_handler(AlreadyDecidedError)
    @app.exception_handler(NotShownError)
    @app.exception_handler(NothingToTakeBackError)
    @app.exception_handler(RunFinishedError)
    async def conflict(request: Request, exc: AppError) -> Response:
        return _error(request, status.HTTP_409_CONFLICT, str(exc))

    @app.exception_handler(AccountError)
    @app.exception_handler(UnknownActionError)
    @app.exception_handler(OverseerError)
    async def misuse(request: Request, exc: Exception) -> Response:
        return _error(request, status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc))

    @app.exception_handler(OperationalError)
    @app.exception_handler(InterfaceError)
    async def database_away(request: Request, exc: OperationalError | InterfaceError) -> Response:
        log.warning("database error on %s: %s", request.url.path, exc.orig)
        response = _error(request, status.HTTP_503_SERVICE_UNAVAILABLE, DATABASE_AWAY)
        response.headers["Retry-After"] = str(RETRY_AFTER_S)
        return response

    @app.exception_handler(SignInRequired)
    async def sign_in(request: Request, exc: SignInRequired) -> Response:
        if request.url.path.startswith("/runs/") and request.url.path.endswith("/stream"):
            # One answer whatever the run id, so a stranger cannot learn which runs exist.
            return PlainTextResponse("sign in first", status.HTTP_401_UNAUTHORIZED)
        target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
        return RedirectResponse(f"/signin?next={quote(target)}", status.HTTP_303_SEE_OTHER)

    @app.exception_handler(Exception)
    async def unexpected(request: Request, exc: Exception) -> Response:
        log.exception("unhandled error on %s", request.url.path)
        return _error(
            request,
            status.HTTP_500_INTERNAL_SERVER_ERROR,
            f"internal error ({type(exc).__name__}); the server log has the details",
        )
