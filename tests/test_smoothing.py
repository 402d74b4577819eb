"""Rate and rate-change limits on the forwarded command at a switch (``[smoothing]``, issue
32): the tracker against hand-computed steps and its bounds on random commands; the config's
errors; the bridge's logic in-process on a manual clock (JSON commands): a reverse switch is
smoothed with the raw command beside it, a forward switch, the fallback and a command
without the field go out raw; the ROS 2 codec's number access on Twist."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

pytest.importorskip("orjson")

from hypothesis import given, settings
from hypothesis import strategies as st
from test_bridge_core import GREEDY, Rig, in_charge

from rta_sdk import ConfigError
from rta_sdk._config import config_from_toml
from rta_sdk.integrations.zenoh.config import load_bridge_config
from rta_sdk.integrations.zenoh.core import BridgeCore
from rta_sdk.integrations.zenoh.smoothing import Limiter


def test_the_rate_bound_alone_ramps_linearly() -> None:
    lim = Limiter(2.0)
    lim.start(0.0, 0.0)
    got = [lim.step(1.0, round(0.1 * k, 10)) for k in range(1, 8)]
    assert got == pytest.approx([0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 1.0])
    assert lim.step(1.0, 0.7) == 1.0  # no time passed: the same output


def test_the_rate_change_bound_by_hand() -> None:
    # R = 2, A = 4, from 0 at rest towards 1, dt = 0.1:
    # step 1: u = min(10, 2) = 2, sqrt(2*4*1) = 2.83 -> 2, rate change: 0 + 0.4 -> 0.4
    #         y = 0.04
    # step 2: e = 0.96, u = 2, sqrt(7.68) = 2.77 -> 2, 0.4 + 0.4 -> 0.8: y = 0.12
    lim = Limiter(2.0, 4.0)
    lim.start(0.0, 0.0)
    assert lim.step(1.0, 0.1) == pytest.approx(0.04)
    assert lim.rate == pytest.approx(0.4)
    assert lim.step(1.0, 0.2) == pytest.approx(0.12)
    assert lim.rate == pytest.approx(0.8)


@settings(max_examples=300, deadline=None)
@given(rate=st.floats(0.1, 10.0), change=st.floats(0.0, 20.0),
       y0=st.floats(-5.0, 5.0),
       steps=st.lists(st.tuples(st.floats(0.001, 0.2), st.floats(-10.0, 10.0)),
                      min_size=1, max_size=60))
def test_the_bounds_hold_on_random_commands(rate: float, change: float, y0: float,
                                            steps: list[tuple[float, float]]) -> None:
    lim = Limiter(rate, change)
    lim.start(y0, 0.0)
    t, y, v = 0.0, y0, 0.0
    for dt, x in steps:
        t += dt
        y1 = lim.step(x, t)
        v1 = (y1 - y) / dt
        assert abs(v1) <= rate * (1 + 1e-9) + 1e-12
        if change > 0:
            assert abs(v1 - v) <= change * dt * (1 + 1e-9) + 1e-9
        assert math.isfinite(y1)
        y, v = y1, v1


def _bridge_toml(tmp: Path, smoothing: str) -> Path:
    p = tmp / "bridge.toml"
    p.write_text(smoothing)
    return p


@pytest.mark.parametrize(("toml", "want"), [
    ('[[smoothing.fields]]\npath = "accel mps2"\nmax_rate = 1.0\n',
     "smoothing.fields[0].path: 'accel mps2' is not a dotted field path"),
    ('[[smoothing.fields]]\npath = "a"\nmax_rate = 0.0\n',
     "smoothing.fields[0].max_rate: must be in (0, 1e6]"),
    ('[[smoothing.fields]]\npath = "a"\nmax_rate = nan\n',
     "smoothing.fields[0].max_rate: expected a finite number, got nan"),
    ('[[smoothing.fields]]\npath = "a"\nmax_rate = 1.0\nmax_rate_change = -1.0\n',
     "smoothing.fields[0].max_rate_change: must be in [0, 1e6]"),
    ('[[smoothing.fields]]\npath = "a"\nmax_rate = 1.0\n[[smoothing.fields]]\npath = "a"\n'
     'max_rate = 2.0\n', "smoothing.fields[1].path: 'a' is named twice"),
    ('[smoothing]\nwindow_s = 0.0\n', "smoothing.window_s: must be in (0, 60]"),
    ('[smoothing]\nswitches = "some"\n', "smoothing.switches"),
])
def test_config_errors_name_the_key(tmp_path: Path, toml: str, want: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_bridge_config(_bridge_toml(tmp_path, toml))
    assert want in str(info.value)


ACCEL = {"performant": 1.0, "safety": -2.0}


class SmoothRig(Rig):
    """The greedy strategy hands back to the performant controller quickly; its command
    carries accel_mps2 = +1.0, the safety controller's -2.0."""

    def __init__(self, tmp: Path, smoothing: str) -> None:
        super().__init__(GREEDY)
        cfg = load_bridge_config(_bridge_toml(tmp, smoothing))
        self.core = BridgeCore(cfg, config_from_toml(GREEDY),
                               lambda b: self.out.append(json.loads(b)), clock=self.clock)
        self.fields: dict[str, dict] = {}

    def cmd(self, c: str, **over) -> None:
        command = self.fields.get(c, {"who": c, "accel_mps2": ACCEL[c]})
        super().cmd(c, command=command, **over)


SMOOTH = ('[smoothing]\nwindow_s = 2.0\n[[smoothing.fields]]\npath = "accel_mps2"\n'
          'max_rate = 2.0\n')


def _accels(out: list[dict]) -> list[float]:
    return [o["command"]["accel_mps2"] for o in out if not o["fallback"]]


def test_a_reverse_switch_is_smoothed_and_carries_the_raw_command(tmp_path: Path) -> None:
    r = SmoothRig(tmp_path, SMOOTH)
    r.run_until(in_charge("safety"))
    r.run_until(in_charge("performant"))
    n = next(i for i, o in enumerate(r.out) if o["controller"] == "performant")
    for _ in range(100):
        r.round()
    out = [o for o in r.out[n - 1:] if not o["fallback"]]
    a = _accels(out)
    assert a[0] == -2.0 and a[-1] == 1.0
    # at most 2 /s: 0.04 per 20 ms round (commands and observations at the same instants)
    t = [o["t_s"] for o in out]
    for k in range(1, len(a)):
        if t[k] > t[k - 1]:
            assert abs(a[k] - a[k - 1]) <= 2.0 * (t[k] - t[k - 1]) + 1e-9, (k, a[k - 1], a[k])
        else:
            assert a[k] == a[k - 1]
    smoothed = [o for o in out if "raw_command" in o]
    assert smoothed and all(o["raw_command"]["accel_mps2"] == 1.0 for o in smoothed)
    assert all(o["controller"] == "performant" for o in smoothed)
    assert smoothed[0]["command"]["who"] == "performant"  # the rest of the command is its own
    # caught up after 3 / 2 = 1.5 s, then the raw command again, without raw_command
    assert t[len(smoothed)] - t[1] == pytest.approx(1.5, abs=0.05)
    assert "raw_command" not in out[-1]
    st = r.status()["counts"]
    assert st["smoothing:started"] == 1 and st["smoothed"] == len(smoothed)


def test_a_forward_switch_goes_out_at_once_unless_all_switches_are_smoothed(
        tmp_path: Path) -> None:
    for switches, smoothed in (("reverse", False), ("all", True)):
        r = SmoothRig(tmp_path, SMOOTH.replace("window_s = 2.0",
                                               f'window_s = 2.0\nswitches = "{switches}"'))
        r.run_until(in_charge("performant"))
        for _ in range(100):
            r.round()
        r.run_until(in_charge("safety"), dead=("performant",))  # stale: forward switch
        first = next(o for o in r.out[::-1] if o["controller"] == "performant")
        k = r.out.index(first) + 1
        assert r.out[k]["controller"] == "safety"
        got = r.out[k]["command"]["accel_mps2"]
        assert (got > -2.0) is smoothed, (switches, got)


def test_the_fallback_and_a_command_without_the_field_go_out_raw(tmp_path: Path) -> None:
    r = SmoothRig(tmp_path, SMOOTH)
    r.fields["performant"] = {"who": "performant"}  # no accel_mps2
    r.run_until(in_charge("performant"))
    for _ in range(20):
        r.round()
    assert all("raw_command" not in o for o in r.out)
    assert r.status()["counts"]["smoothing:missing-field"] >= 1
    r2 = SmoothRig(tmp_path, SMOOTH)
    r2.run_until(in_charge("performant"))
    r2.round(dead=("performant", "safety"))
    for _ in range(20):
        r2.round(dead=("performant", "safety"))
    assert r2.out[-1]["fallback"] is True and "raw_command" not in r2.out[-1]


def test_ros2_number_access_on_the_output_type_and_a_bad_path() -> None:
    pytest.importorskip("rosbags")
    from test_ros2 import codec

    from rta_sdk.integrations.ros2 import messages as m

    c = codec()
    body = m.serialize(m.twist((2.0, 0.0, 0.0), (0.0, 0.0, 0.5)), m.TWIST)
    assert c.numbers(body, ["linear.x", "angular.z"]) == [2.0, 0.5]
    assert c.numbers(body, ["linear.w"]) is None
    out = c.with_numbers(body, ["linear.x"], [1.25])
    assert m.deserialize(out, m.TWIST).linear.x == 1.25
    assert m.deserialize(out, m.TWIST).angular.z == 0.5


def test_the_lock_is_never_smoothed_even_with_all_switches(tmp_path: Path) -> None:
    r = SmoothRig(tmp_path, '[lock]\nkey = "rta/operator/lock"\n'
                  + SMOOTH.replace("window_s = 2.0", 'window_s = 2.0\nswitches = "all"'))
    r.run_until(in_charge("performant"))
    for _ in range(100):
        r.round()
    assert r.out[-1]["command"]["accel_mps2"] == 1.0
    r.core.offer_lock(json.dumps({"v": 1, "seq": 1, "locked": True}).encode())
    out = r.out[-1]
    assert out["controller"] == "safety" and out["trigger"] == "lock"
    assert out["command"]["accel_mps2"] == -2.0 and "raw_command" not in out
    assert r.round()["command"]["accel_mps2"] == -2.0
