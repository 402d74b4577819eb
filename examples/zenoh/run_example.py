"""A simulated vehicle and two controller processes talking to the bridge over Zenoh.

    python examples/zenoh/run_example.py [--seconds 8]

Starts the bridge (as the router, on 127.0.0.1, with the default arbiter configuration:
dynamic-simplex, the shipped ONNX surrogate and planner), a vehicle process that publishes
observations at 50 Hz (with a camera occlusion for 2 s, 1 s after the performant
controller took charge), and one process per
controller publishing commands at 50 Hz; an actuator subscriber prints which controller's
commands reach it. The bridge starts on the safety controller, hands over to the performant
one after the planner and the 1 s warm-up, falls back to safety during the occlusion and
hands back after it. Every process sends a fresh random session id, so a restarted one is
accepted at once (docs/bridge.md). Real Zenoh sessions, multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def session(port: int):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(c)


def vehicle(port: int, seconds: float) -> None:
    s = session(port)
    f = dict(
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
    t0 = time.monotonic()
    i = 0
    sid = uuid.uuid4().hex
    # the camera is occluded for 2 s, 1 s after the performant controller took charge (the
    # vehicle watches the actuator key for that), whatever the start-up took on this machine
    perf_since: list[float] = []

    def on_out(sample) -> None:
        if not perf_since and json.loads(sample.payload.to_bytes())["controller"] == "performant":
            perf_since.append(time.monotonic() - t0)

    sub = s.declare_subscriber("rta/actuator/command", on_out)
    while (t := time.monotonic() - t0) < seconds:
        occ = "CRITICAL" if perf_since and 1.0 <= t - perf_since[0] < 3.0 else "OK"
        s.put(
            "rta/vehicle/observation",
            json.dumps(
                {
                    "v": 1,
                    "seq": i,
                    "session": sid,
                    "stamp_ns": time.time_ns(),
                    "t_s": t,
                    "speed_mps": 4.0,
                    "features": f,
                    "monitors": {"occlusion": occ},
                }
            ).encode(),
        )
        i += 1
        time.sleep(0.02)
    sub.undeclare()
    s.close()


def controller(port: int, name: str, seconds: float) -> None:
    s = session(port)
    t0 = time.monotonic()
    i = 0
    sid = uuid.uuid4().hex
    while time.monotonic() - t0 < seconds:
        s.put(
            f"rta/controller/{name}/command",
            json.dumps(
                {
                    "v": 1,
                    "controller": name,
                    "seq": i,
                    "session": sid,
                    "stamp_ns": time.time_ns(),
                    "command": {"throttle": 0.5 if name == "performant" else 0.2, "steer": 0.0},
                }
            ).encode(),
        )
        i += 1
        time.sleep(0.02)
    s.close()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--role", default="orchestrate")
    ap.add_argument("--port", type=int, default=0)
    a = ap.parse_args()
    if a.role == "vehicle":
        vehicle(a.port, a.seconds)
        return 0
    if a.role in ("performant", "safety"):
        controller(a.port, a.role, a.seconds)
        return 0
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    tmp = Path(tempfile.mkdtemp())
    # the default arbiter, with a planning budget that always reaches the planner's 500
    # iterations: with the default 20 ms a loaded machine gets far fewer, and the reverse
    # answer at start-up can then be "keep" (docs/bridge.md, "Rules")
    (tmp / "arbiter.toml").write_text("[planning]\nbudget_ms = 1000.0\nslice_ms = 5.0\n")
    (tmp / "bridge.toml").write_text(
        f'[zenoh]\nmode = "router"\nlisten = ["tcp/127.0.0.1:{port}"]\n'
        '[arbiter]\nconfig = "arbiter.toml"\n'
    )
    bridge = subprocess.Popen(
        [sys.executable, "-m", "rta_sdk.integrations.zenoh", "--config", str(tmp / "bridge.toml")],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert bridge.stdout is not None
    print(bridge.stdout.readline().strip())
    act = session(port)
    seen: list[tuple[float, str]] = []
    t0 = time.monotonic()

    def on_out(sample) -> None:
        m = json.loads(sample.payload.to_bytes())
        who = "FALLBACK" if m["fallback"] else m["controller"]
        if not seen or seen[-1][1] != who:
            print(f"t={time.monotonic() - t0:5.2f}s actuator now receives: {who} ({m['reason']})")
        seen.append((time.monotonic() - t0, who))

    sub = act.declare_subscriber("rta/actuator/command", on_out)
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--role",
                r,
                "--port",
                str(port),
                "--seconds",
                str(a.seconds),
            ]
        )
        for r in ("performant", "safety", "vehicle")
    ]
    for p in procs:
        p.wait()
    sub.undeclare()
    act.close()
    bridge.send_signal(signal.SIGTERM)
    bridge.wait(timeout=10)
    drivers = [w for _, w in seen]
    print(
        json.dumps(
            {
                "outputs": len(seen),
                "order": [d for i, d in enumerate(drivers) if i == 0 or drivers[i - 1] != d],
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
