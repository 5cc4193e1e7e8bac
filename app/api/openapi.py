"""The OpenAPI schema as the API behaves: every error answer documented with the body it sends.

FastAPI documents a 422 whose `detail` is an array of validation errors, but this API sends one
readable message (`ErrorOut`), and it does not know of the answers given before a route runs
(`app.api.guard`: 400, 401, 413, 429, 503). Each operation gets them here, so a client generated
from the schema, or schemathesis, sees what the server really sends.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from starlette.routing import Match

from app.api.guard import MAX_BODY_BYTES
from app.settings import Settings
from trainer.envs import env_names
from trainer.envs.sandbox import ChildFailed, call_limited
from trainer.errors import OverseerError

log = logging.getLogger("overseer.openapi")

ERROR_REF = {"$ref": "#/components/schemas/ErrorOut"}
ERRORS = {
    "400": "a malformed body (its encoding or its Content-Length)",
    "401": "no or wrong overseer token",
    "403": "a write from a browser session without its CSRF token (X-CSRF-Token)",
    "404": "no such run or proposal (an id out of the database's range included)",
    "413": f"a body over {MAX_BODY_BYTES} bytes, refused before it is read",
    "422": "a value out of range or of the wrong type, or an env that cannot be run; "
    "the message says which and what is accepted",
    "429": "too many wrong tokens from this address (Retry-After says when to try again); a "
    "right token always passes",
    "503": "the database is busy or away (Retry-After says when to try again)",
}


def _error(description: str) -> dict[str, Any]:
    return {"description": description, "content": {"application/json": {"schema": ERROR_REF}}}


def _document_errors(path: str, method: str, operation: dict[str, Any]) -> None:
    responses = operation.setdefault("responses", {})
    params = operation.get("parameters", [])
    wanted = []
    if operation.get("security"):
        wanted += ["401", "429", "503"]
        if method not in ("get", "head", "options"):
            wanted.append("403")
    if any(p["in"] == "path" for p in params):
        wanted.append("404")
    if params or "requestBody" in operation:
        wanted.append("422")
    if "requestBody" in operation:
        wanted += ["400", "413"]
    for code in wanted:
        given = responses.get(code, {})
        responses[code] = {**_error(ERRORS[code]), "description": given.get("description")}
        if not responses[code]["description"]:
            responses[code]["description"] = ERRORS[code]


def _link(
    schema: dict[str, Any], source: tuple[str, str, str], target: tuple[str, str], param: str
) -> None:
    """An OpenAPI link: the `id` in `source`'s answer is `param` of `target` (a client, or
    schemathesis's stateful phase, follows a created run or a waiting proposal)."""
    method, path, code = source
    paths = schema.get("paths", {})
    response = paths.get(path, {}).get(method, {}).get("responses", {}).get(code)
    operation = paths.get(target[1], {}).get(target[0])
    if response is None or operation is None:
        return
    name = operation["operationId"]
    response.setdefault("links", {})[name] = {
        "operationId": name,
        "parameters": {param: "$response.body#/id"},
    }


def documented_openapi(app: FastAPI) -> dict[str, Any]:
    """The app's schema (cached on the app, like FastAPI's own) with every error answer."""
    if app.openapi_schema is None:
        schema = get_openapi(
            title=app.title,
            version=app.version,
            summary=app.summary,
            routes=app.routes,
        )
        for path, operations in schema.get("paths", {}).items():
            for method, operation in operations.items():
                _document_errors(path, method, operation)
        _link(schema, ("post", "/api/runs", "201"), ("get", "/api/runs/{run_id}"), "run_id")
        _link(
            schema,
            ("get", "/api/runs/{run_id}/proposal", "200"),
            ("post", "/api/proposals/{proposal_id}/decision"),
            "proposal_id",
        )
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        _list_envs(components, app.state.settings)
        # Nothing refers to FastAPI's validation error bodies any more.
        for name in ("HTTPValidationError", "ValidationError"):
            components.pop(name, None)
        app.openapi_schema = schema
    return app.openapi_schema


def _list_envs(components: dict[str, Any], settings: Settings) -> None:
    """The new-run bodies' `env` as the list of what this server runs: the built-in names, and
    the Gymnasium ids (registered, or `module:Id` of its `env_modules`) that build with no
    `env_kwargs` and have discrete actions, found once in a child process under the probe's
    limits. Where that fails the schema keeps its pattern (any id, refused with the reason)."""
    try:
        ids = call_limited(
            "trainer.envs.allowlist:runnable_env_ids",
            {"modules": list(settings.env_modules)},
            timeout_s=settings.probe_timeout_s,
            memory_mb=settings.probe_memory_mb,
        )
    except (ChildFailed, OverseerError) as failed:
        log.warning("the schema lists no envs (any id, then): finding them failed: %s", failed)
        return
    names = [*env_names(), *ids]
    for component in components.values():
        env = component.get("properties", {}).get("env")
        if env is not None and "anyOf" in env:
            env.pop("anyOf")
            env.pop("maxLength", None)
            env |= {"type": "string", "enum": names}
            env["description"] = (
                "a built-in name, a registered Gymnasium id, or module:Id of a module this "
                "server allows (OVERSEER_ENV_MODULES), among those that build and have discrete "
                "actions; its env_kwargs and its catastrophe rule are checked when the run is "
                "made (a 422 says why they do not work)"
            )


METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def allowed_methods(app: FastAPI, scope: dict[str, Any]) -> list[str]:
    """Every method some route serves at the request's path (Starlette's 405 names only the
    first matching route's), found by asking each route whether it would take that method."""
    allowed = []
    for method in METHODS:
        probe = {**scope, "method": method}
        if any(route.matches(probe)[0] == Match.FULL for route in app.router.routes):
            allowed.append(method)
    return allowed
