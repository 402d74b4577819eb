"""Deterministic replay of recorded CAN drives through the real arbiter (``rta replay``).

The arbiter's clock is driven by the log's timestamps (a fake clock set to log time), and it
steps at ``step.rate_hz`` of log time with the latest decoded values, so the same log always
gives the same records. Bad input never ends in a traceback: a missing, unreadable or
corrupt file, an unknown format, timestamps going backwards or a DBC that matches nothing in
the log are reported with where they happened, and everything processed up to there is in
the (partial) report.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rta_sdk import Arbiter, RtaConfig
from rta_sdk.clock import ManualClock
from rta_sdk.records import RecordWriter

from .decode import FrameDecoder, ObservationBuilder
from .mapping import SignalMap, arbiter_config

SUPPORTED = (".asc", ".blf", ".csv", ".log", ".trc", ".asc.gz", ".log.gz", ".csv.gz", ".trc.gz")


@dataclass(slots=True)
class ReplayReport:
    log: str
    frames: dict[str, Any] = field(default_factory=dict)
    steps: int = 0
    time_under_s: dict[str, float] = field(default_factory=dict)
    forward_switches: int = 0
    reverse_switches: int = 0
    faults: dict[str, int] = field(default_factory=dict)
    timestamps_backwards: int = 0
    first_backwards: str = ""
    problems: list[str] = field(default_factory=list)
    partial: bool = False
    log_span_s: float = 0.0
    wall_s: float = 0.0
    timeline: dict[str, list[float]] = field(
        default_factory=lambda: {"t": [], "speed": [], "controller": [], "alarm": []}
    )

    def summary(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("timeline")
        return d


def _suffix(p: Path) -> str:
    s = "".join(p.suffixes[-2:]).lower() if p.suffix.lower() == ".gz" else p.suffix.lower()
    return s


def replay(
    log: str | Path,
    smap: SignalMap,
    db: Any | None,
    *,
    config: RtaConfig | None = None,
    realtime: bool = False,
    records: str | Path | None = None,
    progress: Callable[[int], None] | None = None,
) -> ReplayReport:
    import can

    path = Path(log)
    rep = ReplayReport(log=str(path))
    if not path.is_file():
        rep.problems.append(f"{path}: no such file")
        rep.partial = True
        return rep
    if _suffix(path) not in SUPPORTED:
        rep.problems.append(
            f"{path}: unknown log format {_suffix(path)!r}; supported: {list(SUPPORTED)}"
        )
        rep.partial = True
        return rep
    cmd_ids = {i: c.controller for c in smap.commands for i in c.ids}
    dec = FrameDecoder(smap, db, cmd_ids)
    builder = ObservationBuilder(smap, dec)
    cfg = arbiter_config(smap, config)
    clock = ManualClock()
    writer = RecordWriter(records) if records else None
    arb = Arbiter(cfg, clock=clock, records=writer)
    period = 1.0 / smap.step.rate_hz
    t0: float | None = None
    last_t = -float("inf")
    next_step = 0.0
    last_d = None
    wall0 = time.perf_counter()
    n = 0

    def step(t: float) -> None:
        nonlocal last_d
        now_ns = int(t * 1e9)
        cur = clock.now_ns()
        if now_ns > cur:
            clock.advance_ns(now_ns - cur)
        d = arb.step(builder.observation(t))
        if last_d is not None:
            who = last_d.controller
            rep.time_under_s[who] = rep.time_under_s.get(who, 0.0) + period
        last_d = d
        rep.steps += 1
        tl = rep.timeline
        tl["t"].append(t)
        tl["speed"].append(builder._kalman.speed_mps if builder._kalman else 0.0)
        tl["controller"].append(float([c.id for c in cfg.controllers].index(d.controller)))
        tl["alarm"].append(1.0 if d.fault or d.reason.value == "critical-alarm" else 0.0)

    try:
        reader = can.LogReader(str(path))
        for msg in reader:
            n += 1
            ts = float(msg.timestamp)
            if t0 is None:
                t0 = ts
                next_step = period
            t = ts - t0
            if t < last_t:
                rep.timestamps_backwards += 1
                if not rep.first_backwards:
                    rep.first_backwards = f"frame {n}: t = {t:.6f} s after {last_t:.6f} s"
                continue
            last_t = t
            while next_step <= t:
                step(next_step)
                next_step += period
            dec.feed(t, msg.arbitration_id, bytes(msg.data), bool(msg.is_error_frame))
            if realtime:
                lag = t - (time.perf_counter() - wall0)
                if lag > 0:
                    time.sleep(lag)
            if progress and n % 5000 == 0:
                progress(n)
        if t0 is not None:
            step(next_step)
    except Exception as exc:  # corrupt or truncated file: keep what was processed
        rep.problems.append(
            f"{path}: stopped at frame {n + 1} ({type(exc).__name__}: {exc}); {n} frames processed"
        )
        rep.partial = True
    finally:
        arb.close()
        if writer is not None:
            writer.close()
    rep.wall_s = time.perf_counter() - wall0
    rep.log_span_s = max(last_t, 0.0)
    rep.frames = dec.stats.to_dict()
    rep.frames["read"] = n
    rep.forward_switches = arb.forward_switches
    rep.reverse_switches = arb.reverse_switches
    rep.faults = dict(arb.fault_counts)
    if n == 0 and not rep.partial:
        rep.problems.append(f"{path}: no frames")
        rep.partial = True
    if n and dec.stats.decoded == 0:
        rep.problems.append(
            f"{path}: none of the {n} frames matched the signal map "
            f"(mapped ids {[hex(i) for i in sorted(dec.mapped_ids)]}): wrong DBC or map?"
        )
    if rep.timestamps_backwards:
        rep.problems.append(
            f"{path}: {rep.timestamps_backwards} frames with timestamps going "
            f"backwards were skipped, first at {rep.first_backwards}"
        )
    return rep


def write_report(rep: ReplayReport, out: str | Path) -> list[Path]:
    o = Path(out)
    base = o.with_suffix("") if o.suffix == ".json" else o
    base.parent.mkdir(parents=True, exist_ok=True)
    js = base.with_suffix(".json")
    js.write_text(json.dumps(rep.summary(), indent=2) + "\n", encoding="utf-8")
    written = [js]
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return written
    tl = rep.timeline
    fig, ax = plt.subplots(3, 1, figsize=(9, 5), sharex=True)
    ax[0].plot(tl["t"], tl["speed"])
    ax[0].set_ylabel("speed [m/s]")
    ax[1].step(tl["t"], tl["controller"], where="post")
    ax[1].set_ylabel("controller\n(0 = performant)")
    ax[2].step(tl["t"], tl["alarm"], where="post", color="r")
    ax[2].set_ylabel("alarm / fault")
    ax[2].set_xlabel("log time [s]")
    ax[0].set_title(Path(rep.log).name)
    fig.tight_layout()
    png = base.with_suffix(".png")
    fig.savefig(png, dpi=100)
    plt.close(fig)
    written.append(png)
    return written
