"""Rendering every error as application/problem+json, and the handlers that do it.

One renderer (`problem_response`) for every answer that is not a success, whether a route raised it
or a middleware refuses a request before the app sees it. Errors from below the service are translated
into the service's family (`as_service_error`): gtp's time budget to 503, a database that is locked,
out of connections or unreachable to 503 with Retry-After. Anything else is a bug: 500, logged, and
the connection closed (`Connection: close`) so a keep-alive client never reuses a broken one.
"""

from __future__ import annotations

import logging
from typing import Any

import sqlalchemy as sa
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import Receive, Scope, Send

from gtp.budget import BudgetExceeded, Cancelled
from service.api.schemas import Problem
from service.errors import DatabaseUnavailable, InvalidInput, ServiceError, TimedOut
from service.store.db import is_unavailable

log = logging.getLogger("gtp.service")

# The error answers a route may give, for the OpenAPI document.
PROBLEMS: dict[int | str, dict[str, Any]] = {
    code: {"model": Problem, "content": {"application/problem+json": {}}}
    for code in (401, 404, 413, 415, 422, 503)
}
# Seconds a client is told to wait after a database failure.
DATABASE_RETRY_AFTER = 5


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


def service_problem(error: ServiceError) -> JSONResponse:
    return problem_response(error.status, error.title, error.detail, error.type, error.headers())


async def send_problem(error: ServiceError, scope: Scope, receive: Receive, send: Send) -> None:
    """Answer an ASGI request with the problem, from a middleware, without reading its body."""
    response = service_problem(error)
    response.headers["Connection"] = "close"  # the unread body must not be taken for the next request
    await response(scope, receive, send)


def as_service_error(error: BaseException) -> ServiceError | None:
    """The service error a lower-level failure means to the user, or None when it is a bug."""
    if isinstance(error, ServiceError):
        return error
    if isinstance(error, Cancelled):
        return TimedOut("the request was cancelled because the client disconnected", retry_after=1)
    if isinstance(error, BudgetExceeded):
        return TimedOut(
            f"the request took longer than the time budget of {error.seconds:g} s "
            "(GTP_REQUEST_TIMEOUT_S) and was stopped; send a simpler mesh (fewer faces, one clean "
            "surface), or retry when the server is less busy",
            retry_after=max(1, int(error.seconds)),
        )
    if isinstance(error, sa.exc.SQLAlchemyError) and is_unavailable(error):
        log.warning("database unavailable: %s", str(error).splitlines()[0])
        return DatabaseUnavailable(
            "the database is busy or cannot be reached (locked by another writer, out of "
            "connections, or down); nothing was changed, retry after the Retry-After seconds",
            retry_after=DATABASE_RETRY_AFTER,
        )
    if isinstance(error, sa.exc.DataError):
        # A value the database refuses to store or compare (Postgres: a NUL character in text, a number
        # beyond its column): the request's, since every route checks its ids and lengths first.
        log.warning("database refused a value: %s", str(error).splitlines()[0])
        return InvalidInput(
            "a value of the request cannot be stored or looked up (a NUL character in a text, or a number "
            "out of range); remove NUL (\\x00) characters and send values within the documented ranges"
        )
    return None


def _validation_detail(error: RequestValidationError) -> str:
    parts = []
    for item in error.errors():
        where = ".".join(str(x) for x in item.get("loc", ()) if x not in ("body", "query", "path"))
        parts.append(
            f"field '{where}': {item.get('msg', 'invalid')}" if where else item.get("msg", "invalid")
        )
    return "; ".join(parts) + "; see /docs for the expected fields"


async def _problem(request: Request, error: Exception) -> JSONResponse:
    translated = as_service_error(error)
    if translated is None:
        return await _bug(request, error)
    return service_problem(translated)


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
    log.exception("unhandled error on %s %s", request.method, request.url.path, exc_info=error)
    return problem_response(
        500,
        "Internal error",
        "the server failed; this is a bug, please report it",
        "about:blank",
        {"Connection": "close"},
    )


def add_problem_handlers(app: FastAPI) -> None:
    """Every error the app can raise rendered as a problem: user errors as 4xx, unavailability as 503,
    anything else 500."""
    for kind in (ServiceError, BudgetExceeded, sa.exc.SQLAlchemyError):
        app.add_exception_handler(kind, _problem)
    app.add_exception_handler(RequestValidationError, _invalid_request)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _bug)
