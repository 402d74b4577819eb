"""Test helpers that ship with the SDK (no third-party imports).

:class:`FakeClock` is :class:`rta_sdk.clock.ManualClock` (time moves only when told to, or by
``autojump_ns`` on every read), so that budgets and deadlines are deterministic in tests.
Production code (replay, simulation) uses ``ManualClock`` directly; nothing outside tests
imports this module.
"""

from __future__ import annotations

from .clock import ManualClock

FakeClock = ManualClock
"""The SDK's manual clock under its test name (kept for existing tests and users)."""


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
