from __future__ import annotations

from rta_sdk import Observation
from rta_sdk.types import Assessment, Verdict

NOMINAL = dict(
    road_type=0.0,
    road_curvature=0.0,
    traffic_signs=0.0,
    traffic_density=2.0,
    cloudiness=10.0,
    precipitation=10.0,
    precipitation_deposits=10.0,
    sun_altitude=45.0,
    camera_center_failed=0.0,
    camera_left_failed=0.0,
    camera_right_failed=0.0,
)


def obs(
    t: float, speed: float = 5.0, monitors: dict | None = None, **changes: float
) -> Observation:
    f = dict(NOMINAL)
    f.update(changes)
    return Observation(t_s=t, speed_mps=speed, features=f, monitors=monitors or {})


def critical(component: str | None = None) -> Assessment:
    return Assessment(Verdict.CRITICAL, -1.0, "test alarm", component=component)
