"""Bridge soak: observations and both controllers' commands at 1 kHz for --seconds, over
loopback, against `rta bridge` with the default arbiter configuration (the planning budget
raised so that the start-up handover does not depend on the load, tests/zenoh_helpers.py).

Checks and reports:
- lost outputs: gaps in the output ``seq`` seen by the actuator, and observations sent that
  never got their output (``trigger`` observation, ``obs_seq``);
- the bridge's own accounting (rejected, dropped from its buffers, out of order);
- command age at the actuator (sent -> received, wall clock) and the bridge's processing time;
- the bridge's resident memory, sampled every 5 s: first, last, max, and the slope of a line
  fitted to the second half (MiB per minute): flat memory means a slope near 0.

    python benchmarks/soak_bridge.py [--seconds 600] [--rate-hz 1000] [--plot docs/img/bridge_soak.png]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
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
    free_port,
    start_bridge,
    status,
    write_config,
)


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def progress(total: float):
    try:
        from tqdm import tqdm

        return tqdm(total=int(total), unit="s", desc="soak")
    except ImportError:
        return None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--rate-hz", type=float, default=1000.0)
    ap.add_argument("--plot", default="", help="write a PNG of memory and rate over time")
    args = ap.parse_args()
    import zenoh

    load0 = os.getloadavg()
    tmp = Path(tempfile.mkdtemp())
    port = free_port()
    bridge = start_bridge(
        write_config(tmp, port, arbiter=DEFAULTS_FULL_SEARCH, command_max_age_ms=100.0)
    )
    veh, ctl, act = client(port), client(port), client(port)
    # BLOCK: a client that must not lose inputs in its own transport under load
    qos = {
        "express": True,
        "priority": zenoh.Priority.REAL_TIME,
        "congestion_control": zenoh.CongestionControl.BLOCK,
    }
    obs_pub = veh.declare_publisher("rta/vehicle/observation", **qos)
    cmd_pub = {
        c: ctl.declare_publisher(f"rta/controller/{c}/command", **qos)
        for c in ("performant", "safety")
    }
    lock = threading.Lock()
    out = {"n": 0, "last_seq": None, "gaps": 0, "obs_seen": 0, "fallback": 0}
    ages: list[float] = []
    obs_seen = set()

    def on_out(sample) -> None:
        now = time.time_ns()
        m = json.loads(sample.payload.to_bytes())
        with lock:
            out["n"] += 1
            if out["last_seq"] is not None and m["seq"] != out["last_seq"] + 1:
                out["gaps"] += 1
            out["last_seq"] = m["seq"]
            if m["trigger"] == "observation":
                obs_seen.add(m["obs_seq"])
            if m["fallback"]:
                out["fallback"] += 1
            elif "sent_ns" in m["command"]:
                ages.append((now - m["command"]["sent_ns"]) / 1e6)

    sub = act.declare_subscriber("rta/actuator/command", on_out)
    time.sleep(0.5)
    features = {"road_type": 0, "road_curvature": 0, "traffic_signs": 0, "traffic_density": 2,
                "cloudiness": 10, "precipitation": 10, "precipitation_deposits": 10,
                "sun_altitude": 45, "camera_center_failed": 0, "camera_left_failed": 0,
                "camera_right_failed": 0}  # fmt: skip
    period = 1.0 / args.rate_hz
    rss: list[tuple[float, float]] = [(0.0, rss_mib(bridge.pid))]
    rate: list[tuple[float, float]] = []
    bar = progress(args.seconds)
    t0 = time.perf_counter()
    next_sample = 5.0
    sent = 0
    last_count = (0.0, 0)
    try:
        while (el := time.perf_counter() - t0) < args.seconds:
            sent += 1
            ns = time.time_ns()
            for c, p in cmd_pub.items():
                p.put(json.dumps({"v": 1, "controller": c, "seq": sent, "session": "soak",
                                  "stamp_ns": ns, "command": {"sent_ns": ns, "c": c}}))  # fmt: skip
            obs_pub.put(json.dumps({"v": 1, "seq": sent, "session": "soak", "stamp_ns": ns,
                                    "speed_mps": 3.0, "features": features,
                                    "monitors": {"occlusion": "OK"}}))  # fmt: skip
            if el >= next_sample:
                rss.append((el, rss_mib(bridge.pid)))
                rate.append((el, (sent - last_count[1]) / (el - last_count[0])))
                last_count = (el, sent)
                next_sample += 5.0
                if bar is not None:
                    bar.update(5)
                elif int(el) % 60 < 5:
                    print(f"  {el:5.0f} s: sent {sent}, outputs {out['n']}", flush=True)
            # absolute deadlines: a late round is sent at once, so the average stays 1 kHz
            delay = t0 + sent * period - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        time.sleep(1.0)
        st = status(veh)
    finally:
        if bar is not None:
            bar.close()
        sub.undeclare()
        for s in (veh, ctl, act):
            s.close()
        bridge.send_signal(signal.SIGTERM)
        _, err = bridge.communicate(timeout=30)
    elapsed = args.seconds
    a = np.asarray(ages)
    r = np.asarray(rss)
    half = r[r[:, 0] >= r[-1, 0] / 2]
    slope = float(np.polyfit(half[:, 0] / 60, half[:, 1], 1)[0]) if len(half) > 2 else 0.0
    missing = sent - len(obs_seen)
    res = {
        "seconds": elapsed,
        "observations_sent": sent,
        "send_rate_hz": sent / elapsed,
        "outputs_received": out["n"],
        "output_seq_gaps": out["gaps"],
        "observations_without_output": missing,
        "fallback_outputs": out["fallback"],
        "bridge_rejected": st["rejected"],
        "bridge_dropped": st["dropped"],
        "bridge_out_of_order": st["out_of_order"],
        "bridge_outputs": st["counts"].get("outputs"),
        "bridge_counts": st["counts"],
        "bridge_controller_at_end": st["controller"],
        "bridge_errors": st["errors"],
        "bridge_processing_us": st["processing_us"],
        "command_age_ms_p50": float(np.percentile(a, 50)) if len(a) else None,
        "command_age_ms_p99": float(np.percentile(a, 99)) if len(a) else None,
        "command_age_ms_max": float(a.max()) if len(a) else None,
        "rss_mib_first": float(r[0, 1]),
        "rss_mib_after_60s": float(r[r[:, 0] >= 60][0, 1]) if (r[:, 0] >= 60).any() else None,
        "rss_mib_last": float(r[-1, 1]),
        "rss_mib_max": float(r[:, 1].max()),
        "rss_slope_mib_per_min_second_half": slope,
        "loadavg_before": load0,
        "loadavg_after": os.getloadavg(),
        "bridge_stderr": err.strip()[-300:],
    }
    print(json.dumps(res, indent=1))
    if args.plot:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            print("(no plot: matplotlib is not installed; pip install 'rta-sdk[plot]')")
            return
        fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        ax[0].plot(r[:, 0] / 60, r[:, 1])
        ax[0].set_ylabel("bridge RSS [MiB]")
        ax[0].set_ylim(0, max(64.0, float(r[:, 1].max()) * 1.2))
        ax[0].set_title(
            f"soak {elapsed / 60:.0f} min at {sent / elapsed:.0f} Hz: {out['gaps']} output gaps, "
            f"{missing} observations without output"
        )
        if rate:
            q = np.asarray(rate)
            ax[1].plot(q[:, 0] / 60, q[:, 1])
        ax[1].set_ylabel("observations/s sent")
        ax[1].set_xlabel("time [min]")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=100)
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
