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


def nominal_av_features(**changes: float) -> dict[str, float]:
    """A complete, valid assignment of the AV schema: clear weather, no failures."""
    f = {
        "road_type": 0.0,
        "road_curvature": 0.0,
        "traffic_signs": 0.0,
        "traffic_density": 2.0,
        "cloudiness": 10.0,
        "precipitation": 10.0,
        "precipitation_deposits": 10.0,
        "sun_altitude": 45.0,
        "camera_center_failed": 0.0,
        "camera_left_failed": 0.0,
        "camera_right_failed": 0.0,
    }
    f.update(changes)
    return f
