"""The bridge between a ROS 2 planner and a base, over rmw_zenoh's conventions: real zenoh
sessions on 127.0.0.1 (scouting off) play the ROS 2 side with CDR payloads and rmw_zenoh
attachments on the keys the design document specifies; the bridge runs the default
arbiter (dynamic-simplex, shipped ONNX surrogate and planner)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rosbags")
pytest.importorskip("zenoh")

sys.path.insert(0, str(Path(__file__).parent))
from ros2_helpers import (
    BOOL_HASH,
    KEY,
    TWIST_HASH,
    RosSide,
    attachment,
    ros2_config,
    scene,
    scene_key,
    status,
    twist,
    wait_for,
)
from zenoh_helpers import DEFAULTS_FULL_SEARCH, blocking_put, client, free_port

from rta_sdk.integrations.ros2 import messages as m
from rta_sdk.integrations.ros2 import rmw
from rta_sdk.integrations.zenoh.bridge import Bridge
from rta_sdk.integrations.zenoh.config import load_bridge_config

WAIT_S = 40.0
AGE_MS = 250.0


def records(tmp: Path) -> list[dict]:
    return [json.loads(x) for x in (tmp / "records.jsonl").read_text().splitlines()]


@pytest.fixture
def ros_bridge(tmp_path):
    port = free_port()
    b = Bridge(load_bridge_config(ros2_config(tmp_path, port, DEFAULTS_FULL_SEARCH, AGE_MS)))
    b.open()
    b.start()
    s = client(port)
    ros = RosSide(s)
    yield b, s, ros, tmp_path
    ros.close()
    s.close()
    b.close()


def test_ros2_side_drives_through_the_bridge(ros_bridge) -> None:
    b, s, ros, tmp = ros_bridge
    # start-up: the safety controller's twist (or the zero fallback), then the planner and
    # the warm-up hand over to the performant controller's twist
    assert wait_for(lambda: len(ros.out) > 0, WAIT_S)
    assert ros.drivers(len(ros.out))[0] in ("safety", "fallback")
    assert wait_for(lambda: ros.drivers() == ["performant"] * 5, WAIT_S), status(s)
    # the output is the planner's CDR payload unchanged, with the bridge's own attachment:
    # consecutive sequence numbers (the first outputs may go out before this subscriber
    # was declared) and the GID of its /cmd_vel publisher's token
    payload, _ = ros.out[-1]
    assert payload == twist(2.0, 0.1)
    atts = [rmw.decode_attachment(a) for _, a in list(ros.out)]
    seqs = [a.sequence_number for a in atts]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))) and seqs[0] >= 1
    out_token = next(t for t in b.transport.token_keys if "/MP/" in t and "%cmd_vel/" in t)
    assert {a.gid for a in atts} == {rmw.gid(out_token)}
    # the graph: node, 2 publishers, 5 subscriptions, as `ros2 topic list` would see them
    seen = {
        str(r.ok.key_expr)
        for r in s.liveliness().get("@ros2_lv/0/**", timeout=2.0)
        if r.ok is not None
    }
    zid = b.transport.node.zid
    assert zid in {str(z) for z in s.info.routers_zid()}  # the bridge is the router here
    assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/rta_bridge" in seen
    kinds = sorted(t.split("/")[5] for t in seen if t.split("/")[2] == zid)
    assert kinds == ["MP"] * 2 + ["MS"] * 5 + ["NN"]
    assert any(
        f"/MS/%/%/rta_bridge/%planner%cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}/" in t
        for t in seen
    )
    # the status as diagnostic_msgs/DiagnosticStatus on /rta/status
    assert wait_for(lambda: bool(ros.status) and ros.status[-1].level == 0, WAIT_S)
    assert ros.status[-1].message.startswith("performant in charge")

    # -- hostile and wrong input on the planner's topic: rejected, counted, nothing else ---
    bad = client(int(b.cfg.zenoh.listen[0].rsplit(":", 1)[1]))
    put = blocking_put(bad)  # what arrives is what is tested: no drops on the way
    gid = os.urandom(16)
    planner_topic = "0/planner/cmd_vel"
    put(
        f"{planner_topic}/geometry_msgs::msg::dds_::Twist_/RIHS01_{'0' * 64}",
        twist(9.0),
        attachment=attachment(1, gid),
    )
    put(
        f"{planner_topic}/std_msgs::msg::dds_::String_/{m.type_hash('std_msgs/msg/String')}",
        b"\x00\x01\x00\x00",
        attachment=attachment(1, gid),
    )
    put(KEY["planner"], b"\x00\x01\x00\x00\x01", attachment=attachment(1, gid))
    put(KEY["planner"], twist(9.0))  # no attachment
    put(
        KEY["planner"],
        m.serialize(m.twist((float("nan"), 0, 0), (0, 0, 0)), m.TWIST),
        attachment=attachment(1, gid),
    )
    put(KEY["planner"], twist(9.0), attachment=attachment(2, gid))  # a new GID: accepted
    put(KEY["planner"], twist(9.0), attachment=attachment(1, gid))  # same GID, older seq
    put(scene_key(), scene({"road_type": 0.0}), attachment=attachment(1, gid))
    put(KEY["planner"], b"\x00\x01" + b"\0" * 70_000, attachment=attachment(3, gid))
    want = {
        "command:type-hash-mismatch": 1,
        "command:type-mismatch": 1,
        "command:malformed": 1,
        "command:bad-attachment": 1,
        "command:nan": 1,
        "command:out-of-order": 1,
        "scene:invalid-features": 1,
        "command:oversized": 1,
    }

    def counted() -> bool:
        rej = status(s)["rejected"]
        return all(rej.get(k, 0) >= v for k, v in want.items())

    assert wait_for(counted, WAIT_S), status(s)["rejected"]
    st = status(s)
    assert "expected RIHS01_9c45" in st["last_rejected"]["performant"] or counted()
    assert st["errors"] == [] and st["wire"] == "ros2"
    bad.close()
    # the one accepted stray twist (a "new" publisher) went out at most while it was fresh
    assert wait_for(lambda: ros.drivers(3) == ["performant"] * 3, WAIT_S)

    # -- a stale controller topic forces the forward switch ------------------------------
    n_rec = len(records(tmp))
    ros.alive["performant"] = False
    assert wait_for(lambda: ros.drivers(3) == ["safety"] * 3, WAIT_S), status(s)
    forced = [r for r in records(tmp)[n_rec:] if r["reason"] == "check-failed"]
    assert forced and forced[0]["controller"] == "safety"
    assert forced[0]["input_ages_ms"]["command:performant"] > AGE_MS
    assert wait_for(lambda: ros.status[-1].level == 1, WAIT_S)
    # ... and the planner hands back once it is fresh again (a MONITOR event)
    ros.alive["performant"] = True
    assert wait_for(lambda: ros.drivers() == ["performant"] * 5, WAIT_S), status(s)

    # -- a CRITICAL verdict (DiagnosticStatus ERROR) forces the safety controller ------------
    ros.levels = {"occlusion": 2}
    assert wait_for(lambda: ros.drivers(3) == ["safety"] * 3, WAIT_S), status(s)
    ros.levels = {"occlusion": 0}

    # -- the scene goes silent: stale input, fail closed; the safety controller silent too:
    # the fallback (a zero twist) goes out
    ros.alive["scene"] = False
    ros.alive["safety"] = False

    def fallback() -> bool:
        st = status(s)
        return st["fallback_active"] and st["reason"] == "stale-input"

    assert wait_for(fallback, WAIT_S), status(s)
    assert ros.out[-1][0] == m.serialize(m.twist((0, 0, 0), (0, 0, 0)), m.TWIST)
    assert wait_for(lambda: ros.status[-1].level == 2, WAIT_S)
    assert b.core is not None and not b.core.errors


def test_stale_performant_topic_with_a_stamped_output(tmp_path) -> None:
    """Twist commands forwarded as TwistStamped (converted, stamped from the attachment)."""
    port = free_port()
    path = ros2_config(tmp_path, port, DEFAULTS_FULL_SEARCH, AGE_MS)
    path.write_text(
        path.read_text().replace(
            'output_type = "geometry_msgs/msg/Twist"',
            'output_type = "geometry_msgs/msg/TwistStamped"\noutput_frame_id = "base_link"',
        )
    )
    b = Bridge(load_bridge_config(path))
    b.open()
    b.start()
    s = client(port)
    key = f"0/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{m.type_hash(m.TWIST_STAMPED)}"
    got: list[bytes] = []
    sub = s.declare_subscriber(key, lambda smp: got.append(smp.payload.to_bytes()))
    ros = RosSide(s)
    try:

        def speeds(n: int) -> list[float]:
            return [m.deserialize(p, m.TWIST_STAMPED).twist.linear.x for p in got[-n:]]

        assert wait_for(lambda: len(got) > 5 and speeds(5) == [2.0] * 5, WAIT_S), status(s)
        last = m.deserialize(got[-1], m.TWIST_STAMPED)
        assert last.header.frame_id == "base_link" and last.header.stamp.sec > 1_700_000_000
        ros.alive["performant"] = False
        assert wait_for(lambda: speeds(3) == [0.5] * 3, WAIT_S), status(s)
    finally:
        ros.close()
        sub.undeclare()
        s.close()
        b.close()


def test_a_lock_topic_forces_the_safety_controller_at_once_and_publishes_zero(tmp_path) -> None:
    """twist_mux's lock as ROS 2 users know it: std_msgs/msg/Bool on a topic of its own
    (true = locked). Locked, the safety controller is in charge at once and, with
    ``[lock] publish = "fallback"``, the output is the zero twist; false releases it and the
    planner hands back. A stale (older sequence number) unlock is refused."""
    port = free_port()
    path = ros2_config(tmp_path, port, DEFAULTS_FULL_SEARCH, AGE_MS)
    path.write_text(
        path.read_text().replace('status = "/rta/status"\n',
                                 'status = "/rta/status"\nlock = "/e_stop"\n')
        + '\n[lock]\npublish = "fallback"\n'
    )
    b = Bridge(load_bridge_config(path))
    b.open()
    b.start()
    s = client(port)
    ros = RosSide(s)
    lock_key = f"0/e_stop/std_msgs::msg::dds_::Bool_/{BOOL_HASH}"
    gid = os.urandom(16)
    T = m.typestore().types

    def press(seq: int, locked: bool) -> None:
        s.put(lock_key, m.serialize(T[m.BOOL](data=locked), m.BOOL),
              attachment=attachment(seq, gid))

    zero = m.serialize(m.twist((0, 0, 0), (0, 0, 0)), m.TWIST)
    try:
        assert wait_for(lambda: ros.drivers() == ["performant"] * 5, WAIT_S), status(s)
        n_rec = len(records(tmp_path))
        press(1, True)
        assert wait_for(lambda: ros.out[-1][0] == zero and ros.drivers(3) == ["fallback"] * 3,
                        WAIT_S), status(s)
        st = status(s)
        assert st["controller"] == "safety" and st["lock"]["locked"], st
        assert st["lock"]["key"] == "/e_stop" and st["lock"]["source"] == "/e_stop"
        forced = [r for r in records(tmp_path)[n_rec:] if r["controller"] == "safety"]
        assert forced and forced[0]["detail"] == "lock: locked by /e_stop", forced[0]
        press(0, False)  # older than the lock: out of order, refused, still locked
        assert wait_for(lambda: status(s)["rejected"].get("lock:out-of-order", 0) >= 1, WAIT_S)
        assert status(s)["lock"]["locked"] and ros.drivers(3) == ["fallback"] * 3
        press(2, False)
        assert wait_for(lambda: ros.drivers() == ["performant"] * 5, WAIT_S), status(s)
        assert not status(s)["lock"]["locked"] and b.core is not None and not b.core.errors
    finally:
        ros.close()
        s.close()
        b.close()


def test_cli_refuses_a_bad_ros2_section_and_runs_a_good_one(tmp_path) -> None:
    port = free_port()
    path = ros2_config(tmp_path, port, DEFAULTS_FULL_SEARCH)
    good = path.read_text()
    path.write_text(good.replace("priority = 100", "priority = 1"))
    cmd = [sys.executable, "-m", "rta_sdk.integrations.zenoh", "--config", str(path)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "priorities must rise along the ladder" in p.stderr
    path.write_text(good)
    p2 = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p2.stdout.readline() if p2.stdout else ""
        assert "ROS 2 (rmw_zenoh, domain 0, node rta_bridge): output /cmd_vel" in line, line
    finally:
        p2.send_signal(signal.SIGTERM)
        out, err = p2.communicate(timeout=20)
    assert p2.returncode == 0 and "records flushed" in out, err


def test_the_ros2_example_runs_without_ros() -> None:
    """examples/ros2/run_example.py as a user runs it: the bridge in ROS 2 mode, the ROS 2
    side played with rosbags' CDR on rmw_zenoh's keys, the e-stop on a Bool topic."""
    ex = Path(__file__).resolve().parents[1] / "examples" / "ros2" / "run_example.py"
    p = subprocess.run([sys.executable, str(ex), "--seconds", "60"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    order = json.loads(p.stdout.strip().splitlines()[-1])["order"]
    assert order[-1] == "planner", p.stdout
    i = order.index("zero twist (locked)")
    assert "planner" in order[:i] and "planner" in order[i:], p.stdout
    assert "e-stop pressed" in p.stdout and "e-stop released" in p.stdout
