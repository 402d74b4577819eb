"""Live CAN gateway: command frame in -> forwarded frame out, on python-can's virtual bus,
against a bare relay (a thread that receives and re-sends, nothing else) in the same run.

    python benchmarks/bench_gateway.py [--seconds 10] [--repeat 3]

A sender thread plays the vehicle: every 10 ms the Toyota map's three speed frames and both
controllers' command frames (a sequence number in the payload). The main thread receives on
the actuator bus and takes each forwarded frame's latency from its send time. Cases:

- bare relay: forwards the controller-in-charge's id, no decoding, no arbiter;
- gateway, simplex (table surrogate: no ONNX, no planner);
- gateway, dynamic-simplex (ONNX surrogate, planner), with the speed frames silent for
  0.3 s every 3 s, so that the arbiter switches to the safety controller and plans its
  reverse switch while command frames keep coming (the planner slice runs inside steps).

Medians over ``--repeat`` runs of each case's p50 / p99 / max.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_can import DBC, MAP, speed_frame, wheel_frame

from rta_sdk import Arbiter
from rta_sdk.config import config_from_mapping
from rta_sdk.integrations.can.dbc import load_dbc
from rta_sdk.integrations.can.gateway import CanGateway
from rta_sdk.integrations.can.mapping import arbiter_config, load_map


class Relay:
    """The baseline: receive, re-send the ids of the controller in charge."""

    def __init__(self, bus_in: can.BusABC, bus_out: can.BusABC, ids: set[int]) -> None:
        self.bus_in, self.bus_out, self.ids = bus_in, bus_out, ids
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.loop, daemon=True)

    def loop(self) -> None:
        while not self.stop.is_set():
            m = self.bus_in.recv(timeout=0.05)
            if m is not None and m.arbitration_id in self.ids:
                self.bus_out.send(m)

    def run(self) -> None:
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join()


def one_run(case: str, seconds: float, smap, db) -> tuple[np.ndarray, dict[str, int]]:
    chan = f"bench-gw-{time.monotonic_ns()}"
    veh = can.Bus(interface="virtual", channel=chan + "i")
    gin = can.Bus(interface="virtual", channel=chan + "i")
    gout = can.Bus(interface="virtual", channel=chan + "o")
    act = can.Bus(interface="virtual", channel=chan + "o")
    sent: dict[int, float] = {}
    stop = threading.Event()
    silent_every = 3.0 if case == "dynamic-simplex" else None

    def vehicle() -> None:
        seq = 0
        t0 = time.perf_counter()
        nxt = t0
        while not stop.is_set():
            now = time.perf_counter()
            quiet = silent_every is not None and (now - t0) % silent_every > silent_every - 0.3
            if not quiet:
                veh.send(speed_frame(0, 30.0))
                veh.send(wheel_frame(0, 0xB0, 30.0))
                veh.send(wheel_frame(0, 0xB2, 30.0))
            for fid in (0x2E4, 0x2E5):
                seq += 1
                sent[seq] = time.perf_counter()
                veh.send(
                    can.Message(
                        arbitration_id=fid, data=seq.to_bytes(4, "big"), is_extended_id=False
                    )
                )
            nxt += 0.01
            time.sleep(max(0.0, nxt - time.perf_counter()))

    if case == "bare relay":
        gw: CanGateway | Relay = Relay(gin, gout, {0x2E4})
        counts: dict[str, int] = {}
    else:
        cfg = (
            config_from_mapping({"strategy": "simplex", "surrogate": {"kind": "table"}})
            if case == "simplex"
            else config_from_mapping({"strategy": "dynamic-simplex"})
        )
        gw = CanGateway(smap, db, Arbiter(arbiter_config(smap, cfg)), gin, gout)
    lat = []
    th = threading.Thread(target=vehicle, daemon=True)
    gw.run()
    th.start()
    end = time.perf_counter() + seconds
    warm = time.perf_counter() + 1.0  # the first second: start-up, first decisions
    while time.perf_counter() < end:
        m = act.recv(timeout=0.1)
        if m is None:
            continue
        t = time.perf_counter()
        s = sent.get(int.from_bytes(m.data[:4], "big"))
        if s is not None and t > warm:
            lat.append((t - s) * 1e6)
    stop.set()
    th.join()
    gw.close()
    if isinstance(gw, CanGateway):
        counts = dict(gw.counts)
        counts["steps"] = gw.arbiter.steps
        counts["forward_switches"] = gw.arbiter.forward_switches
    for b in (veh, gin, gout, act):
        b.shutdown()
    return np.array(lat), counts


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    smap, db = load_map(MAP), load_dbc(DBC)[0]
    print(f"load average at start: {os.getloadavg()}")
    rows: dict[str, list[tuple[float, float, float, int]]] = {}
    last_counts: dict[str, dict[str, int]] = {}
    for _ in range(args.repeat):  # interleaved, so that the load hits every case alike
        for case in ("bare relay", "simplex", "dynamic-simplex"):
            lat, counts = one_run(case, args.seconds, smap, db)
            rows.setdefault(case, []).append(
                (
                    float(np.percentile(lat, 50)),
                    float(np.percentile(lat, 99)),
                    float(lat.max()),
                    len(lat),
                )
            )
            last_counts[case] = counts
    print("\n| case | frames | p50 us | p99 us | max us | added p50 us | added p99 us |")
    print("|---|---|---|---|---|---|---|")
    base = rows["bare relay"]
    b50 = statistics.median(r[0] for r in base)
    b99 = statistics.median(r[1] for r in base)
    for case, rs in rows.items():
        p50 = statistics.median(r[0] for r in rs)
        p99 = statistics.median(r[1] for r in rs)
        mx = statistics.median(r[2] for r in rs)
        n = int(statistics.median(r[3] for r in rs))
        add = "" if case == "bare relay" else f"{p50 - b50:,.0f} | {p99 - b99:,.0f}"
        print(f"| {case} | {n:,} | {p50:,.0f} | {p99:,.0f} | {mx:,.0f} | {add or '- | -'} |")
    for case, c in last_counts.items():
        if c:
            print(f"{case}: {c}")
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
