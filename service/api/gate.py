"""Refusing requests before their body is read: over the upload limit (413), or a protected route
without the right key (401)."""

from __future__ import annotations

import hmac

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.problems import send_problem
from service.errors import PayloadTooLarge, Unauthorized

# Room for the multipart envelope and the small form fields around the file itself; the file is
# checked against the exact limit as it is read (service.api.deps.read_upload).
ENVELOPE_BYTES = 64 * 1024
# Routes that compute on an upload and store nothing (the viewer's transfer too): protected only with
# GTP_PROTECT=all.
COMPUTE_PATHS = frozenset(
    {"/segment", "/grasps", "/transfer", "/transfer/view", "/grasps/evaluate", "/grasps/simulate"}
)
WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})


class _BodyTooLarge(Exception):
    pass


def check_key(authorization: str | None, key: str | None) -> None:
    """Nothing when no key is configured or the Authorization header carries it as a bearer token;
    Unauthorized otherwise."""
    if not key:
        return
    scheme, _, token = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise Unauthorized(
            "this request needs the header 'Authorization: Bearer <key>' (the server's GTP_API_KEY)"
        )
    if not hmac.compare_digest(token.strip().encode(), key.encode()):
        raise Unauthorized("the bearer key is wrong; send the server's GTP_API_KEY")


def needs_key(method: str, path: str, protect: str) -> bool:
    """Whether a request must carry the key: every write; the compute routes too with protect='all'."""
    if method not in WRITE_METHODS:
        return False
    return protect == "all" or path.rstrip("/") not in COMPUTE_PATHS


class KeyGate:
    """ASGI middleware: 401 for a protected request without the key, before a byte of its body is read."""

    def __init__(self, app: ASGIApp, key: str | None, protect: str = "writes") -> None:
        self.app = app
        self.key = key
        self.protect = protect

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and self.key and needs_key(scope["method"], scope["path"], self.protect):
            headers = dict(scope.get("headers") or [])
            try:
                check_key(headers.get(b"authorization", b"").decode("latin-1"), self.key)
            except Unauthorized as error:
                await send_problem(error, scope, receive, send)
                return
        await self.app(scope, receive, send)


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
            await self._refuse(scope, receive, send, f"is {int(declared)} bytes")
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
            await self._refuse(scope, receive, send, f"passed {self.max_body} bytes")

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, size: str) -> None:
        error = PayloadTooLarge(
            f"the request body {size}, more than the upload limit of {self.max_bytes} bytes "
            "(GTP_MAX_UPLOAD_BYTES); send a smaller or simplified mesh"
        )
        await send_problem(error, scope, receive, send)
