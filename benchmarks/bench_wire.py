"""Wire-format candidates for the bridge, measured on the same observation: JSON with the
stdlib and with orjson, the bridge's full decoder (orjson plus every check of the
observation), and zenoh's own serializer (zenoh.ext, positional) for scale.

Two figures each: "hot" (back to back, caches warm) and "cold" (one call every 3 ms, as in a
ping-pong or a 300 Hz stream on a machine that runs other work in between: what a bridge on
a busy host pays per message).

    python benchmarks/bench_wire.py
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable

import numpy as np

OBS = {
    "v": 1,
    "seq": 123,
    "stamp_ns": 1234567890123,
    "t_s": 12.5,
    "speed_mps": 5.2,
    "features": {
        "road_type": 0.0,
        "road_curvature": 0.0,
        "traffic_signs": 0.0,
        "traffic_density": 2.0,
        "cloudiness": 10.0,
        "precipitation": 10.0,
        "precipitation_deposits": 10.0,
        "sun_altitude": 45.0,
        "camera_center_failed": 0.0,
        "camera_left_failed": 0.0,
        "camera_right_failed": 0.0,
    },
    "monitors": {"occlusion": "OK"},
}


def hot_us(fn: Callable[[], object], n: int = 20000) -> float:
    for _ in range(200):
        fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e6


def cold_us(fn: Callable[[], object], n: int = 300, gap_s: float = 0.003) -> float:
    ts = []
    for _ in range(n):
        time.sleep(gap_s)
        t = time.perf_counter_ns()
        fn()
        ts.append(time.perf_counter_ns() - t)
    return float(np.median(ts)) / 1e3


def main() -> None:
    import orjson

    from rta_sdk import av_schema
    from rta_sdk.integrations.zenoh.wire import ObservationDecoder

    b = json.dumps(OBS, separators=(",", ":")).encode()
    dec = ObservationDecoder(av_schema(), frozenset({"occlusion"}), 65536)
    print(f"loadavg {os.getloadavg()}")
    print("| candidate | bytes | decode hot us | decode cold us | encode hot us |")
    print("|---|---|---|---|---|")
    rows = [
        ("JSON, stdlib json", len(b), lambda: json.loads(b), lambda: json.dumps(OBS).encode()),
        ("JSON, orjson", len(b), lambda: orjson.loads(b), lambda: orjson.dumps(OBS)),
        ("bridge decoder (orjson + all checks)", len(b), lambda: dec.decode(b), None),
    ]
    for name, size, d, e in rows:
        enc = f"{hot_us(e):.2f}" if e is not None else "-"
        print(f"| {name} | {size} | {hot_us(d):.2f} | {cold_us(d):.1f} | {enc} |")
    try:
        from zenoh.ext import z_deserialize, z_serialize
    except ImportError:
        return
    feats: dict[str, float] = OBS["features"]  # type: ignore[assignment]
    flat = [float(OBS["seq"]), float(OBS["t_s"]), float(OBS["speed_mps"]), *feats.values()]  # type: ignore[arg-type]
    zb = z_serialize(flat)
    print(
        f"| zenoh.ext, positional list[float] (no names, no monitors) | {len(zb.to_bytes())} "
        f"| {hot_us(lambda: z_deserialize(list[float], zb)):.2f} "
        f"| {cold_us(lambda: z_deserialize(list[float], zb)):.1f} "
        f"| {hot_us(lambda: z_serialize(flat)):.2f} |"
    )


if __name__ == "__main__":
    main()
