"""The session/epoch rule for ``seq`` (docs/bridge.md, "Sequence numbers and sessions").

Per input key the bridge remembers the session id and seq of the last *accepted* message and
when it arrived. A message is admitted when

1. it is the first on its key, or
2. its ``session`` differs from the remembered one (a restarted client picks a new random
   id: its seq starts again), or
3. the last accepted message is older than the key's maximum age (the input is stale
   anyway, so nothing it said can be overtaken: a client restarted without a session id, or
   one locked out by a stray huge seq, is back after at most that age), or
4. its seq is greater than the remembered one.

Anything else is out of order. Only :meth:`SeqTracker.commit` moves the remembered state,
and the bridge calls it only for messages it accepted in full.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class Admission(str, Enum):
    FIRST = "first"
    NEW_SESSION = "new-session"
    STALE_RESET = "stale-reset"
    IN_ORDER = "in-order"
    OUT_OF_ORDER = "out-of-order"


@dataclass(slots=True)
class _Last:
    session: str | None
    seq: int
    rx_ns: int


class SeqTracker:
    """The sequence state of one input key. ``max_age_ns`` is the key's maximum age [ns]."""

    __slots__ = ("_last", "counts", "max_age_ns")

    def __init__(self, max_age_ns: int) -> None:
        self.max_age_ns = max_age_ns
        self._last: _Last | None = None
        self.counts: dict[str, int] = {a.value: 0 for a in Admission}

    def admit(self, session: str | None, seq: int, rx_ns: int) -> Admission:
        """Classify a message; counts it, moves nothing."""
        last = self._last
        if last is None:
            a = Admission.FIRST
        elif session != last.session:
            a = Admission.NEW_SESSION
        elif rx_ns - last.rx_ns > self.max_age_ns:
            a = Admission.STALE_RESET
        elif seq > last.seq:
            a = Admission.IN_ORDER
        else:
            a = Admission.OUT_OF_ORDER
        self.counts[a.value] += 1
        return a

    def commit(self, session: str | None, seq: int, rx_ns: int) -> None:
        """Remember an accepted message."""
        last = self._last
        if last is None:
            self._last = _Last(session, seq, rx_ns)
        else:
            last.session, last.seq, last.rx_ns = session, seq, rx_ns

    def snapshot(self) -> dict[str, object]:
        last = self._last
        return {
            "session": None if last is None else last.session,
            "seq": None if last is None else last.seq,
            **self.counts,
        }
