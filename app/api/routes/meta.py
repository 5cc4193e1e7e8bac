"""The routes about the service itself: liveness, the OpenAPI schema and its docs page."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import Response

from app.api.deps import OverseerDep, PageSessionDep

router = APIRouter()


@router.get("/healthz", tags=["health"])
def healthz() -> dict[str, str]:
    """Liveness; needs no token."""
    return {"status": "ok"}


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
