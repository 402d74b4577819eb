"""CAN replay throughput: `rta replay` (DBC decoding, checks, Kalman fusion, arbitration at
20 Hz) against bare python-can LogReader iteration over the same file, in the same run.
Also the live gateway's frame-in to frame-out latency on python-can's virtual bus.

    python benchmarks/bench_replay.py [--log FILE] [--repeat 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import can
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_can import DBC, MAP, drive, write_log

from rta_sdk import Arbiter
from rta_sdk.config import config_from_mapping
from rta_sdk.integrations.can.dbc import load_dbc
from rta_sdk.integrations.can.gateway import CanGateway
from rta_sdk.integrations.can.mapping import arbiter_config, load_map
from rta_sdk.integrations.can.replay import replay

SCION = (
    Path(__file__).resolve().parents[2]
    / "shared"
    / "data"
    / "can"
    / "real_vehicle"
    / "scion_xb_mphlog.log"
)


def bare(path: Path) -> int:
    n = 0
    for _ in can.LogReader(str(path)):
        n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    smap = load_map(MAP)
    db = load_dbc(DBC)[0]
    import tempfile

    tmp = Path(tempfile.mkdtemp())
    logs = {"synthetic candump, 100k frames": write_log(tmp / "big.log", drive(n=33_000))}
    if SCION.is_file():
        logs["real Scion xB candump (shared)"] = SCION
    print(
        "| log | frames | bare LogReader frames/s | rta replay frames/s (loop) | ratio | rta replay incl. setup frames/s |\n|---|---|---|---|---|---|"
    )
    for name, path in logs.items():
        tb, tr, tl = [], [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            n = bare(path)
            tb.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            rep = replay(path, smap, db)
            tr.append(time.perf_counter() - t0)
            tl.append(rep.wall_s)
        fb, fr, fl = n / np.median(tb), n / np.median(tr), n / np.median(tl)
        print(f"| {name} | {n} | {fb:,.0f} | {fl:,.0f} | {fl / fb:.2f} | {fr:,.0f} |")
    # live gateway latency: command frame in -> forwarded frame out
    chan = f"bench-{time.monotonic_ns()}"
    with (
        can.Bus(interface="virtual", channel=chan + "i") as veh,
        can.Bus(interface="virtual", channel=chan + "i") as gin,
        can.Bus(interface="virtual", channel=chan + "o") as gout,
        can.Bus(interface="virtual", channel=chan + "o") as act,
    ):
        arb = Arbiter(
            arbiter_config(
                smap, config_from_mapping({"strategy": "simplex", "surrogate": {"kind": "table"}})
            )
        )
        gw = CanGateway(smap, db, arb, gin, gout)
        from test_can import speed_frame, wheel_frame

        lat = []
        for i in range(300):
            veh.send(speed_frame(0, 10.0))
            veh.send(wheel_frame(0, 0xB0, 10.0))
            veh.send(wheel_frame(0, 0xB2, 10.0))
            t0 = time.perf_counter()
            veh.send(
                can.Message(arbitration_id=0x2E4, data=i.to_bytes(2, "big"), is_extended_id=False)
            )
            while gw._q.__len__() < 4:
                time.sleep(0.0001)
            gw.poll()
            m = act.recv(timeout=0.5)
            if m is not None and i > 5:
                lat.append((time.perf_counter() - t0) * 1e6)
        gw.close()
    print(
        f"\nlive gateway, command frame in -> out (virtual bus, Notifier thread, one poll): "
        f"p50 {np.percentile(lat, 50):.0f} us, p99 {np.percentile(lat, 99):.0f} us, n={len(lat)}"
    )


if __name__ == "__main__":
    main()
