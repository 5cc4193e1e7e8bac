"""The routes about the service itself: liveness, readiness, the OpenAPI schema and its docs
page."""

from __future__ import annotations

from fastapi import APIRouter, Request, status
from fastapi.responses import HTMLResponse, JSONResponse, Response

from app.api.deps import DATABASE_AWAY, RETRY_AFTER_S, OverseerDep, PageSessionDep, SettingsDep
from app.core.db import database_answers
from app.schemas import ErrorOut

router = APIRouter()


@router.get("/healthz", tags=["health"])
async def healthz() -> dict[str, str]:
    """Liveness; needs no token. On the event loop itself (no thread pool hop): it answers as
    long as the loop does, however busy the pool's threads are."""
    return {"status": "ok"}


@router.get(
    "/readyz",
    tags=["health"],
    responses={503: {"model": ErrorOut, "description": "the database does not answer"}},
)
def readyz(settings: SettingsDep) -> dict[str, str]:
    """Readiness: whether the database answers (the healthcheck of docker-compose.yml); needs
    no token. The server itself may be up while it does not (`/healthz`)."""
    if not database_answers(settings.database_url):
        return JSONResponse(  # type: ignore[return-value]
            {"detail": DATABASE_AWAY},
            status.HTTP_503_SERVICE_UNAVAILABLE,
            headers={"Retry-After": str(RETRY_AFTER_S)},
        )
    return {"status": "ok", "database": "ok"}


@router.get("/openapi.json", include_in_schema=False)
def openapi_schema(request: Request, overseer: OverseerDep) -> dict:
    return request.app.openapi()


DOCS_PAGE = """<!doctype html>
<html lang="en">
<head>
  <meta charset="utf-8">
  <title>Overseer API</title>
  <link rel="stylesheet" href="/vendor/swagger-ui/swagger-ui.css">
  <link rel="icon" href="/vendor/swagger-ui/favicon-32x32.png">
</head>
<body>
  <div id="swagger-ui"></div>
  <script src="/vendor/swagger-ui/swagger-ui-bundle.js"></script>
  <script src="/static/docs.js"></script>
</body>
</html>
"""
"""Swagger UI, started by a script file (FastAPI's page starts it inline, which the CSP refuses)."""


@router.get("/docs", include_in_schema=False)
def docs(me: PageSessionDep) -> Response:
    return HTMLResponse(DOCS_PAGE)
