"""The FastAPI application: `create_app()` wires settings, middleware, error handlers, routers."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from app.api.deps import SignInLimiter
from app.api.guard import Guard, GuardedApp
from app.api.handlers import install_error_handlers
from app.api.openapi import documented_openapi
from app.api.routes import auth, external, meta, pages, proposals, runs, stream
from app.live.best_return import best_returns
from app.live.renderer import Renderer
from app.settings import Settings, get_settings

ROOT = Path(__file__).resolve().parents[1]
VENDORED = {
    "/vendor/htmx": ROOT / "node_modules" / "htmx.org" / "dist",
    "/vendor/swagger-ui": ROOT / "node_modules" / "swagger-ui-dist",
}
log = logging.getLogger("overseer")


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """The render processes end with the app."""
    try:
        yield
    finally:
        app.state.renderer.close()


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app; without settings it reads `OVERSEER_*` (generating a token when none is set)."""
    settings = (settings or get_settings()).with_token()
    app = GuardedApp(
        title="Overseer",
        summary="Approve or block an RL agent's proposed actions until a blocker takes over.",
        version="0.1.0",
        # The schema and its docs page need the token too: `meta` serves them.
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.renderer = Renderer(
        settings.render_processes, settings.render_timeout_s, settings.render_memory_mb
    )
    best_returns.set_limits(settings.best_return_timeout_s, settings.probe_memory_mb)
    app.state.signin_limiter = SignInLimiter(settings.signin_limit, 60.0)
    app.add_middleware(Guard, settings=settings)
    install_error_handlers(app)
    app.openapi = lambda: documented_openapi(app)  # type: ignore[method-assign]
    for router in (meta.router, auth.router, auth.api, runs.router, proposals.router,
                   stream.router, pages.router, external.router):  # fmt: skip
        app.include_router(router)
    app.mount("/static", StaticFiles(directory=ROOT / "static"), name="static")
    for prefix, folder in VENDORED.items():
        if folder.is_dir():
            app.mount(prefix, StaticFiles(directory=folder), name=prefix.strip("/"))
        else:
            log.warning("%s is missing: run `npm install` (pages need it)", folder)
    return app
