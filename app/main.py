"""The FastAPI application: `create_app()` wires settings, routers, templates and error handlers."""

from __future__ import annotations

import logging
from pathlib import Path
from urllib.parse import quote

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import JSONResponse, PlainTextResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.deps import OverseerDep, PageSessionDep, SignInLimiter, SignInRequired
from app.errors import (
    AccountError,
    AlreadyDecidedError,
    AppError,
    NotFoundError,
    NotShownError,
    RunFinishedError,
)
from app.guard import Guard
from app.openapi import allowed_methods, documented_openapi
from app.routers import auth, pages, proposals, runs, stream
from app.settings import Settings, get_settings
from app.templating import templates
from trainer.errors import OverseerError

ROOT = Path(__file__).resolve().parents[1]
HTMX_DIST = ROOT / "node_modules" / "htmx.org" / "dist"
SWAGGER_DIST = ROOT / "node_modules" / "swagger-ui-dist"
log = logging.getLogger("overseer")


def _wants_json(request: Request) -> bool:
    return request.url.path.startswith("/api") or request.url.path == "/healthz"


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


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        response = _error(request, exc.status_code, str(exc.detail))
        response.headers.update(exc.headers or {})
        if exc.status_code == status.HTTP_405_METHOD_NOT_ALLOWED:
            response.headers["Allow"] = ", ".join(allowed_methods(request.app, request.scope))
        return response

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> Response:
        return _error(request, status.HTTP_422_UNPROCESSABLE_CONTENT, _validation_message(exc))

    @app.exception_handler(NotFoundError)
    async def not_found(request: Request, exc: NotFoundError) -> Response:
        return _error(request, status.HTTP_404_NOT_FOUND, str(exc))

    @app.exception_handler(AlreadyDecidedError)
    @app.exception_handler(NotShownError)
    @app.exception_handler(RunFinishedError)
    async def conflict(request: Request, exc: AppError) -> Response:
        return _error(request, status.HTTP_409_CONFLICT, str(exc))

    @app.exception_handler(AccountError)
    async def bad_account(request: Request, exc: AccountError) -> Response:
        return _error(request, status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc))

    @app.exception_handler(OverseerError)
    async def trainer_misuse(request: Request, exc: OverseerError) -> Response:
        return _error(request, status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc))

    @app.exception_handler(OperationalError)
    async def database_busy(request: Request, exc: OperationalError) -> Response:
        log.warning("database error on %s: %s", request.url.path, exc.orig)
        return _error(
            request, status.HTTP_503_SERVICE_UNAVAILABLE, "the database is busy; try again"
        )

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


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app; without settings it reads `OVERSEER_*` (generating a token when none is set)."""
    settings = (settings or get_settings()).with_token()
    app = FastAPI(
        title="Overseer",
        summary="Approve or block an RL agent's proposed actions until a blocker takes over.",
        version="0.1.0",
        # The schema and its docs page need the token too; they are added below.
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )
    app.state.settings = settings
    app.state.signin_limiter = SignInLimiter(settings.signin_limit, 60.0)
    app.add_middleware(Guard, settings=settings)
    _install_error_handlers(app)

    @app.get("/healthz", tags=["health"])
    def healthz() -> dict[str, str]:
        """Liveness; needs no token."""
        return {"status": "ok"}

    @app.get("/openapi.json", include_in_schema=False)
    def openapi_schema(overseer: OverseerDep) -> dict:
        return app.openapi()

    app.openapi = lambda: documented_openapi(app)  # type: ignore[method-assign]

    @app.get("/docs", include_in_schema=False)
    def docs(me: PageSessionDep) -> Response:
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title="Overseer API",
            swagger_js_url="/vendor/swagger-ui/swagger-ui-bundle.js",
            swagger_css_url="/vendor/swagger-ui/swagger-ui.css",
            swagger_favicon_url="/vendor/swagger-ui/favicon-32x32.png",
        )

    app.include_router(auth.router)
    app.include_router(auth.api)
    app.include_router(runs.router)
    app.include_router(proposals.router)
    app.include_router(stream.router)
    app.include_router(pages.router)
    app.mount("/static", StaticFiles(directory=ROOT / "static"), name="static")
    for prefix, folder in (("/vendor/htmx", HTMX_DIST), ("/vendor/swagger-ui", SWAGGER_DIST)):
        if folder.is_dir():
            app.mount(prefix, StaticFiles(directory=folder), name=prefix.strip("/"))
        else:
            log.warning("%s is missing: run `npm install` (pages need it)", folder)
    return app
