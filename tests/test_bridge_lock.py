"""The bridge's lock / e-stop input (issue 32): forces the safety controller at once, holds
it until released, over every other input; a heartbeat variant that locks when the lock
input goes quiet; the fallback payload while locked on request; hostile lock messages. The
bridge's logic in-process on a manual clock, and once over real Zenoh sessions."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("orjson")

from test_bridge_core import GREEDY, Rig, in_charge

from rta_sdk import ConfigError
from rta_sdk._config import config_from_toml
from rta_sdk.integrations.zenoh.config import load_bridge_config
from rta_sdk.integrations.zenoh.core import BridgeCore

KEY = "rta/operator/lock"


class LockRig(Rig):
    def __init__(self, tmp: Path, lock_toml: str) -> None:
        super().__init__(GREEDY)
        p = tmp / "bridge.toml"
        p.write_text(f"[lock]\nkey = {json.dumps(KEY)}\n{lock_toml}")
        self.core = BridgeCore(load_bridge_config(p), config_from_toml(GREEDY),
                               lambda b: self.out.append(json.loads(b)), clock=self.clock)
        self.lock_seq = 0

    def lock(self, locked: bool, **over: object) -> None:
        self.lock_seq += 1
        m = {"v": 1, "seq": self.lock_seq, "locked": locked, "source": "e-stop 1", **over}
        self.core.offer_lock(json.dumps(m).encode())


def test_a_lock_forces_safety_at_once_holds_it_and_releases(tmp_path: Path) -> None:
    r = LockRig(tmp_path, "")
    r.run_until(in_charge("performant"))
    n = len(r.out)
    r.lock(True)
    # the lock message itself is a step: the output that follows it is already safety's
    assert len(r.out) == n + 1 and r.out[-1]["controller"] == "safety"
    assert r.out[-1]["trigger"] == "lock" and r.out[-1]["command"] == {"who": "safety"}
    st = r.status()
    assert st["lock"]["locked"] and st["lock"]["why"] == "locked by e-stop 1"
    assert (st["reason"], st["detail"]) == ("check-failed", "lock: locked by e-stop 1")
    # held over every other input for as long as it is locked (the greedy strategy would
    # hand back within a few rounds otherwise)
    for _ in range(200):
        assert r.round()["controller"] == "safety"
    r.lock(False)
    assert r.status()["lock"]["locked"] is False
    r.run_until(in_charge("performant"))


def test_publish_fallback_while_locked(tmp_path: Path) -> None:
    r = LockRig(tmp_path, 'publish = "fallback"\n')
    r.run_until(in_charge("performant"))
    r.lock(True)
    out = r.out[-1]
    assert out["fallback"] is True and out["command"] == {"type": "stop", "decel_mps2": 3.0}
    for _ in range(20):
        assert r.round()["fallback"] is True
    r.lock(False)
    assert r.round()["fallback"] is False  # the safety controller's own command again


def test_a_heartbeat_lock_locks_when_the_lock_input_goes_quiet(tmp_path: Path) -> None:
    r = LockRig(tmp_path, "max_age_ms = 100.0\n")
    # nothing on the lock key yet: locked (fail-safe, like twist_mux's lock timeout)
    for _ in range(50):
        assert r.round()["controller"] == "safety"
    assert "nothing received" in r.status()["lock"]["why"]

    def beat_round() -> dict:
        r.lock(False)
        return r.round()

    for _ in range(500):
        if beat_round()["controller"] == "performant":
            break
    else:
        raise AssertionError("never handed back with the heartbeat present")
    # the heartbeat stops: locked within max_age_ms (+ one 20 ms round)
    t = 0
    while r.round()["controller"] != "safety":
        t += 20
        assert t <= 120
    assert "heartbeat" in r.status()["lock"]["why"]


@pytest.mark.parametrize("payload", [
    b"not json", b'{"v":1,"seq":1}', b'{"v":1,"seq":1,"locked":"yes"}',
    b'{"v":1,"seq":1,"locked":true,"extra":1}', b'{"v":2,"seq":1,"locked":true}',
    b'{"v":1,"seq":-1,"locked":false}', b'{"v":1,"seq":1,"locked":false,"source":' +
    json.dumps("x" * 65).encode() + b"}", b"[" * 100_000,
])
def test_hostile_lock_messages_are_rejected_and_change_nothing(tmp_path: Path,
                                                               payload: bytes) -> None:
    r = LockRig(tmp_path, "")
    r.lock(True)
    r.round()
    r.core.offer_lock(payload)
    st = r.status()
    assert sum(v for k, v in st["rejected"].items() if k.startswith("lock:")) == 1
    assert st["lock"]["locked"] is True and r.round()["controller"] == "safety"


def test_an_old_lock_message_does_not_release(tmp_path: Path) -> None:
    r = LockRig(tmp_path, "")
    r.lock(True)
    r.lock_seq -= 2  # a replayed, older "unlocked"
    r.lock(False)
    assert r.status()["lock"]["locked"] is True
    assert any(k == "lock:out-of-order" for k in r.status()["rejected"])


def test_the_lock_config_is_checked(tmp_path: Path) -> None:
    p = tmp_path / "b.toml"
    for body, msg in [("[lock]\nmax_age_ms = -1.0\n", "lock.max_age_ms"),
                      ('[lock]\npublish = "zero"\n', "lock.publish"),
                      ('[lock]\nkey = "rta/actuator/command"\n', "lock.key")]:
        p.write_text(body)
        with pytest.raises(ConfigError, match=msg):
            load_bridge_config(p)
    assert load_bridge_config(None).lock.key == ""  # off by default


def test_the_lock_over_real_zenoh(tmp_path: Path) -> None:
    pytest.importorskip("zenoh")
    import time

    from zenoh_helpers import (
        blocking_put,
        client,
        cmd_msg,
        free_port,
        obs_msg,
        start_bridge,
        status,
        wait_for,
        write_config,
    )

    port = free_port()
    cfg = write_config(tmp_path, port, extra=f'[lock]\nkey = "{KEY}"\n')
    proc = start_bridge(cfg)
    try:
        s = client(port)
        put = blocking_put(s)
        got: list[dict] = []
        s.declare_subscriber("rta/actuator/command",
                             lambda smp: got.append(json.loads(smp.payload.to_bytes())))
        seq = 0

        def send() -> None:
            nonlocal seq
            seq += 1
            put("rta/controller/performant/command", cmd_msg("performant", seq))
            put("rta/controller/safety/command", cmd_msg("safety", seq))
            put("rta/vehicle/observation", obs_msg(seq, seq * 0.02))

        def until(cond, n: int = 1500) -> bool:
            for _ in range(n):
                send()
                if got and cond(got[-1]):
                    return True
                time.sleep(0.01)
            return False

        assert until(lambda m: m["controller"] == "performant")
        put(KEY, json.dumps({"v": 1, "seq": 1, "locked": True, "source": "console"}).encode())
        assert wait_for(lambda: got and got[-1]["controller"] == "safety", timeout=5.0)
        assert wait_for(lambda: status(s).get("lock", {}).get("locked") is True)
        for _ in range(50):
            send()
        assert got[-1]["controller"] == "safety"
        s.close()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
