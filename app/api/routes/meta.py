"""The routes about the service itself: liveness, readiness, the OpenAPI schema and its docs
page."""

from __future__ import annotations

from fastapi import APIRouter, Request, status
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import JSONResponse, Response

from app.api.deps import DATABASE_AWAY, RETRY_AFTER_S, OverseerDep, PageSessionDep, SettingsDep
from app.core.db import database_answers
from app.schemas import ErrorOut

router = APIRouter()


@router.get("/healthz", tags=["health"])
def healthz() -> dict[str, str]:
    """Liveness; needs no token."""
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


@router.get("/docs", include_in_schema=False)
def docs(me: PageSessionDep) -> Response:
    return get_swagger_ui_html(
        openapi_url="/openapi.json",
        title="Overseer API",
        swagger_js_url="/vendor/swagger-ui/swagger-ui-bundle.js",
        swagger_css_url="/vendor/swagger-ui/swagger-ui.css",
        swagger_favicon_url="/vendor/swagger-ui/favicon-32x32.png",
    )
