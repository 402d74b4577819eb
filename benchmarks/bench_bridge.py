"""Bridge latency over loopback against a bare Zenoh relay with the same QoS, in the same run.

Two paths, each measured ping-pong (one message in flight, so queueing does not count):

- observation in -> output out: the vehicle publishes an observation, we time until the
  output that carries its ``obs_seq`` arrives;
- command in -> output out: the controller in charge publishes a command, we time until the
  output that carries it (``source_seq``) arrives.

The bare relay is a router process that subscribes to the same keys, decodes each message
as JSON and publishes a small JSON reply on the output key with the bridge's publisher QoS
(express, priority REAL_TIME, congestion BLOCK): everything the bridge does except its own
work. Both run the same client loop (commands of both controllers before each observation).
The bridge runs the default arbiter configuration (dynamic-simplex, shipped ONNX surrogate and
planner; the planning budget raised so that the start-up handover does not depend on load). Relay and bridge alternate, ``--reps`` times; medians of the per-repetition ratios
are the result. The machine's load average is printed with the figures.

    python benchmarks/bench_bridge.py [--n 2000] [--reps 3]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from zenoh_helpers import (
    DEFAULTS_FULL_SEARCH,
    client,
    cmd_msg,
    free_port,
    obs_msg,
    start_bridge,
    status,
    write_config,
)

RELAY = r"""
import json, sys, zenoh
port = int(sys.argv[1])
c = zenoh.Config(); c.insert_json5("mode", '"router"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
s = zenoh.open(c)
pub = s.declare_publisher("rta/actuator/command", encoding=zenoh.Encoding.APPLICATION_JSON,
                          congestion_control=zenoh.CongestionControl.BLOCK,
                          priority=zenoh.Priority.REAL_TIME, express=True)
def on_obs(sample):
    obj = json.loads(sample.payload.to_bytes())
    pub.put(json.dumps({"v": 1, "obs_seq": obj["seq"], "trigger": "observation"}).encode())
def on_cmd(sample):
    obj = json.loads(sample.payload.to_bytes())
    if obj["controller"] == "performant":
        pub.put(json.dumps({"v": 1, "source_seq": obj["seq"], "trigger": "command",
                            "command": obj["command"]}).encode())
subs = [s.declare_subscriber("rta/vehicle/observation", on_obs),
        s.declare_subscriber("rta/controller/**", on_cmd)]
print("rta bridge: relay ready", flush=True)
sys.stdin.read()
for x in subs: x.undeclare()
s.close()
"""


def start_relay(port: int) -> subprocess.Popen[str]:
    p = subprocess.Popen(
        [sys.executable, "-c", RELAY, str(port)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert p.stdout is not None
    p.stdout.readline()
    return p


def stop_relay(p: subprocess.Popen[str]) -> None:
    assert p.stdin is not None
    p.stdin.close()
    try:
        p.wait(timeout=10)
    except subprocess.TimeoutExpired:
        p.kill()


class Client:
    """Vehicle, two controllers and an actuator, each its own session, on one port."""

    def __init__(self, port: int) -> None:
        import zenoh

        self.sessions = [client(port) for _ in range(4)]
        veh, ctl, ctl2, act = self.sessions
        qos = {"express": True, "priority": zenoh.Priority.REAL_TIME}
        self.obs = veh.declare_publisher("rta/vehicle/observation", **qos)
        self.cmd = {
            "performant": ctl.declare_publisher("rta/controller/performant/command", **qos),
            "safety": ctl2.declare_publisher("rta/controller/safety/command", **qos),
        }
        self.want: tuple[str, int] | None = None
        self.t_sent = 0.0
        self.lat_us = 0.0
        self.last: dict = {}
        self.ev = threading.Event()
        self.sub = act.declare_subscriber("rta/actuator/command", self._on_out)
        self.status_session = veh
        time.sleep(0.5)

    def _on_out(self, sample) -> None:
        t = time.perf_counter()
        m = json.loads(sample.payload.to_bytes())
        self.last = m
        w = self.want
        if w is None:
            return
        field = "obs_seq" if w[0] == "observation" else "source_seq"
        if m.get("trigger") == w[0] and m.get(field) == w[1]:
            self.lat_us = (t - self.t_sent) * 1e6
            self.want = None
            self.ev.set()

    def ping(self, path: str, i: int) -> float | None:
        """One round: commands and an observation; the one of ``path`` is timed."""
        self.ev.clear()
        if path == "observation":
            self.cmd["performant"].put(cmd_msg("performant", i))
            self.cmd["safety"].put(cmd_msg("safety", i))
            time.sleep(0.001)
            self.want = ("observation", i)
            self.t_sent = time.perf_counter()
            self.obs.put(obs_msg(i, 0.0, speed=3.0))
        else:
            self.obs.put(obs_msg(i, 0.0, speed=3.0))
            self.cmd["safety"].put(cmd_msg("safety", i))
            time.sleep(0.001)
            self.want = ("command", i)
            self.t_sent = time.perf_counter()
            self.cmd["performant"].put(cmd_msg("performant", i))
        ok = self.ev.wait(0.1)
        self.want = None
        time.sleep(0.002)
        return self.lat_us if ok else None

    def close(self) -> None:
        self.sub.undeclare()
        self.obs.undeclare()
        for p in self.cmd.values():
            p.undeclare()
        for s in self.sessions:
            s.close()


def run_paths(port: int, n: int, is_bridge: bool) -> dict[str, np.ndarray]:
    c = Client(port)
    seq = 0
    try:
        # prime: the bridge starts on the safety controller and hands over to the performant
        # one after the planner and the warm-up (1 s); the relay just warms up
        end = time.monotonic() + 20
        while time.monotonic() < end:
            c.ping("observation", seq)
            seq += 1
            if seq > 200 and (not is_bridge or c.last.get("controller") == "performant"):
                break
        if is_bridge and c.last.get("controller") != "performant":
            raise RuntimeError(f"the bridge never handed over: {status(c.status_session)}")
        out = {}
        for path in ("observation", "command"):
            lat = []
            lost = 0
            for _ in range(n):
                r = c.ping(path, seq)
                seq += 1
                if r is None:
                    lost += 1
                else:
                    lat.append(r)
            out[path] = np.asarray(lat)
            out[path + ":lost"] = np.asarray([lost])
        if is_bridge:
            out["status"] = status(c.status_session)  # type: ignore[assignment]
        return out
    finally:
        c.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000, help="pings per path and repetition")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    load0 = os.getloadavg()
    rows = []
    tmp = Path(tempfile.mkdtemp())
    for rep in range(args.reps):
        port = free_port()
        relay = start_relay(port)
        try:
            bare = run_paths(port, args.n, is_bridge=False)
        finally:
            stop_relay(relay)
        port = free_port()
        cfg = tmp / f"rep{rep}"
        cfg.mkdir()
        # the default arbiter configuration, with a planning budget that reaches the
        # planner's 500 iterations, so that the start-up handover does not depend on the
        # load (tests/zenoh_helpers.py); the measured steady state does not plan
        b = start_bridge(write_config(cfg, port, arbiter=DEFAULTS_FULL_SEARCH))
        try:
            br = run_paths(port, args.n, is_bridge=True)
        finally:
            b.send_signal(signal.SIGTERM)
            b.wait(timeout=10)
        row = {"rep": rep + 1, "loadavg_1min": os.getloadavg()[0]}
        for path in ("observation", "command"):
            for q in (50, 99):
                r = float(np.percentile(bare[path], q))
                x = float(np.percentile(br[path], q))
                row[f"{path}_relay_p{q}_us"] = r
                row[f"{path}_bridge_p{q}_us"] = x
                row[f"{path}_ratio_p{q}"] = x / r
            row[f"{path}_lost"] = int(bare[path + ":lost"][0]) + int(br[path + ":lost"][0])
        st = br["status"]
        row["bridge_rejected"] = st["rejected"]  # type: ignore[index]
        row["bridge_dropped"] = st["dropped"]  # type: ignore[index]
        row["bridge_processing_us"] = st["processing_us"]  # type: ignore[index]
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(f"\nloadavg before {load0}, after {os.getloadavg()}; n = {args.n} per path and rep")
    print(
        "\n| path | relay p50 us | bridge p50 us | ratio p50 | relay p99 us | bridge p99 us "
        "| ratio p99 |\n|---|---|---|---|---|---|---|"
    )
    for path, label in (
        ("observation", "observation in -> output"),
        ("command", "command in -> output"),
    ):

        def med(k: str, path: str = path) -> float:
            return float(np.median([r[f"{path}_{k}"] for r in rows]))

        print(
            f"| {label} | {med('relay_p50_us'):.0f} | {med('bridge_p50_us'):.0f} "
            f"| {med('ratio_p50'):.2f} | {med('relay_p99_us'):.0f} | "
            f"{med('bridge_p99_us'):.0f} | {med('ratio_p99'):.2f} |"
        )
    print(
        "\n(medians over the repetitions; ratios per repetition: "
        + "; ".join(
            f"obs {r['observation_ratio_p50']:.2f}/{r['observation_ratio_p99']:.2f}, "
            f"cmd {r['command_ratio_p50']:.2f}/{r['command_ratio_p99']:.2f}"
            for r in rows
        )
        + ")"
    )


if __name__ == "__main__":
    main()
