"""The README's embedding example, runnable: a toy control loop around the real arbiter.

python examples/embed_minimal.py
"""

from __future__ import annotations

from rta_sdk import Arbiter, Observation, load_config

FEATURES = {
    "road_type": 0,
    "road_curvature": 0,
    "traffic_signs": 0,
    "traffic_density": 2,
    "cloudiness": 20,
    "precipitation": 10,
    "precipitation_deposits": 10,
    "sun_altitude": 45,
    "camera_center_failed": 0,
    "camera_left_failed": 0,
    "camera_right_failed": 0,
}


def vehicle_stream():
    """20 Hz for 30 s; the centre camera is occluded from 8 s to 14 s; the weather drifts."""
    speed = 3.0
    for i in range(600):
        t = i * 0.05
        FEATURES["cloudiness"] = 20 + 5 * int(t // 5)  # a weather event every 5 s
        yield t, speed, 8.0 <= t < 14.0


def main() -> list[str]:
    arbiter = Arbiter(load_config())
    drivers = []
    with arbiter:
        for t, speed, occluded in vehicle_stream():
            obs = Observation(
                t_s=t,
                speed_mps=speed,
                features=FEATURES,
                monitors={"occlusion": "CRITICAL" if occluded else "OK"},
                segment=0,
                segment_remaining_m=max(1.0, 90.0 - 3.0 * t),
            )
            d = arbiter.step(obs)
            if not drivers or drivers[-1] != d.controller:
                print(f"t={t:5.2f}s  {d.controller:<10} {d.reason.value}")
                drivers.append(d.controller)
    print(arbiter.summary())
    return drivers


if __name__ == "__main__":
    main()
