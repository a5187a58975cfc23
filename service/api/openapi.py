"""The OpenAPI document as the service really answers: errors as application/problem+json, bearer auth.

FastAPI files an error model under the route's own media type (application/json, or text/html for the
viewer pages) and adds its list-shaped 422 to any route with parameters; neither is what comes back.
`openapi_document` rewrites every 4xx answer to the one Problem schema under application/problem+json
and declares the bearer security scheme (Swagger's Authorize button) on every operation that needs the
key once GTP_API_KEY is set (service.api.gate.needs_key): every write, and the compute routes too with
GTP_PROTECT=all.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from service.api.gate import needs_key

PROBLEM_REF = {"$ref": "#/components/schemas/Problem"}
BEARER = {"bearer": {"type": "http", "scheme": "bearer", "description": "the server's GTP_API_KEY"}}
WRITE_SECURITY: dict[str, Any] = {"security": [{"bearer": []}]}


def _problem_answers(operation: dict[str, Any]) -> None:
    for code, answer in operation.get("responses", {}).items():
        if not code.isdigit():
            continue
        # Every 4xx is a problem; a 5xx when the route declared it as one (GET /health's 503 is a
        # degraded HealthOut, not a problem).
        declared = "application/problem+json" in answer.get("content", {})
        if 400 <= int(code) < 500 or (int(code) >= 500 and declared):
            answer["content"] = {"application/problem+json": {"schema": PROBLEM_REF}}


def openapi_document(app: FastAPI) -> dict[str, Any]:
    """The app's OpenAPI document, built once and kept on the app like FastAPI's own."""
    if app.openapi_schema:
        return app.openapi_schema
    document = get_openapi(
        title=app.title,
        version=app.version,
        description=app.description,
        routes=app.routes,
        tags=app.openapi_tags,
    )
    protect = app.state.service.settings.protect if hasattr(app.state, "service") else "writes"
    for path, operations in document.get("paths", {}).items():
        for method, operation in operations.items():
            _problem_answers(operation)
            if needs_key(method.upper(), path, protect):
                operation["security"] = WRITE_SECURITY["security"]
    components = document.setdefault("components", {})
    components.setdefault("securitySchemes", {}).update(BEARER)
    for unused in ("HTTPValidationError", "ValidationError"):
        components.get("schemas", {}).pop(unused, None)
    app.openapi_schema = document
    return document


def install_openapi(app: FastAPI) -> None:
    """Serve `openapi_document` at the app's openapi_url."""
    app.openapi = lambda: openapi_document(app)  # type: ignore[method-assign]
