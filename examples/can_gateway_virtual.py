"""The live CAN gateway on python-can's `virtual` bus: a quick-start with no hardware.

A simulated vehicle sends the toyota_speed map's sensor frames (SPEED with its checksum, two
wheel-speed frames) and both controllers' command frames (0x2E4 performant, 0x2E5 safety) at
50 Hz on one virtual bus; the gateway forwards only the frames of the controller in charge to a
second virtual bus, where the "actuators" count them. Until the first sensor frames arrive the
inputs are stale and the safety controller's frames go out; the arbiter then hands back to the
performant controller after a short warm-up. From 4 s to 5 s the SPEED message falls silent:
the arbiter fails closed to the safety controller again, and hands back once it returns
(docs/can.md, "Live gateway").

    pip install 'rta-sdk[can]' && python examples/can_gateway_virtual.py
"""

from __future__ import annotations

import threading
import time
from collections import Counter

import can

from rta_sdk import Arbiter, config_from_mapping
from rta_sdk.integrations.can.dbc import load_dbc
from rta_sdk.integrations.can.gateway import CanGateway
from rta_sdk.integrations.can.mapping import arbiter_config, load_map, resolve
from rta_sdk.integrations.can.samples import speed_frame, wheel_frame

IDS = {0x2E4: "performant", 0x2E5: "safety"}
KMH = 30.0  # below the default handover speed (10 m/s): the arbiter may hand back
# the myopic reverse switch: the same hand-back every run (the default, dynamic-simplex, asks
# the planner within a budget of host time, and on a busy host it sometimes keeps the safety
# controller a while longer)
CONFIG = config_from_mapping({"strategy": "greedy-simplex"})


def vehicle(bus: can.BusABC, seconds: float, silent: tuple[float, float]) -> None:
    """Sensors and both controllers' commands at 50 Hz, stamped with the host clock."""
    t0 = time.monotonic()
    k = 0
    while (t := time.monotonic() - t0) < seconds:
        now = time.time()
        if not silent[0] <= t < silent[1]:
            bus.send(speed_frame(now, KMH))
        bus.send(wheel_frame(now, 0xB0, KMH))
        bus.send(wheel_frame(now, 0xB2, KMH))
        for fid in IDS:
            bus.send(can.Message(timestamp=now, arbitration_id=fid, is_extended_id=False,
                                 data=bytes([k & 0xFF])))
        k += 1
        time.sleep(max(0.0, t0 + k * 0.02 - time.monotonic()))


def main(seconds: float = 8.0, silent: tuple[float, float] = (4.0, 5.0)) -> list[Counter[str]]:
    smap = load_map("toyota_speed")
    db, _ = load_dbc(resolve(smap, smap.dbc.path))
    channel = f"rta-quickstart-{time.monotonic_ns()}"
    per_second: list[Counter[str]] = [Counter() for _ in range(int(seconds) + 1)]
    with (can.Bus(interface="virtual", channel=channel + "-in") as car,
          can.Bus(interface="virtual", channel=channel + "-in") as gw_in,
          can.Bus(interface="virtual", channel=channel + "-out") as gw_out,
          can.Bus(interface="virtual", channel=channel + "-out") as actuators,
          CanGateway(smap, db, Arbiter(arbiter_config(smap, CONFIG)), gw_in, gw_out) as gw):
        gw.run()  # serves in its own thread until the with-block ends
        t0 = time.monotonic()
        sender = threading.Thread(target=vehicle, args=(car, seconds, silent), daemon=True)
        sender.start()
        while (t := time.monotonic() - t0) < seconds + 0.2:
            msg = actuators.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id in IDS:
                per_second[min(int(t), len(per_second) - 1)][IDS[msg.arbitration_id]] += 1
        sender.join()
        print(f"gateway counts: {dict(gw.counts)}")
        print(f"arbiter faults: {dict(gw.arbiter.fault_counts)}")
    for s, c in enumerate(per_second[:-1]):
        print(f"{s}-{s + 1} s: forwarded performant {c['performant']:3d}, safety {c['safety']:3d}")
    return per_second


if __name__ == "__main__":
    main()
