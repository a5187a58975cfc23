"""A cooperative time budget for long geometry: a deadline in a context variable, checked inside loops.

Pure: the standard library only. A caller (the service, a script) opens a budget around a piece of
work; the loops of segmentation, grasp planning and transfer call `check_budget()`, which raises
`BudgetExceeded` once the deadline has passed or the budget was cancelled (for example because the
client went away). Without an open budget `check_budget()` does nothing, so library users pay nothing.

The deadline lives in a `contextvars.ContextVar`: it follows the work into threads started with
`contextvars.copy_context().run` (asyncio's `to_thread`, anyio's and Starlette's thread pools do this).
"""

from __future__ import annotations

import contextvars
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field


class BudgetExceeded(RuntimeError):
    """The work ran past its deadline; `seconds` is the budget it had."""

    def __init__(self, seconds: float) -> None:
        super().__init__(f"the work took longer than its budget of {seconds:g} s")
        self.seconds = seconds


class Cancelled(BudgetExceeded):
    """The budget was cancelled before its deadline (the caller no longer wants the answer)."""

    def __init__(self, seconds: float) -> None:
        RuntimeError.__init__(self, "the work was cancelled")
        self.seconds = seconds


@dataclass
class Budget:
    """A deadline on the monotonic clock and a cancellation flag that any thread may set.

    seconds  : the length of the budget
    deadline : time.monotonic() value after which check_budget() raises
    """

    seconds: float
    deadline: float
    _cancelled: threading.Event = field(default_factory=threading.Event)

    @classmethod
    def from_seconds(cls, seconds: float) -> Budget:
        return cls(float(seconds), time.monotonic() + float(seconds))

    def cancel(self) -> None:
        """Make the next check_budget() under this budget raise Cancelled."""
        self._cancelled.set()

    @property
    def cancelled(self) -> bool:
        return self._cancelled.is_set()

    def remaining(self) -> float:
        """Seconds left before the deadline (negative once it has passed)."""
        return self.deadline - time.monotonic()

    def check(self) -> None:
        if self._cancelled.is_set():
            raise Cancelled(self.seconds)
        if time.monotonic() > self.deadline:
            raise BudgetExceeded(self.seconds)


_current: contextvars.ContextVar[Budget | None] = contextvars.ContextVar("gtp_budget", default=None)


def current_budget() -> Budget | None:
    """The budget open in this context, or None."""
    return _current.get()


@contextmanager
def open_budget(budget: Budget | float) -> Iterator[Budget]:
    """Run the block under `budget` (a Budget or a length in seconds); the previous one comes back after."""
    if not isinstance(budget, Budget):
        budget = Budget.from_seconds(budget)
    token = _current.set(budget)
    try:
        yield budget
    finally:
        _current.reset(token)


def check_budget() -> None:
    """Raise BudgetExceeded (or Cancelled) when the open budget is spent; nothing without one."""
    budget = _current.get()
    if budget is not None:
        budget.check()
