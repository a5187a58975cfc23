"""Refusing request bodies over the upload limit before they are read whole."""

from __future__ import annotations

import json
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import PayloadTooLarge

# Room for the multipart envelope and the small form fields around the file itself; the file is
# checked against the exact limit as it is read (service.deps.read_upload).
ENVELOPE_BYTES = 64 * 1024


class _BodyTooLarge(Exception):
    pass


def problem_body(error: PayloadTooLarge) -> bytes:
    return json.dumps(
        {"type": error.type, "title": error.title, "status": error.status, "detail": error.detail}
    ).encode()


class UploadLimit:
    """ASGI middleware: 413 when Content-Length, or the bytes actually streamed, pass the limit."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.max_body = max_bytes + ENVELOPE_BYTES

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_body:
            await self._refuse(send, f"is {int(declared)} bytes")
            return

        received = 0
        exceeded = False
        started = False

        async def counting_receive() -> Message:
            nonlocal received, exceeded
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body:
                    exceeded = True
                    raise _BodyTooLarge()
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if exceeded:
                return  # the app's answer to a cut-off body is replaced by the 413 below
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except _BodyTooLarge:
            pass
        except Exception:
            if not exceeded:
                raise
        if exceeded and not started:
            await self._refuse(send, f"passed {self.max_body} bytes")

    async def _refuse(self, send: Send, size: str) -> None:
        error = PayloadTooLarge(
            f"the request body {size}, more than the upload limit of {self.max_bytes} bytes "
            "(GTP_MAX_UPLOAD_BYTES); send a smaller or simplified mesh"
        )
        body = problem_body(error)
        headers: list[Any] = [
            (b"content-type", b"application/problem+json"),
            (b"content-length", str(len(body)).encode()),
            (b"connection", b"close"),
        ]
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": body})
