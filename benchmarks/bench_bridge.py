"""Bridge latency and soak over loopback, with a bare Zenoh relay measured in the same run.

Latency: the vehicle publishes an observation; we time until the bridge's output (triggered
by that observation) arrives, against a bare relay process that subscribes to the same key
and republishes (no arbiter). Soak: a 1 kHz observation stream for --soak seconds with
commands at 1 kHz; every output checked for its command age; the bridge's RSS before/after.

    python benchmarks/bench_bridge.py [--n 2000] [--soak 60]
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from zenoh_helpers import client, cmd_msg, free_port, obs_msg, start_bridge, write_config

RELAY = r"""
import json, sys, time, zenoh
port = int(sys.argv[1])
c = zenoh.Config(); c.insert_json5("mode", '"router"'); c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
s = zenoh.open(c)
pub = s.declare_publisher("rta/actuator/command", encoding=zenoh.Encoding.APPLICATION_JSON,
                          congestion_control=zenoh.CongestionControl.BLOCK,
                          priority=zenoh.Priority.REAL_TIME, express=True)
def on(sample):
    obj = json.loads(sample.payload.to_bytes())
    pub.put(json.dumps({"v": 1, "seq": obj["seq"], "trigger": "observation"}).encode())
sub = s.declare_subscriber("rta/vehicle/observation", on)
print("relay ready", flush=True)
sys.stdin.read()
sub.undeclare()
s.close()
"""


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def measure(port: int, n: int, with_cmd: bool) -> np.ndarray:
    veh, out = client(port), client(port)
    ctl = client(port) if with_cmd else None
    lat: list[float] = []
    pending: dict[int, float] = {}
    ev = threading.Event()

    def on_out(sample) -> None:
        m = json.loads(sample.payload.to_bytes())
        if m.get("trigger") == "observation" and pending:
            t = pending.pop(next(iter(pending)))
            lat.append((time.perf_counter() - t) * 1e6)
        ev.set()

    sub = out.declare_subscriber("rta/actuator/command", on_out)
    import zenoh

    vpub = veh.declare_publisher(
        "rta/vehicle/observation", express=True, priority=zenoh.Priority.REAL_TIME
    )
    cp = (
        None
        if ctl is None
        else {
            c: ctl.declare_publisher(f"rta/controller/{c}/command", express=True)
            for c in ("performant", "safety")
        }
    )
    time.sleep(0.5)
    for i in range(n):
        if cp is not None:
            cp["performant"].put(cmd_msg("performant", i))
            cp["safety"].put(cmd_msg("safety", i))
            time.sleep(0.001)
        ev.clear()
        pending.clear()
        pending[i] = time.perf_counter()
        vpub.put(obs_msg(i, i * 0.005))
        ev.wait(0.05)
        time.sleep(0.003)
    sub.undeclare()
    vpub.undeclare()
    for p in (cp or {}).values():
        p.undeclare()
    for s in (veh, out, ctl):
        if s is not None:
            s.close()
    return np.asarray(lat[50:])


def soak(port: int, seconds: float, max_age_ms: float) -> dict[str, float]:
    veh, ctl, out = client(port), client(port), client(port)
    ages: list[float] = []
    outs = [0]

    def on_out(sample) -> None:
        m = json.loads(sample.payload.to_bytes())
        outs[0] += 1
        if not m["fallback"] and "sent_ns" in m["command"]:
            ages.append((time.time_ns() - int(m["command"]["sent_ns"])) / 1e6)

    sub = out.declare_subscriber("rta/actuator/command", on_out)
    time.sleep(0.3)
    t0 = time.perf_counter()
    i = 0
    sent = 0
    while (el := time.perf_counter() - t0) < seconds:
        ctl.put(
            "rta/controller/performant/command", cmd_msg("performant", i, sent_ns=time.time_ns())
        )
        ctl.put("rta/controller/safety/command", cmd_msg("safety", i, sent_ns=time.time_ns()))
        veh.put("rta/vehicle/observation", obs_msg(i, el))
        sent += 1
        i += 1
        nxt = t0 + i * 0.001
        while time.perf_counter() < nxt:
            pass
    time.sleep(0.5)
    sub.undeclare()
    for s in (veh, ctl, out):
        s.close()
    a = np.asarray(ages)
    return {
        "observations_sent": sent,
        "outputs": outs[0],
        "rate_hz": sent / seconds,
        "command_age_p50_ms": float(np.percentile(a, 50)),
        "command_age_p99_ms": float(np.percentile(a, 99)),
        "command_age_max_ms": float(a.max()),
        "late_beyond_budget": int((a > max_age_ms).sum()),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--soak", type=float, default=60.0)
    args = ap.parse_args()
    port = free_port()
    relay = subprocess.Popen(
        [sys.executable, "-c", RELAY, str(port)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert relay.stdout is not None
    relay.stdout.readline()
    bare = measure(port, args.n, with_cmd=False)
    relay.stdin.close()  # type: ignore[union-attr]
    try:
        relay.wait(timeout=10)
    except subprocess.TimeoutExpired:
        relay.kill()
    tmp = Path(tempfile.mkdtemp())
    port = free_port()
    cfg = write_config(tmp, port, arbiter='strategy = "simplex"\n[surrogate]\nkind = "table"\n')
    b = start_bridge(cfg)
    try:
        lat = measure(port, args.n, with_cmd=True)
        rss0 = rss_kb(b.pid)
        sk = soak(port, args.soak, 100.0)
        rss1 = rss_kb(b.pid)
    finally:
        b.send_signal(signal.SIGTERM)
        b.wait(timeout=10)
    print("| path | p50 us | p99 us | n |\n|---|---|---|---|")
    print(
        f"| bare zenoh relay (subscribe, republish) | {np.percentile(bare, 50):.0f} | {np.percentile(bare, 99):.0f} | {len(bare)} |"
    )
    print(
        f"| rta bridge: observation in -> command out | {np.percentile(lat, 50):.0f} | {np.percentile(lat, 99):.0f} | {len(lat)} |"
    )
    print(
        f"\nratio p50 {np.percentile(lat, 50) / np.percentile(bare, 50):.2f}, p99 {np.percentile(lat, 99) / np.percentile(bare, 99):.2f}"
    )
    print(f"\nsoak: {json.dumps(sk)}")
    print(f"bridge RSS before soak {rss0 / 1024:.1f} MiB, after {rss1 / 1024:.1f} MiB")


if __name__ == "__main__":
    main()
