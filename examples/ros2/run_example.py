"""The bridge in ROS 2 mode with no ROS installation and no colcon build.

    pip install 'rta-sdk[ros2]'
    python examples/ros2/run_example.py [--seconds 30]

Starts the bridge as a Zenoh router on 127.0.0.1 with a ``[ros2]`` section (the default
arbiter: dynamic-simplex, the shipped ONNX surrogate and planner), then plays the ROS 2
side in this process exactly as rmw_zenoh nodes would put it on the wire: CDR payloads
(built with rosbags from the same message definitions the bridge ships, ``rta_msgs/Scene``
among them, so nothing has to be built), rmw_zenoh's key expressions with RIHS01 type
hashes, and attachments (sequence number, source timestamp, publisher GID). Topics:

- ``/odom`` (nav_msgs/Odometry), ``/rta/scene`` (rta_msgs/Scene), ``/rta/verdicts``
  (diagnostic_msgs/DiagnosticArray) from a "vehicle" at 50 Hz;
- ``/planner/cmd_vel`` (Twist, 2.0 m/s: the performant controller) and
  ``/safety/cmd_vel`` (Twist, 0.5 m/s: the safety controller);
- ``/e_stop`` (std_msgs/Bool, twist_mux's lock): pressed 2 s after the planner took charge,
  released 2 s later;

and prints who drives ``/cmd_vel``: the safety controller at start, the planner after the
warm-up, a zero twist while the e-stop is pressed (``[lock] publish = "fallback"``), the
planner again after it. On a machine with ROS 2 Jazzy and rmw_zenoh, the same bridge config
serves real nodes (docs/ros2.md). Real Zenoh sessions, multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

BRIDGE_TOML = """[zenoh]
mode = "router"
listen = ["tcp/127.0.0.1:{port}"]

[arbiter]
config = "arbiter.toml"

[lock]
publish = "fallback"             # zero velocities while the e-stop is pressed

[ros2]
enabled = true
odometry = "/odom"
scene = "/rta/scene"
verdicts = "/rta/verdicts"
output = "/cmd_vel"
output_type = "geometry_msgs/msg/Twist"
lock = "/e_stop"

[[ros2.controllers]]
id = "performant"
topic = "/planner/cmd_vel"
priority = 10
timeout_ms = 200.0

[[ros2.controllers]]
id = "safety"
topic = "/safety/cmd_vel"
priority = 100
timeout_ms = 200.0
"""


def session(port: int):  # type: ignore[no-untyped-def]
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(c)


class Publisher:
    """One ROS 2 publisher as rmw_zenoh puts it on the wire: its key, its GID, its
    sequence numbers."""

    def __init__(self, s, topic: str, type_name: str) -> None:  # type: ignore[no-untyped-def]
        from rta_sdk.integrations.ros2 import rmw

        self.s, self.type_name = s, type_name
        self.key = rmw.topic_key(0, topic, type_name)
        self.gid = os.urandom(16)
        self.seq = 0

    def put(self, msg) -> None:  # type: ignore[no-untyped-def]
        from rta_sdk.integrations.ros2 import messages as m
        from rta_sdk.integrations.ros2 import rmw

        self.seq += 1
        att = rmw.encode_attachment(self.seq, time.time_ns(), self.gid)
        self.s.put(self.key, m.serialize(msg, self.type_name), attachment=att)


def ros_side(port: int, seconds: float) -> list[tuple[float, str]]:
    """The vehicle, both controllers and the e-stop; returns who drove /cmd_vel when."""
    import numpy as np

    from rta_sdk.integrations.ros2 import messages as m
    from rta_sdk.integrations.ros2 import rmw
    from rta_sdk.testing import nominal_av_features

    T = m.typestore().types
    s = session(port)
    odom = Publisher(s, "/odom", m.ODOMETRY)
    scene = Publisher(s, "/rta/scene", m.SCENE)
    verdicts = Publisher(s, "/rta/verdicts", m.DIAGNOSTIC_ARRAY)
    planner = Publisher(s, "/planner/cmd_vel", m.TWIST)
    safety = Publisher(s, "/safety/cmd_vel", m.TWIST)
    e_stop = Publisher(s, "/e_stop", m.BOOL)
    features = nominal_av_features()
    cov = np.zeros(36)
    seen: list[tuple[float, str]] = []
    t0 = time.monotonic()

    def on_cmd_vel(sample) -> None:  # type: ignore[no-untyped-def]
        x = m.deserialize(sample.payload.to_bytes(), m.TWIST).linear.x
        who = {2.0: "planner", 0.5: "safety controller", 0.0: "zero twist (locked)"}.get(
            x, f"linear.x = {x}")
        if not seen or seen[-1][1] != who:
            print(f"t={time.monotonic() - t0:5.2f}s /cmd_vel now carries: {who}", flush=True)
        seen.append((time.monotonic() - t0, who))

    sub = s.declare_subscriber(rmw.topic_key(0, "/cmd_vel", m.TWIST), on_cmd_vel)
    planner_since: float | None = None
    pressed = released = False
    k = 0
    while (t := time.monotonic() - t0) < seconds:
        if released and seen and seen[-1][1] == "planner" and t - seen[-1][0] < 0.1:
            break  # the whole story has been told: safety, planner, locked, planner
        if planner_since is None and seen and seen[-1][1] == "planner":
            planner_since = t
        if planner_since is not None and not pressed and t - planner_since >= 2.0:
            print(f"t={t:5.2f}s e-stop pressed (std_msgs/Bool true on /e_stop)", flush=True)
            e_stop.put(T[m.BOOL](data=True))
            pressed = True
        if pressed and not released and t - planner_since >= 4.0:  # type: ignore[operator]
            print(f"t={t:5.2f}s e-stop released", flush=True)
            e_stop.put(T[m.BOOL](data=False))
            released = True
        planner.put(m.twist((2.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        safety.put(m.twist((0.5, 0.0, 0.0), (0.0, 0.0, 0.0)))
        if k % 5 == 0:
            scene.put(T[m.SCENE](header=m.header(time.time_ns()), names=list(features),
                                 values=np.array(list(features.values())), segment=-1,
                                 segment_remaining_m=-1.0))
            st = T[m.DIAGNOSTIC_STATUS](level=0, name="occlusion", message="",
                                        hardware_id="cam0", values=[])
            verdicts.put(T[m.DIAGNOSTIC_ARRAY](header=m.header(time.time_ns()), status=[st]))
        odom.put(T[m.ODOMETRY](
            header=m.header(time.time_ns(), "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
                covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=m.twist((3.0, 0.0, 0.0), (0.0, 0.0, 0.0)), covariance=cov)))
        k += 1
        time.sleep(0.02)
    sub.undeclare()
    s.close()
    return seen


def main() -> int:
    ap = argparse.ArgumentParser(description="the bridge in ROS 2 mode without ROS")
    ap.add_argument("--seconds", type=float, default=30.0,
                    help="the longest it runs (it ends once the planner drives again after "
                    "the e-stop)")
    a = ap.parse_args()
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    tmp = Path(tempfile.mkdtemp())
    # the default arbiter, with a planning budget that reaches its 500 iterations on a loaded
    # machine too (examples/zenoh/run_example.py says why)
    (tmp / "arbiter.toml").write_text("[planning]\nbudget_ms = 1000.0\nslice_ms = 5.0\n")
    (tmp / "bridge.toml").write_text(BRIDGE_TOML.format(port=port))
    bridge = subprocess.Popen(
        [sys.executable, "-m", "rta_sdk.integrations.zenoh", "--config", str(tmp / "bridge.toml")],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )
    assert bridge.stdout is not None
    print(bridge.stdout.readline().strip(), flush=True)
    try:
        seen = ros_side(port, a.seconds)
    finally:
        bridge.send_signal(signal.SIGTERM)
        bridge.wait(timeout=20)
    drivers = [w for _, w in seen]
    print(json.dumps({"outputs": len(seen), "order": [
        d for i, d in enumerate(drivers) if i == 0 or drivers[i - 1] != d]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
