"""Injectable monotonic time.

Everything that measures durations or deadlines takes a :class:`Clock`; the default reads
``time.monotonic_ns``. Tests use :class:`rta_sdk.testing.FakeClock`.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """A monotonic clock in integer nanoseconds."""

    def now_ns(self) -> int:
        """Current monotonic time [ns]."""
        ...


class MonotonicClock:
    """The system monotonic clock."""

    __slots__ = ()

    def now_ns(self) -> int:
        return time.monotonic_ns()


SYSTEM_CLOCK: Clock = MonotonicClock()


class Deadline:
    """A budget in milliseconds turned into an absolute deadline once."""

    __slots__ = ("_clock", "end_ns", "start_ns")

    def __init__(self, clock: Clock, budget_ms: float | None) -> None:
        self._clock = clock
        self.start_ns = clock.now_ns()
        self.end_ns = None if budget_ms is None else self.start_ns + int(budget_ms * 1e6)

    def expired(self) -> bool:
        return self.end_ns is not None and self._clock.now_ns() >= self.end_ns

    def elapsed_ms(self) -> float:
        return (self._clock.now_ns() - self.start_ns) / 1e6
