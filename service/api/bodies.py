"""Request bodies checked before a route's parameters are read from them (every router's route class).

- A route that takes a JSON body reads it through service.api.jsonin (bounded: size, depth, number length),
  and a body of another type (a form) is refused with a sentence naming the fields to send, not
  pydantic's message about dictionaries.
- A route that takes a form refuses fields it does not know (a misspelt `topk` would otherwise be
  ignored, and the default used silently), naming the fields it accepts.
"""

from __future__ import annotations

import email.message
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import params
from fastapi.routing import APIRoute
from pydantic import BaseModel
from starlette.exceptions import HTTPException
from starlette.formparsers import MultiPartException
from starlette.requests import Request
from starlette.responses import Response

from service.api.jsonin import limits_of, parse_json
from service.errors import InvalidInput, PayloadTooLarge


def _body_aliases(dependant: Any) -> tuple[str, ...]:
    """The names of the body fields a route and its dependencies declare."""
    names, todo = [], [dependant]
    while todo:
        current = todo.pop()
        names += [f.alias for f in current.body_params]
        todo += current.dependencies
    return tuple(dict.fromkeys(names))


def _is_json(content_type: str) -> bool:
    message = email.message.Message()
    message["content-type"] = content_type
    subtype = message.get_content_subtype()
    is_json = subtype == "json" or subtype.endswith("+json")
    return message.get_content_maintype() == "application" and is_json


class CheckedRoute(APIRoute):
    """An APIRoute whose body is checked first (module docstring)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()
        form_fields: tuple[str, ...] | None = None
        json_fields: tuple[str, ...] | None = None
        body = self.body_field
        if body is not None and isinstance(body.field_info, params.Form):
            form_fields = _body_aliases(self.dependant)
        elif body is not None:
            model = body.field_info.annotation
            fields = model.model_fields if isinstance(model, type) and issubclass(model, BaseModel) else {}
            json_fields = tuple(fields)
        if form_fields is None and json_fields is None:
            return handler

        async def checked(request: Request) -> Response:
            if json_fields is not None:
                await _check_json(request, json_fields)
            elif form_fields is not None:
                await _check_form(request, form_fields)
            return await handler(request)

        return checked


async def _check_json(request: Request, fields: tuple[str, ...]) -> None:
    """The JSON body parsed within the limits and kept where the route reads it (Request.json)."""
    body = await request.body()
    if not body:
        return  # the route says which fields are missing
    content_type = request.headers.get("content-type", "")
    shape = "{" + ", ".join(f'"{f}": ...' for f in fields) + "}" if fields else "a JSON object"
    if not content_type or not _is_json(content_type):
        sent = f"a body of type {content_type}" if content_type else "a body without a Content-Type"
        raise InvalidInput(
            f"this route takes a JSON body with the header Content-Type: application/json, like "
            f"{shape}; it got {sent} (a form is not accepted here)"
        )
    service = request.app.state.service
    request._json = parse_json(body, "body", limits_of(service.settings), f"send {shape}")


async def _check_form(request: Request, accepted: tuple[str, ...]) -> None:
    """InvalidInput naming a form field the route does not take, and the ones it does."""
    content_type = request.headers.get("content-type", "")
    if not content_type.startswith(("multipart/form-data", "application/x-www-form-urlencoded")):
        return  # the route says what is missing
    try:
        form = await request.form()  # kept: the route reads the same parsed form
    except MultiPartException as error:
        if "exceeded maximum size" in error.message:
            raise PayloadTooLarge(
                f"a form field is too long: {error.message} Send a long text (such as poses) as a file "
                "part of the form instead"
            ) from error
        raise InvalidInput(f"the form body cannot be read: {error.message}") from error
    except HTTPException:
        raise
    except Exception as error:  # a body cut off or otherwise unreadable: FastAPI's own answer to it
        raise HTTPException(400, "There was an error parsing the body") from error
    unknown = sorted({key for key in form if key not in accepted})
    if unknown:
        names = ", ".join(f"'{name}'" for name in unknown)
        raise InvalidInput(
            f"unknown form field {names}; this route accepts {', '.join(accepted)} (see /docs)"
        )
