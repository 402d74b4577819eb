"""The live gateway on python-can's virtual bus: forwarding on receipt, freshness by frame
time (host and device clocks), the start-up backlog, stale controllers."""

from __future__ import annotations

import time

import pytest

can = pytest.importorskip("can")
pytest.importorskip("cantools")

from test_can import DBC, MAP, speed_frame, wheel_frame  # noqa: E402

from rta_sdk import Arbiter  # noqa: E402
from rta_sdk._config import config_from_mapping  # noqa: E402
from rta_sdk.integrations.can.dbc import load_dbc  # noqa: E402
from rta_sdk.integrations.can.gateway import CanGateway  # noqa: E402
from rta_sdk.integrations.can.mapping import arbiter_config, load_map  # noqa: E402


@pytest.fixture(scope="module")
def db():
    return load_dbc(DBC)[0]


@pytest.fixture(scope="module")
def smap():
    return load_map(MAP)


def simplex(smap):
    return Arbiter(
        arbiter_config(
            smap, config_from_mapping({"strategy": "simplex", "surrogate": {"kind": "table"}})
        )
    )


class Rig:
    """vehicle -> gw_in | gateway | gw_out -> actuator, on two virtual channels."""

    def __init__(self, preserve: bool = False) -> None:
        chan = f"rta-gw-{time.monotonic_ns()}"
        self.veh = can.Bus(interface="virtual", channel=chan + "in", preserve_timestamps=preserve)
        self.gw_in = can.Bus(interface="virtual", channel=chan + "in")
        self.gw_out = can.Bus(interface="virtual", channel=chan + "out")
        self.act = can.Bus(interface="virtual", channel=chan + "out")

    def sensors(self, v: float = 10.0, ts: float = 0.0) -> None:
        self.veh.send(speed_frame(ts, v))
        self.veh.send(wheel_frame(ts, 0xB0, v))
        self.veh.send(wheel_frame(ts, 0xB2, v))

    def command(self, fid: int, ts: float = 0.0, payload: int = 1) -> None:
        self.veh.send(
            can.Message(
                timestamp=ts, arbitration_id=fid, data=bytes([payload]), is_extended_id=False
            )
        )

    def received(self, timeout: float = 0.05) -> list[int]:
        got = []
        while (m := self.act.recv(timeout=timeout)) is not None:
            got.append(m.arbitration_id)
        return got

    def close(self) -> None:
        for b in (self.veh, self.gw_in, self.gw_out, self.act):
            b.shutdown()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


@pytest.fixture
def rig_ts():
    r = Rig(preserve=True)
    yield r
    r.close()


def warm_up(rig, gw, rounds: int = 5) -> None:
    for _ in range(rounds):
        rig.sensors()
        rig.command(0x2E4)
        rig.command(0x2E5)
        time.sleep(0.02)
        gw.poll()


def test_forwards_only_the_controller_in_charge(rig, smap, db) -> None:
    with CanGateway(smap, db, simplex(smap), rig.gw_in, rig.gw_out) as gw:
        warm_up(rig, gw)
        assert gw.decision.controller == "performant"
        rig.received()
        for _ in range(5):
            rig.command(0x2E4)
            rig.command(0x2E5)
            gw.poll()
        got = rig.received()
        assert got == [0x2E4] * 5
        assert gw.counts["suppressed:safety"] >= 5 and gw.counts["forwarded:performant"] >= 5
        # the speed signal goes silent: stale -> safety in charge, its frames forwarded
        for _ in range(8):
            rig.command(0x2E4)
            rig.command(0x2E5)
            time.sleep(0.03)
            d = gw.poll()
        assert d.controller == "safety" and gw.arbiter.fault_counts["stale-input"] >= 1
        rig.received()
        rig.command(0x2E4)
        rig.command(0x2E5)
        gw.poll()
        assert rig.received() == [0x2E5]


def test_forwarding_is_event_driven_not_per_step(rig, smap, db) -> None:
    """With steps 2 s apart, a command frame still goes out as soon as it comes in."""
    with CanGateway(smap, db, simplex(smap), rig.gw_in, rig.gw_out) as gw:
        warm_up(rig, gw)
        assert gw.decision.controller == "performant"
        rig.received()
        gw.run(rate_hz=0.5)
        time.sleep(0.05)  # the first step of the thread happens at once
        steps = gw.arbiter.steps
        t_start = time.monotonic()
        lat = []
        for i in range(20):
            rig.sensors()
            t0 = time.perf_counter()
            rig.command(0x2E4, payload=i)
            m = rig.act.recv(timeout=1.0)
            lat.append(time.perf_counter() - t0)
            assert m is not None and m.data[0] == i
        # far fewer steps than frames: no step was needed to forward them, and each went
        # out well within the 2 s between steps
        assert gw.arbiter.steps - steps <= 1 + (time.monotonic() - t_start) / 2.0
        assert max(lat) < 1.0, lat


def test_backlog_at_start_is_drained_as_stale(rig, smap, db) -> None:
    gw = CanGateway(smap, db, simplex(smap), rig.gw_in, rig.gw_out)
    try:
        # the docs' start-up order: buses open, controllers already sending, then run()
        for _ in range(50):
            rig.sensors()
            rig.command(0x2E4)
            rig.command(0x2E5)
        time.sleep(0.05)
        gw.run()
        time.sleep(0.15)
        assert gw.counts["stale-at-start"] == 250
        assert rig.received(timeout=0.1) == []  # nothing of the backlog went out
        assert gw.decision is not None and gw.decision.controller == "safety"
    finally:
        gw.close()


def test_old_frames_are_stale_by_their_timestamp(rig_ts, smap, db) -> None:
    rig = rig_ts
    with CanGateway(smap, db, simplex(smap), rig.gw_in, rig.gw_out) as gw:
        for _ in range(5):
            now = time.time()
            rig.sensors(ts=now)
            rig.command(0x2E4, ts=now)
            time.sleep(0.02)
            gw.poll()
        assert gw.decision.controller == "performant"
        rig.received()
        # frames 2.2-3.8 s old arrive now (a backlog in an interface buffer): none is fresh
        for k in range(50):
            old = time.time() - 2.2 - 1.6 * k / 49
            rig.command(0x2E4, ts=old)
        gw.poll()
        assert gw.counts["stale-command"] == 50 and rig.received() == []
        # sensor frames 1 s old do not make the speed fresh either
        for _ in range(4):
            rig.sensors(ts=time.time() - 1.0)
            rig.command(0x2E4, ts=time.time())
            time.sleep(0.03)
            d = gw.poll()
        assert d.controller == "safety" and d.reason.value == "stale-input"


def test_device_clock_offset_is_estimated(rig_ts, smap, db) -> None:
    rig = rig_ts
    offset = -1234.5  # the interface's clock started at another time
    with CanGateway(smap, db, simplex(smap), rig.gw_in, rig.gw_out, timestamps="device") as gw:
        for _ in range(6):
            now = time.time() + offset
            rig.sensors(ts=now)
            rig.command(0x2E4, ts=now)
            time.sleep(0.02)
            gw.poll()
        assert gw.decision.controller == "performant"
        rig.received()
        rig.command(0x2E4, ts=time.time() + offset)
        rig.command(0x2E4, ts=time.time() + offset - 0.5)  # 0.5 s older than its peers
        gw.poll()
        assert rig.received() == [0x2E4] and gw.counts["stale-command"] == 1
    # the same offset on a host-clock gateway: counted as a clock that runs ahead
    with CanGateway(smap, db, simplex(smap), rig.gw_in, rig.gw_out) as gw:
        rig.command(0x2E4, ts=time.time() + 10.0)
        gw.poll()
        assert gw.counts["clock-ahead"] == 1


def test_silent_controller_goes_stale(rig, smap, db) -> None:
    with CanGateway(smap, db, simplex(smap), rig.gw_in, rig.gw_out, max_command_age_ms=100.0) as gw:
        warm_up(rig, gw)
        assert gw.decision.controller == "performant"
        t0 = time.monotonic()
        d = gw.decision
        while time.monotonic() - t0 < 0.5:
            rig.sensors()
            rig.command(0x2E5)
            time.sleep(0.02)
            d = gw.poll()
            if d.controller == "safety":
                break
        took = time.monotonic() - t0
        assert d.controller == "safety" and d.reason.value == "critical-alarm"
        assert "active_commands" in d.detail
        assert took < 0.1 + 0.1, took  # within its maximum age (+ a poll and slack)


def test_run_and_close_leave_no_thread(rig, smap, db) -> None:
    gw = CanGateway(smap, db, simplex(smap), rig.gw_in, rig.gw_out)
    gw.run()
    assert gw.running
    with pytest.raises(Exception, match="already running"):
        gw.run()
    with pytest.raises(Exception, match="poll\\(\\) is for manual use"):
        gw.poll()
    gw.close()
    assert not gw.running and gw.error is None


def test_the_virtual_bus_quick_start_runs_as_documented() -> None:
    """examples/can_gateway_virtual.py (docs/can.md): stale at start -> the safety
    controller's frames; handed back; the silent second -> safety again; handed back."""
    import runpy
    from pathlib import Path

    ns = runpy.run_path(str(Path(__file__).resolve().parents[1] / "examples"
                            / "can_gateway_virtual.py"))
    per_second = ns["main"]()

    def share(a: int, b: int, who: str) -> float:
        got = sum(per_second[s][who] for s in range(a, b))
        total = sum(sum(per_second[s].values()) for s in range(a, b))
        return got / max(total, 1)

    assert share(0, 1, "safety") > 0.9  # nothing decoded yet: stale, fail closed
    assert share(2, 4, "performant") > 0.9  # handed back after the warm-up
    assert share(4, 6, "safety") > 0.5  # the SPEED message's silent second
    assert share(7, 8, "performant") > 0.9  # and back
    assert sum(sum(c.values()) for c in per_second) > 300  # every step forwarded one of them
