"""The bridge's logic without the transport: raw messages in, the arbiter, output bytes out.

:class:`BridgeCore` is what the Zenoh side (:mod:`.bridge`) feeds; tests and the fuzzer feed
it directly with a :class:`~rta_sdk.clock.ManualClock`. Threads: any number of threads may
offer messages. Each offer goes into a bounded per-key buffer; the offering thread then
processes everything buffered itself if the arbiter is free (no thread hop on the hot
path), and otherwise wakes the worker, which processes it as soon as the arbiter is free.
So one thread at a time owns the arbiter and no message waits for a wake-up it missed.

Rules (docs/bridge.md): an output goes out for every accepted observation, for every new
command of the controller in charge, and on a tick when no observation came for a tick
period; it carries only a fresh command of the controller in charge (during a handover
still the outgoing one), else the fallback. Input freshness (observation and every
controller's commands) is part of the arbiter's monitor state, so commands coming back is a
decision event; stale commands of the controller in charge, or of the one warming up to take
over, fail a safety check, which forces the forward switch without touching that state.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from rta_sdk import (
    Arbiter,
    Assessment,
    Decision,
    Observation,
    Reason,
    RtaConfig,
    State,
    Verdict,
)
from rta_sdk.clock import SYSTEM_CLOCK, Clock
from rta_sdk.config import InputConfig
from rta_sdk.records import RecordWriter

from .config import BridgeConfig
from .sequence import Admission, SeqTracker
from .wire import (
    CommandMsg,
    ObservationDecoder,
    ObservationMsg,
    WireError,
    decode_command,
    encode_output,
)

OBSERVATION = "observation"  # the observation's input name (freshness, sequence, counters)
MAX_UNKNOWN_KEYS = 16  # distinct unknown keys remembered by name in the status


def command_input(controller: str) -> str:
    """The freshness input name of a controller's commands."""
    return f"command:{controller}"


def arbiter_config(cfg: BridgeConfig, base: RtaConfig) -> RtaConfig:
    """The arbiter config the bridge runs: its inputs' freshness, and the safety controller
    first in charge unless ``switching.initial_controller`` names one."""
    lim = cfg.limits
    ids = [c.id for c in base.controllers]
    inputs = [InputConfig(OBSERVATION, lim.observation_max_age_ms, True)] + [
        # a controller's commands are not safety-relevant inputs of the arbiter: their
        # staleness matters only for the controller in charge or warming up (the check
        # below); as monitor state they make decision events when they come back
        InputConfig(command_input(c), lim.command_max_age_ms, False)
        for c in ids
    ]
    switching = base.switching
    if not switching.initial_controller:
        switching = dataclasses.replace(switching, initial_controller=ids[-1])
    return dataclasses.replace(
        base,
        monitors=dataclasses.replace(base.monitors, inputs=inputs),
        switching=switching,
    )


class SinceStart:
    """The bridge's one clock: its base clock less the time it started [ns]. Receive times,
    step times, the arbiter's ``t_s`` and the records all read it."""

    __slots__ = ("_base", "_t0")

    def __init__(self, base: Clock) -> None:
        self._base = base
        self._t0 = base.now_ns()

    def now_ns(self) -> int:
        return self._base.now_ns() - self._t0


class CommandsCheck:
    """CRITICAL when the controller in charge (not the safety one: its stale commands mean
    the fallback) or the one warming up to take over has no fresh command."""

    def __init__(self, core: BridgeCore) -> None:
        self._core = core

    @property
    def name(self) -> str:
        return "commands"

    def check(self, state: State, now_s: float) -> Assessment:
        core = self._core
        ids = core.controllers
        need = [ids[state.controller]]
        d = core.decision
        if d is not None and d.shadow is not None:
            need.append(d.shadow)
        stale = [c for c in need if c != core.safety and core.command_age_ms(c) is None]
        if stale:
            return Assessment(
                Verdict.CRITICAL,
                -1.0,
                f"commands of {stale} older than {core.cfg.limits.command_max_age_ms:g} ms "
                "or never received",
            )
        return Assessment(Verdict.OK, 0.0, "commands fresh")


class BridgeCore:
    """Inputs, arbiter, outputs. ``output`` publishes one output message (bytes);
    ``records`` receives the arbiter's decision records; ``clock`` is the base clock."""

    def __init__(
        self,
        cfg: BridgeConfig,
        arbiter_cfg: RtaConfig,
        output: Callable[[bytes], None],
        records: RecordWriter | None = None,
        clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        self.cfg = cfg
        self.clock = SinceStart(clock)
        self.arbiter_cfg = arbiter_config(cfg, arbiter_cfg)
        self.controllers = tuple(c.id for c in self.arbiter_cfg.controllers)
        self.safety = self.controllers[-1]
        self._output = output
        lim = cfg.limits
        self._max_bytes = lim.max_payload_bytes
        self._max_depth = lim.max_depth
        self._cmd_max_ns = int(lim.command_max_age_ms * 1e6)
        self._obs_max_ns = int(lim.observation_max_age_ms * 1e6)
        self._period_ns = int(1e9 / lim.rate_hz)
        self._fallback_json = json.dumps(json.loads(cfg.fallback.payload), separators=(",", ":"))
        self._ctl_json = {c: json.dumps(c) for c in self.controllers}
        self.arbiter = Arbiter(
            self.arbiter_cfg, checks=[CommandsCheck(self)], clock=self.clock, records=records
        )
        self.schema = self.arbiter.schema
        self._slice_ms = self.arbiter_cfg.planning.slice_ms
        # idle thinking may request a handover between steps: the commands check sees its
        # target only from the next step's decision on, which a warm-up always waits for
        self._think_idle = self.arbiter_cfg.switching.warmup_s > 0
        self._decoder = ObservationDecoder(
            self.schema, frozenset(cfg.observation.monitors), lim.max_payload_bytes
        )
        # -- buffers (guarded by _buf_lock), filled by any thread --------------------------
        self._buf_lock = threading.Lock()
        self._obs_buf: deque[tuple[int, bytes]] = deque(maxlen=lim.ring_size)
        self._cmd_buf: dict[str, deque[tuple[int, bytes]]] = {
            c: deque(maxlen=lim.ring_size) for c in self.controllers
        }
        self._dirty: list[str] = []  # keys with buffered messages, in arrival order
        self.closed = False
        self.dropped: Counter[str] = Counter()
        self.oversized: Counter[str] = Counter()
        self.last_oversized: dict[str, str] = {}
        self.unknown_keys: Counter[str] = Counter()
        self.unknown_key_count = 0
        # -- everything below is owned by whoever holds _lock -----------------------------
        self._lock = threading.Lock()
        self.wake: Callable[[], None] = _nothing
        self._seq = {OBSERVATION: SeqTracker(self._obs_max_ns)} | {
            c: SeqTracker(self._cmd_max_ns) for c in self.controllers
        }
        self._obs: ObservationMsg | None = None
        self._obs_rx = 0
        self._cmd: dict[str, tuple[int, CommandMsg]] = {}
        self._now = 0  # the time of the step in progress [ns since start]
        self._last_obs_step = -(1 << 62)
        self._last_tick = -(1 << 62)
        self.decision: Decision | None = None
        self.fallback_active = False
        self.out_seq = 0
        self.rejected: Counter[str] = Counter()
        self.last_rejected: dict[str, str] = {}
        self.counts: Counter[str] = Counter()
        self.faults: Counter[str] = Counter()
        self.errors: deque[str] = deque(maxlen=8)
        # receive -> output published, inside the bridge [ns]: the last 4096 of each path
        self._took: dict[str, deque[int]] = {
            OBSERVATION: deque(maxlen=4096),
            "command": deque(maxlen=4096),
        }

    # -- offering (any thread) --------------------------------------------------------------
    def offer_observation(self, data: bytes) -> None:
        self._offer(self._obs_buf, OBSERVATION, data)

    def offer_command(self, controller: str, data: bytes) -> None:
        buf = self._cmd_buf.get(controller)
        if buf is None:
            self.offer_unknown(f"controller {controller!r}")
            return
        self._offer(buf, controller, data)

    def offer_unknown(self, key: str) -> None:
        """A message on a key under the command prefix that names no controller's command."""
        with self._buf_lock:
            self.unknown_key_count += 1
            k = key[:120]
            if k in self.unknown_keys or len(self.unknown_keys) < MAX_UNKNOWN_KEYS:
                self.unknown_keys[k] += 1
            else:
                self.unknown_keys["(others)"] += 1

    def offer_oversized(self, name: str, size: int) -> None:
        """A message rejected by its size before it was copied out of the transport."""
        with self._buf_lock:
            kind = OBSERVATION if name == OBSERVATION else "command"
            self.oversized[f"{kind}:oversized"] += 1
            self.last_oversized[name] = f"oversized: {size} bytes > {self._max_bytes}"

    def _offer(self, buf: deque[tuple[int, bytes]], name: str, data: bytes) -> None:
        rx = self.clock.now_ns()
        with self._buf_lock:
            if len(buf) == buf.maxlen:
                self.dropped[name] += 1  # latest wins: the oldest buffered one goes
            buf.append((rx, data))
            if name not in self._dirty:
                self._dirty.append(name)
        if self._lock.acquire(blocking=False):
            try:
                self._process()
            finally:
                self._lock.release()
        else:
            self.wake()

    # -- the worker's entry point -----------------------------------------------------------
    def service(self) -> int:
        """Process whatever is buffered, tick if no observation came for a tick period, and
        give the planner a slice of idle time while it has a decision to make. Returns the
        time until the next tick is due [ns] (0 while the planner still has work)."""
        with self._lock:
            self._process()
            now = self.clock.now_ns()
            last = max(self._last_obs_step, self._last_tick)
            if now - last >= self._period_ns:
                self._last_tick = now
                self.counts["ticks"] += 1
                self._publish(self._step(now), now, "tick")
                last = now
            if self._think_idle and self.arbiter.planning and not self._dirty:
                # planning goes on between steps (the reverse decision comes sooner at low
                # observation rates); the answer shows in the next step's decision
                self.counts["think"] += 1
                self.arbiter.think(self._slice_ms)
                if self.arbiter.planning:
                    return 0
            return max(0, last + self._period_ns - self.clock.now_ns())

    # -- processing (holding _lock) ---------------------------------------------------------
    def _process(self) -> None:
        if self.closed:
            return
        while True:
            with self._buf_lock:
                if not self._dirty:
                    return
                dirty, self._dirty = self._dirty, []
                obs: list[tuple[int, bytes]] = []
                cmds = []
                for name in dirty:
                    if name == OBSERVATION:
                        obs = list(self._obs_buf)
                        self._obs_buf.clear()
                    else:
                        b = self._cmd_buf[name]
                        cmds.append((name, list(b)))
                        b.clear()
            for c, items in cmds:
                new = sum(self._guard(self._accept_command, c, rx, data) for rx, data in items)
                d = self.decision
                if new and d is not None and d.controller == c:
                    # latest wins: commands that arrived together go out once, the newest
                    self._publish(d, self.clock.now_ns(), "command")
                    self._took["command"].append(self.clock.now_ns() - items[-1][0])
                elif new:
                    self.counts[f"suppressed:{c}"] += new
            for rx, data in obs:
                if self._guard(self._accept_observation, OBSERVATION, rx, data):
                    now = self.clock.now_ns()
                    self._last_obs_step = now
                    self._publish(self._step(now), now, "observation")
                    self._took[OBSERVATION].append(self.clock.now_ns() - rx)

    def _guard(
        self, fn: Callable[[str, int, bytes], bool], name: str, rx: int, data: bytes
    ) -> bool:
        try:
            return fn(name, rx, data)
        except WireError as exc:
            self._reject(name, exc)
        except Exception as exc:  # policy: no message ends the process; counted and kept
            self._reject(name, WireError("internal-error", f"{type(exc).__name__}: {exc}"))
            self.errors.append(f"{name}: {type(exc).__name__}: {str(exc)[:200]}")
        return False

    def _reject(self, name: str, exc: WireError) -> None:
        kind = OBSERVATION if name == OBSERVATION else "command"
        self.rejected[f"{kind}:{exc.reason}"] += 1
        self.last_rejected[name] = str(exc)[:300]

    def _accept_command(self, c: str, rx: int, data: bytes) -> bool:
        msg = decode_command(data, self._max_bytes, c, self._max_depth)
        tracker = self._seq[c]
        if tracker.admit(msg.session, msg.seq, rx) is Admission.OUT_OF_ORDER:
            raise WireError("out-of-order", f"{c}: seq {msg.seq} after {tracker.snapshot()['seq']}")
        tracker.commit(msg.session, msg.seq, rx)
        prev = self._cmd.get(c)
        if prev is None or prev[0] <= rx:
            self._cmd[c] = (rx, msg)
        return True

    def _accept_observation(self, name: str, rx: int, data: bytes) -> bool:
        msg = self._decoder.decode(data)
        tracker = self._seq[OBSERVATION]
        if tracker.admit(msg.session, msg.seq, rx) is Admission.OUT_OF_ORDER:
            raise WireError(
                "out-of-order", f"observation seq {msg.seq} after {tracker.snapshot()['seq']}"
            )
        tracker.commit(msg.session, msg.seq, rx)
        self._obs, self._obs_rx = msg, rx
        return True

    def command_age_ms(self, c: str, now: int | None = None) -> float | None:
        """Age of controller ``c``'s latest command [ms], None when stale or never received."""
        item = self._cmd.get(c)
        if item is None:
            return None
        age = (self._now if now is None else now) - item[0]
        return age / 1e6 if age <= self._cmd_max_ns else None

    def _step(self, now: int) -> Decision:
        self._now = now
        t_s = now / 1e9
        o = self._obs
        self.counts["steps"] += 1
        if o is None:
            # nothing to decide on: fail closed without asking the arbiter (it would only
            # report the missing fields of an empty observation)
            self.faults[Reason.STALE_INPUT.value] += 1
            d = Decision(
                t_s,
                self.safety,
                False,
                Reason.STALE_INPUT,
                fault=True,
                detail="no observation received yet",
            )
            self.decision = d
            return d
        ages = {OBSERVATION: (now - self._obs_rx) / 1e6}
        for c, (rx, _) in self._cmd.items():
            ages[command_input(c)] = (now - rx) / 1e6
        obs = Observation(
            t_s, o.speed_mps, o.features, o.monitors, ages, o.segment, o.segment_remaining_m
        )
        try:
            d = self.arbiter.step(obs)
        except Exception as exc:  # Arbiter.step never raises; if it ever did: fail closed
            self.faults[Reason.INTERNAL_FAULT.value] += 1
            self.errors.append(f"arbiter: {type(exc).__name__}: {str(exc)[:200]}")
            d = Decision(
                t_s, self.safety, False, Reason.INTERNAL_FAULT, fault=True, detail=repr(exc)
            )
        self.decision = d
        return d

    def _publish(self, d: Decision, now: int, trigger: str) -> None:
        try:
            c = d.controller
            item = self._cmd.get(c)
            fresh = item is not None and now - item[0] <= self._cmd_max_ns
            if item is not None and fresh:
                cmd = item[1]
                ctl, src, body = self._ctl_json[c], cmd.seq, cmd.command_json
            else:
                # the controller in charge has no fresh command (the safety controller's are
                # stale, or nothing came yet): the configured fallback, never an old command
                ctl, src, body = "null", None, self._fallback_json
            o = self._obs
            payload = encode_output(
                ctl,
                self.out_seq + 1,
                src,
                None if o is None else o.seq,
                time.time_ns(),
                now / 1e9,
                body,
                trigger,
                d.reason.value,
            )
            self._output(payload)
        except Exception as exc:  # e.g. a closed session at shutdown; counted, never raised
            self.counts["publish-failed"] += 1
            self.errors.append(f"publish: {type(exc).__name__}: {str(exc)[:200]}")
            return
        self.out_seq += 1
        self.fallback_active = not fresh
        self.counts["outputs"] += 1
        self.counts["fallback" if not fresh else f"forwarded:{c}"] += 1

    def close(self) -> None:
        """Wait for a step in progress, flush the arbiter's records; ignore later input."""
        with self._lock:
            self.closed = True
            self.arbiter.close()

    # -- status -----------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """The rta.status v1 message (docs/bridge.md)."""
        with self._lock:
            now = self.clock.now_ns()
            d = self.decision
            with self._buf_lock:
                dropped = dict(self.dropped)
                unknown = {"count": self.unknown_key_count, "keys": dict(self.unknown_keys)}
                rejected = dict(self.rejected + self.oversized)
                last_rejected = self.last_rejected | self.last_oversized
            cmd_age = {c: (now - rx) / 1e6 for c, (rx, _) in self._cmd.items()}
            took = {k: list(v) for k, v in self._took.items()}
            st: dict[str, Any] = {
                "v": 1,
                "t_s": now / 1e9,
                "controller": d.controller if d else None,
                "forward": d.controller if d else None,  # deprecated alias of controller
                "shadow": d.shadow if d else None,
                "reason": d.reason.value if d else None,
                "detail": d.detail if d else "",
                "switches": d.switches if d else 0,
                "fallback_active": self.fallback_active,
                "observation_age_ms": (now - self._obs_rx) / 1e6 if self._obs else None,
                "command_age_ms": cmd_age,
                "rejected": rejected,
                "last_rejected": last_rejected,
                "out_of_order": {
                    k: t.counts[Admission.OUT_OF_ORDER.value] for k, t in self._seq.items()
                },
                "sequence": {k: t.snapshot() for k, t in self._seq.items()},
                "dropped": dropped,
                "unknown_keys": unknown,
                "counts": dict(self.counts),
                "faults": dict(self.faults + Counter(self.arbiter.fault_counts)),
                "errors": list(self.errors),
                "processing_us": {},
                "uptime_s": now / 1e9,
            }
        # sorted outside the lock: the hot path does not wait for the status
        st["processing_us"] = {k: _percentiles_us(sorted(v)) for k, v in took.items()}
        return st


def _nothing() -> None:
    return None


def _percentiles_us(sorted_ns: list[int]) -> dict[str, float | int | None]:
    n = len(sorted_ns)
    if not n:
        return {"n": 0, "p50": None, "p99": None, "max": None}

    def q(p: float) -> float:
        return round(sorted_ns[min(n - 1, int(p * n))] / 1e3, 1)

    return {"n": n, "p50": q(0.5), "p99": q(0.99), "max": round(sorted_ns[-1] / 1e3, 1)}
