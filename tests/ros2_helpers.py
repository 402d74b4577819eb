"""The ROS 2 side of the bridge tests, played with plain zenoh sessions: rmw_zenoh's keys
(written out here from the published convention, not computed by the code under test),
CDR payloads from rosbags, attachments as zenoh-ext serializes them."""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh
import zenoh.ext as ze

from rta_sdk.integrations.ros2 import messages as m
from rta_sdk.testing import nominal_av_features

# RIHS01 hashes as ROS 2 tools print them (`ros2 topic info -v`, rosidl's generated code)
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
ODOMETRY_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
ACKERMANN_HASH = "RIHS01_48ca7612a08d3bb72744fd98b71b7cf2ea24c6ad50fa4e1aa0bbad963c90d8cf"
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
BOOL_HASH = "RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9"

KEY = {
    "odom": f"0/odom/nav_msgs::msg::dds_::Odometry_/{ODOMETRY_HASH}",
    "planner": f"0/planner/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}",
    "safety": f"0/safety/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}",
    "out": f"0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}",
}
NOMINAL = nominal_av_features()

ROS2_SECTION = """
[ros2]
enabled = true
odometry = "/odom"
scene = "/rta/scene"
scene_max_age_ms = {scene_age}
verdicts = "/rta/verdicts"
verdicts_max_age_ms = {scene_age}
output = "/cmd_vel"
output_type = "geometry_msgs/msg/Twist"
status = "/rta/status"

[[ros2.controllers]]
id = "performant"
topic = "/planner/cmd_vel"
priority = 10
timeout_ms = {age}

[[ros2.controllers]]
id = "safety"
topic = "/safety/cmd_vel"
priority = 100
timeout_ms = {age}
"""


def ros2_config(
    tmp: Path, port: int, arbiter: str, age_ms: float = 250.0, scene_age_ms: float = 1000.0
) -> Path:
    (tmp / "arbiter.toml").write_text(arbiter)
    cfg = tmp / "bridge.toml"
    cfg.write_text(
        f'[zenoh]\nmode = "router"\nlisten = ["tcp/127.0.0.1:{port}"]\n'
        "[limits]\nrate_hz = 50.0\nobservation_max_age_ms = 250.0\nstatus_hz = 20.0\n"
        f'[arbiter]\nconfig = "arbiter.toml"\nrecords_path = "{tmp / "records.jsonl"}"\n'
        + ROS2_SECTION.format(age=age_ms, scene_age=scene_age_ms)
    )
    return cfg


def attachment(seq: int, gid: bytes, stamp_ns: int | None = None) -> bytes:
    stamp = time.time_ns() if stamp_ns is None else stamp_ns
    return ze.z_serialize((ze.Int64(seq), ze.Int64(stamp), gid)).to_bytes()


def odometry(speed_mps: float) -> bytes:
    ts = m.typestore()
    T = ts.types
    cov = [0.0] * 36
    import numpy as np

    msg = T[m.ODOMETRY](
        header=m.header(time.time_ns(), "odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            covariance=np.array(cov),
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=m.twist((speed_mps, 0.0, 0.0), (0.0, 0.0, 0.0)), covariance=np.array(cov)
        ),
    )
    return m.serialize(msg, m.ODOMETRY)


def scene(features: dict[str, float] | None = None, segment: int = -1) -> bytes:
    import numpy as np

    f = NOMINAL if features is None else features
    msg = m.msg_class(m.SCENE)(
        header=m.header(time.time_ns()),
        names=list(f),
        values=np.array([float(v) for v in f.values()]),
        segment=segment,
        segment_remaining_m=-1.0,
    )
    return m.serialize(msg, m.SCENE)


def verdicts(levels: dict[str, int]) -> bytes:
    T = m.typestore().types
    st = [
        T[m.DIAGNOSTIC_STATUS](level=lv, name=n, message="", hardware_id="", values=[])
        for n, lv in levels.items()
    ]
    return m.serialize(
        T[m.DIAGNOSTIC_ARRAY](header=m.header(time.time_ns()), status=st), m.DIAGNOSTIC_ARRAY
    )


def twist(x: float, wz: float = 0.0) -> bytes:
    return m.serialize(m.twist((x, 0.0, 0.0), (0.0, 0.0, wz)), m.TWIST)


class RosSide:
    """A vehicle (odometry, scene, verdicts) and two controllers at ``rate_hz``, each
    topic a publisher of its own (its own GID and sequence numbers), and a subscriber on
    the bridge's output and status topics."""

    def __init__(self, session: zenoh.Session, rate_hz: float = 50.0) -> None:
        self.s = session
        self.alive = {"vehicle": True, "performant": True, "safety": True, "scene": True}
        self.levels = {"occlusion": 0}
        self.speed = 3.0
        self.out: list[tuple[bytes, bytes | None]] = []
        self.status: list[Any] = []
        self._seq: dict[str, int] = {}
        self._gid = {k: os.urandom(16) for k in ("odom", "scene", "verdicts", "planner", "safety")}
        self._subs = [
            session.declare_subscriber(KEY["out"], self._on_out),
            session.declare_subscriber("0/rta/status/*/*", self._on_status),
        ]
        self._stop = threading.Event()
        self._period = 1.0 / rate_hz
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _on_out(self, sample: Any) -> None:
        att = sample.attachment
        self.out.append((sample.payload.to_bytes(), None if att is None else att.to_bytes()))

    def _on_status(self, sample: Any) -> None:
        self.status.append(m.deserialize(sample.payload.to_bytes(), m.DIAGNOSTIC_STATUS))

    def put(self, name: str, key: str, payload: bytes) -> None:
        self._seq[name] = self._seq.get(name, 0) + 1
        self.s.put(key, payload, attachment=attachment(self._seq[name], self._gid[name]))

    def _run(self) -> None:
        n = 0
        while not self._stop.is_set():
            if self.alive["performant"]:
                self.put("planner", KEY["planner"], twist(2.0, 0.1))
            if self.alive["safety"]:
                self.put("safety", KEY["safety"], twist(0.5))
            if self.alive["vehicle"]:
                if self.alive["scene"] and n % 5 == 0:
                    self.put("scene", scene_key(), scene())
                    self.put("verdicts", verdicts_key(), verdicts(self.levels))
                self.put("odom", KEY["odom"], odometry(self.speed))
            n += 1
            time.sleep(self._period)

    def drivers(self, n: int = 5) -> list[str]:
        """Who drove the last ``n`` outputs, told apart by the twist they carry."""
        return [_driver(p) for p, _ in self.out[-n:]]

    def close(self) -> None:
        self._stop.set()
        self._t.join(timeout=5)
        for sub in self._subs:
            sub.undeclare()


def _driver(payload: bytes) -> str:
    t = m.deserialize(payload, m.TWIST)
    if t.linear.x == 2.0:
        return "performant"
    if t.linear.x == 0.5:
        return "safety"
    return "fallback"


def scene_key() -> str:
    return f"0/rta/scene/rta_msgs::msg::dds_::Scene_/{m.type_hash(m.SCENE)}"


def verdicts_key() -> str:
    h = m.type_hash(m.DIAGNOSTIC_ARRAY)
    return f"0/rta/verdicts/diagnostic_msgs::msg::dds_::DiagnosticArray_/{h}"


def wait_for(cond: Callable[[], bool], timeout: float = 30.0, every: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(every)
    return cond()


def status(s: zenoh.Session) -> dict[str, Any]:
    for r in s.get("rta/bridge/status", timeout=5.0):
        if r.ok is not None:
            return dict(json.loads(r.ok.payload.to_bytes()))
    raise AssertionError("no status reply")
