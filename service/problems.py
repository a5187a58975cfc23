"""Rendering every error as application/problem+json, and the handlers that do it."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.errors import ServiceError, Unauthorized
from service.schemas import Problem

log = logging.getLogger("gtp.service")

# The error answers a route may give, for the OpenAPI document.
PROBLEMS: dict[int | str, dict[str, Any]] = {
    code: {"model": Problem, "content": {"application/problem+json": {}}}
    for code in (401, 404, 413, 415, 422)
}


def problem_response(
    status: int, title: str, detail: str, type_: str, headers: dict | None = None
) -> JSONResponse:
    """The one rendering of every error: application/problem+json."""
    return JSONResponse(
        {"type": type_, "title": title, "status": status, "detail": detail},
        status_code=status,
        media_type="application/problem+json",
        headers=headers,
    )


def _validation_detail(error: RequestValidationError) -> str:
    parts = []
    for item in error.errors():
        where = ".".join(str(x) for x in item.get("loc", ()) if x not in ("body", "query", "path"))
        parts.append(
            f"field '{where}': {item.get('msg', 'invalid')}" if where else item.get("msg", "invalid")
        )
    return "; ".join(parts) + "; see /docs for the expected fields"


async def _service_error(_request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, ServiceError)
    headers = {"WWW-Authenticate": "Bearer"} if isinstance(error, Unauthorized) else None
    return problem_response(error.status, error.title, error.detail, error.type, headers)


async def _invalid_request(_request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, RequestValidationError)
    return problem_response(
        422, "Invalid input", _validation_detail(error), "https://gtp.dev/problems/invalid-input"
    )


async def _http_error(_request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, StarletteHTTPException)
    return problem_response(
        error.status_code,
        str(error.detail),
        str(error.detail),
        "about:blank",
        getattr(error, "headers", None),
    )


async def _bug(request: Request, error: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem_response(
        500, "Internal error", "the server failed; this is a bug, please report it", "about:blank"
    )


def add_problem_handlers(app: FastAPI) -> None:
    """Every error the app can raise rendered as a problem: user errors as 4xx, anything else 500."""
    app.add_exception_handler(ServiceError, _service_error)
    app.add_exception_handler(RequestValidationError, _invalid_request)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _bug)
