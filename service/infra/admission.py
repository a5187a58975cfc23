"""Admission control for heavy requests: a bounded number computing, a bounded queue, a time budget.

Heavy requests are the ones that load a mesh and segment, plan or transfer (POST /parts, /segment,
/grasps, /transfer). For each:
- `HeavyRequests` (ASGI middleware) answers 503 with Retry-After at once when every worker is busy and
  the queue is full, before the body is read; otherwise it opens a gtp time budget of
  GTP_REQUEST_TIMEOUT_S around the request and cancels that budget if the client disconnects.
- `Admission.slot()` (a route dependency) waits for one of GTP_WORKERS slots, at most until the
  budget runs out, and holds it while the route computes in its worker thread.
- When the last heavy request in flight ends, `HeavyRequests` asks the C library to hand the heap's
  free pages back to the system (glibc's malloc_trim; nothing elsewhere): the large arrays of a big
  or refused upload are freed into the heap, which otherwise keeps them resident.
The budget is a context variable, so it follows the request into the thread that computes it;
geometry loops call gtp.budget.check_budget() and stop at the next check once it is spent.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import logging
import re
import sys
import threading
from collections.abc import Callable, Iterator

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gtp.budget import Budget, check_budget, current_budget, open_budget
from service.api.problems import send_problem
from service.errors import Overloaded

log = logging.getLogger("gtp.service")

HEAVY_PATHS = frozenset({"/parts", "/segment", "/grasps", "/transfer", "/grasps/evaluate", "/transfer/view"})
# Heavy routes with an id in their path: POST /objects/{id}/grasps checks every given pose on the mesh.
HEAVY_PATTERN = re.compile(r"/objects/\d+/grasps")
# How often a request waiting for a slot looks at its budget (deadline, client gone).
WAIT_SLICE_S = 0.25


_ASYNC_QUERY = re.compile(rb"(?:^|&)async=(?:true|1|yes|on)(?:&|$)", re.IGNORECASE)


def is_heavy(scope: Scope) -> bool:
    """A POST that computes on an upload; not POST /parts?async=true, which only queues a job."""
    if scope["type"] != "http" or scope["method"] != "POST":
        return False
    path = scope["path"].rstrip("/")
    if path == "/parts" and _ASYNC_QUERY.search(scope.get("query_string", b"")):
        return False
    return path in HEAVY_PATHS or HEAVY_PATTERN.fullmatch(path) is not None


class Admission:
    """`workers` slots for heavy work and room for `max_queue` requests waiting for one."""

    def __init__(self, workers: int, max_queue: int, retry_after_s: int = 5) -> None:
        self.workers = workers
        self.max_queue = max_queue
        self.retry_after_s = retry_after_s
        self._slots = threading.BoundedSemaphore(workers)
        self._lock = threading.Lock()
        self._admitted = 0  # computing or waiting

    @property
    def admitted(self) -> int:
        return self._admitted

    def full(self) -> bool:
        return self._admitted >= self.workers + self.max_queue

    def busy(self, detail: str) -> Overloaded:
        return Overloaded(
            f"{detail}; the server computes {self.workers} heavy request(s) at a time (GTP_WORKERS) and "
            f"queues {self.max_queue} more (GTP_MAX_QUEUE): retry after the Retry-After seconds",
            retry_after=self.retry_after_s,
        )

    @contextlib.contextmanager
    def slot(self) -> Iterator[None]:
        """Hold a worker slot for the block; Overloaded when the queue is full or the wait for a slot
        outlasts the request's budget (BudgetExceeded / Cancelled come from the budget itself)."""
        with self._lock:
            if self.full():
                raise self.busy("every worker is busy and the queue is full")
            self._admitted += 1
        try:
            self._acquire()
            try:
                yield
            finally:
                self._slots.release()
        finally:
            with self._lock:
                self._admitted -= 1

    def _acquire(self) -> None:
        budget = current_budget()
        while not self._slots.acquire(timeout=WAIT_SLICE_S):
            if budget is not None and budget.remaining() <= WAIT_SLICE_S:
                raise self.busy(f"no worker became free within the time budget of {budget.seconds:g} s")
            check_budget()  # a client that went away stops waiting


class _DisconnectWatch:
    """Wraps an ASGI receive: once the body is in, listens for the client going away and cancels the
    budget; a later receive() by the app gets the same message instead of racing the listener."""

    def __init__(self, receive: Receive, budget: Budget) -> None:
        self._receive = receive
        self._budget = budget
        self._listener: asyncio.Task[Message] | None = None

    async def receive(self) -> Message:
        if self._listener is not None:
            return await asyncio.shield(self._listener)
        message = await self._receive()
        if message["type"] == "http.disconnect":
            self._budget.cancel()
        elif message["type"] == "http.request" and not message.get("more_body", False):
            self._listener = asyncio.ensure_future(self._listen())
        return message

    async def _listen(self) -> Message:
        message = await self._receive()
        if message["type"] == "http.disconnect" and self._budget.remaining() > 0:
            log.info("client disconnected; its work stops at the next budget check")
            self._budget.cancel()
        return message

    def stop(self) -> None:
        if self._listener is not None and not self._listener.done():
            self._listener.cancel()


def heap_trimmer() -> Callable[[], object] | None:
    """glibc's malloc_trim(0), which returns every whole free page of the heaps to the system; None on
    other platforms and C libraries (musl, macOS, Windows), where there is nothing to call."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        trim = ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return lambda: trim(0)


class HeavyRequests:
    """ASGI middleware: early 503 when the queue is full, a cancellable time budget per heavy request,
    and the heap trimmed once no heavy request is in flight."""

    def __init__(self, app: ASGIApp, admission: Admission, timeout_s: float) -> None:
        self.app = app
        self.admission = admission
        self.timeout_s = timeout_s
        self.trim_heap = heap_trimmer()
        self._in_flight = 0  # heavy requests inside the app; touched only on the event loop

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if not is_heavy(scope):
            await self.app(scope, receive, send)
            return
        if self.admission.full():
            error = self.admission.busy("every worker is busy and the queue is full")
            await send_problem(error, scope, receive, send)
            return
        self._in_flight += 1
        try:
            with open_budget(self.timeout_s) as budget:
                watch = _DisconnectWatch(receive, budget)
                try:
                    await self.app(scope, watch.receive, send)
                finally:
                    watch.stop()
        finally:
            self._in_flight -= 1
            if self._in_flight == 0 and self.trim_heap is not None:
                # Off the event loop: trimming a heap with a few hundred MB of holes takes ~70 ms.
                asyncio.get_running_loop().run_in_executor(None, self.trim_heap)


class SingleFlight:
    """At most one computation per key at a time; the others wait for it to finish."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._running: dict[str, threading.Event] = {}

    @contextlib.contextmanager
    def lead(self, key: str) -> Iterator[bool]:
        """True inside the block when this caller computes `key`; False after waiting for another
        caller that was computing it (the caller then looks for its result)."""
        with self._lock:
            event = self._running.get(key)
            leader = event is None
            if event is None:
                event = self._running[key] = threading.Event()
        if not leader:
            while not event.wait(WAIT_SLICE_S):
                check_budget()
            yield False
            return
        try:
            yield True
        finally:
            with self._lock:
                del self._running[key]
            event.set()
