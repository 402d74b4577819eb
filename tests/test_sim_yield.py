"""The yield laws of the testbed's junction drivers (pure functions, no simulation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rta_sdk.lab.sim.scenarios import arrival_times, idm_stop_accel

DT = 0.1  # the testbed's simulation step [s]


def _stop(v: float, gap: float) -> float:
    return idm_stop_accel(v, 12.0, gap, 1.5, 3.0, 1.5, 6.0)


@pytest.mark.parametrize("v", [0.05, 0.3, 0.49])
def test_a_car_creeping_at_its_line_stops_without_reversing(v: float) -> None:
    """It used to get 0 m/s^2 below 0.5 m/s and rolled on at 0.3 m/s past the line into a
    ring lane, where a ring car hit it (DS with IDM in charge, roundabout 40004)."""
    a = _stop(v, 0.3)
    assert a < 0.0
    assert v + a * DT >= 0.0  # one step never reverses the car
    speed = v
    for _ in range(30):  # 3 s at the line
        speed = max(speed + _stop(speed, 0.3) * DT, 0.0)
    assert speed < 0.01


def test_a_car_standing_at_its_line_stays_put() -> None:
    assert _stop(0.0, 0.3) == 0.0
    assert _stop(3.0, 0.3) == -6.0  # faster: the full brake


def test_arrival_from_standstill_is_the_constant_acceleration_time() -> None:
    """From rest, covering d at a takes sqrt(2 d / a); the old 2 m/s floor made a car at
    the line expect to be 10 m on after 2.55 s instead of 3.65 s (a = 1.5)."""
    d = np.array([0.0, 1.0, 10.0, 40.0])
    t = arrival_times(d, 0.0, 1.5, 8.0)
    t_acc = 8.0 / 1.5
    d_acc = 0.5 * 1.5 * t_acc**2  # 21.3 m to reach 8 m/s
    want = [0.0, math.sqrt(2 / 1.5), math.sqrt(20 / 1.5), t_acc + (40.0 - d_acc) / 8.0]
    assert t == pytest.approx(want)
    # from 2 m/s: (-v + sqrt(v^2 + 2 a d)) / a
    assert arrival_times(np.array([10.0]), 2.0, 1.5, 8.0)[0] == pytest.approx(
        (-2.0 + math.sqrt(4.0 + 30.0)) / 1.5)


def test_can_stop_within_is_the_braking_distance() -> None:
    from rta_sdk.lab.sim.scenarios import STOP_BRAKE_MPS2, can_stop_within

    v = 6.0  # v^2 / (2 b) = 36 / 12 = 3 m at 6 m/s^2
    assert STOP_BRAKE_MPS2 == 6.0
    assert can_stop_within(v, 3.0) and not can_stop_within(v, 2.99)
    assert not can_stop_within(0.0, 0.0)  # no room at all is never room enough
    assert can_stop_within(-1.0, 0.1)
