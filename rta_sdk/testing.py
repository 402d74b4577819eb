"""Test helpers that ship with the SDK (no third-party imports).

:class:`FakeClock` is a manually advanced clock, modelled on trio's ``MockClock``: time
moves only when told to, or by ``autojump_ns`` on every read, so that budgets and
deadlines are deterministic in tests.
"""

from __future__ import annotations


class FakeClock:
    """A clock that only moves when advanced (or by ``autojump_ns`` on every read)."""

    __slots__ = ("_t", "autojump_ns")

    def __init__(self, start_ns: int = 0, autojump_ns: int = 0) -> None:
        self._t = start_ns
        self.autojump_ns = autojump_ns

    def now_ns(self) -> int:
        t = self._t
        self._t += self.autojump_ns
        return t

    def advance(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError("FakeClock cannot go backwards")
        self._t += int(seconds * 1e9)

    def advance_ns(self, ns: int) -> None:
        if ns < 0:
            raise ValueError("FakeClock cannot go backwards")
        self._t += ns
