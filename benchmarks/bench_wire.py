"""Wire-format candidates for the bridge, measured: JSON (stdlib) against zenoh's own
serializer (zenoh.ext) for the same observation.

    python benchmarks/bench_wire.py
"""

from __future__ import annotations

import json
import time

OBS = {
    "v": 1,
    "seq": 123,
    "stamp_ns": 1234567890123,
    "t_s": 12.5,
    "speed_mps": 5.2,
    "features": {
        k: 1.0
        for k in [
            "road_type",
            "road_curvature",
            "traffic_signs",
            "traffic_density",
            "cloudiness",
            "precipitation",
            "precipitation_deposits",
            "sun_altitude",
            "camera_center_failed",
            "camera_left_failed",
            "camera_right_failed",
        ]
    },
    "monitors": {"occlusion": "OK"},
}


def per_call_us(fn, n: int = 20000) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e6


def main() -> None:
    b = json.dumps(OBS, separators=(",", ":")).encode()
    print("| encoding | bytes | encode us | decode us |\n|---|---|---|---|")
    print(
        f"| JSON | {len(b)} | {per_call_us(lambda: json.dumps(OBS, separators=(',', ':')).encode()):.2f} "
        f"| {per_call_us(lambda: json.loads(b)):.2f} |"
    )
    try:
        from zenoh.ext import z_deserialize, z_serialize
    except ImportError:
        return
    flat = [
        float(OBS["seq"]),
        float(OBS["t_s"]),
        float(OBS["speed_mps"]),
        *OBS["features"].values(),
    ]
    zb = z_serialize(flat)
    print(
        f"| zenoh.ext serializer, positional list[float] (no names, no monitors) | {len(zb.to_bytes())} "
        f"| {per_call_us(lambda: z_serialize(flat)):.2f} | {per_call_us(lambda: z_deserialize(list[float], zb)):.2f} |"
    )


if __name__ == "__main__":
    main()
