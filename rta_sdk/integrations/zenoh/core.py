"""The bridge's logic without the transport: raw messages in, the arbiter, output bytes out.

:class:`BridgeCore` is what the Zenoh side (:mod:`.bridge`) feeds; tests and the fuzzer feed
it directly with a :class:`~rta_sdk._clock.ManualClock`. Threads: any number of threads may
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
from functools import partial
from typing import Any

from rta_sdk import (
    Arbiter,
    Assessment,
    ConfigError,
    Decision,
    FeatureSchema,
    ManualClock,
    Observation,
    RtaConfig,
    State,
    Verdict,
)
from rta_sdk.adapters import SYSTEM_CLOCK, AdapterLoop, Clock, InputConfig, RecordWriter

from .codec import Codec, InboundLike, JsonWire, ObservationLike, WireFormat
from .config import BridgeConfig
from .sequence import Admission, SeqTracker
from .smoothing import Smoother
from .wire import LockMsg, WireError, decode_lock

OBSERVATION = "observation"  # the observation's input name (freshness, sequence, counters)
LOCK = "lock"  # the lock / e-stop input's name (sequence, counters)
MAX_UNKNOWN_KEYS = 16  # distinct unknown keys remembered by name in the status


def command_input(controller: str) -> str:
    """The freshness input name of a controller's commands."""
    return f"command:{controller}"


def arbiter_config(cfg: BridgeConfig, base: RtaConfig, wire: WireFormat | None = None) -> RtaConfig:
    """The arbiter config the bridge runs: its inputs' freshness (the observation, the
    wire format's observation parts, every controller's commands), and the safety
    controller first in charge unless ``switching.initial_controller`` names one."""
    lim = cfg.limits
    wire = wire if wire is not None else JsonWire(cfg)
    ids = [c.id for c in base.controllers]
    own = {OBSERVATION, *wire.parts, *(command_input(c) for c in ids)}
    clash = [i.name for i in base.monitors.inputs if i.name in own]
    if clash:
        raise ConfigError(
            [f"monitors.inputs: {clash} are the bridge's own input names ({sorted(own)})"]
        )
    inputs = (
        [InputConfig(OBSERVATION, lim.observation_max_age_ms, True)]
        # the parts are as safety-relevant as the observation: the scene features and
        # monitor verdicts are what the arbiter decides on
        + [InputConfig(name, age_ms, True) for name, age_ms in wire.parts.items()]
        + [
            # a controller's commands are not safety-relevant inputs of the arbiter: their
            # staleness matters only for the controller in charge or warming up (the check
            # below); as monitor state they make decision events when they come back
            InputConfig(command_input(c), wire.command_max_age_ms(c), False)
            for c in ids
        ]
        # the arbiter config's own inputs (a camera's frames): their ages come with the
        # observation (input_ages_ms), measured where the input is
        + list(base.monitors.inputs)
    )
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
            ages = ", ".join(f"{c} {core.command_max_age_ms[c]:g} ms" for c in stale)
            return Assessment(
                Verdict.CRITICAL,
                -1.0,
                f"commands of {stale} older than their maximum age ({ages}) or never received",
            )
        return Assessment(Verdict.OK, 0.0, "commands fresh")


class LockCheck:
    """CRITICAL while the lock input says locked (or, with a heartbeat, has not said
    unlocked recently enough): the safety controller then drives, at once, until released."""

    def __init__(self, core: BridgeCore) -> None:
        self._core = core

    @property
    def name(self) -> str:
        return "lock"

    def check(self, state: State, now_s: float) -> Assessment:
        why = self._core.locked()
        if why is not None:
            return Assessment(Verdict.CRITICAL, -1.0, why)
        return Assessment(Verdict.OK, 0.0, "unlocked")


class BridgeCore(AdapterLoop):
    """Inputs, arbiter, outputs. ``output`` publishes one output message (bytes);
    ``records`` receives the arbiter's decision records; ``clock`` is the base clock (with
    ``[clock] source = "observation"``: a manual clock the observations' ``t_s`` move);
    ``wire`` the wire format (default: JSON v1); ``schema`` the arbiter's feature schema;
    ``decisions`` publishes each step's decision (``[keys] decisions``)."""

    def __init__(
        self,
        cfg: BridgeConfig,
        arbiter_cfg: RtaConfig,
        output: Callable[[bytes], None],
        records: RecordWriter | None = None,
        clock: Clock = SYSTEM_CLOCK,
        wire: WireFormat | None = None,
        schema: FeatureSchema | None = None,
        decisions: Callable[[bytes], None] | None = None,
    ) -> None:
        self.cfg = cfg
        # simulation time: the observations' t_s set this clock (never backwards)
        self._sim: ManualClock | None = (
            ManualClock() if cfg.clock.source == "observation" else None
        )
        self.clock = SinceStart(self._sim if self._sim is not None else clock)
        self._decisions = decisions
        self.wire: WireFormat = wire if wire is not None else JsonWire(cfg)
        self.arbiter_cfg = arbiter_config(cfg, arbiter_cfg, self.wire)
        self.controllers = tuple(c.id for c in self.arbiter_cfg.controllers)
        self.safety = self.controllers[-1]
        self.parts = tuple(self.wire.parts)
        self._output = output
        lim = cfg.limits
        self.command_max_age_ms = {c: self.wire.command_max_age_ms(c) for c in self.controllers}
        self._cmd_max_ns = {c: int(ms * 1e6) for c, ms in self.command_max_age_ms.items()}
        self._obs_max_ns = int(lim.observation_max_age_ms * 1e6)
        self._period_ns = int(1e9 / lim.rate_hz)
        lk = cfg.lock
        # one lock input: the JSON key ([lock] key) or the transport's own (a ROS 2 topic)
        self._lock_key = lk.key or str(getattr(self.wire, "lock_input", "") or "")
        self._lock_max_ns = int(lk.max_age_ms * 1e6)
        self._lock_fallback = lk.publish == "fallback"
        self._lock_state: tuple[int, LockMsg] | None = None
        self._smooth = Smoother(cfg.smoothing)
        self._out_ctl: str | None = None  # whose command the last output carried
        self._numbers: Callable[..., list[float] | None] = _no_numbers
        self._with_numbers: Callable[..., Any] = _no_numbers
        checks: list[Any] = [CommandsCheck(self)]
        if self._lock_key:
            checks.append(LockCheck(self))
        super().__init__(Arbiter(
            self.arbiter_cfg,
            schema=schema,
            checks=checks,
            clock=self.clock,
            records=records,
        ))
        self.schema = self.arbiter.schema
        self._slice_ms = self.arbiter_cfg.planning.slice_ms
        # idle thinking may request a handover between steps: the commands check sees its
        # target only from the next step's decision on, which a warm-up always waits for
        self._think_idle = self.arbiter_cfg.switching.warmup_s > 0
        self.codec: Codec = self.wire.codec(self.schema, self.controllers)
        if self._smooth.enabled:
            self._numbers, self._with_numbers = self._smoothing_access()
        # a codec with a lock decoder of its own (ROS 2: std_msgs/msg/Bool), else rta.lock v1
        own_lock = getattr(self.codec, "lock", None)
        self._decode_lock: Callable[[Any], LockMsg] = (
            own_lock if callable(own_lock)
            else partial(decode_lock, max_bytes=cfg.limits.max_payload_bytes)
        )
        allow_inputs = getattr(self.codec, "allow_inputs", None)
        if callable(allow_inputs):
            allow_inputs(frozenset(i.name for i in arbiter_cfg.monitors.inputs))
        # -- buffers (guarded by _buf_lock), filled by any thread --------------------------
        self._buf_lock = threading.Lock()
        self._obs_buf: deque[tuple[int, Any]] = deque(maxlen=lim.ring_size)
        self._cmd_buf: dict[str, deque[tuple[int, Any]]] = {
            c: deque(maxlen=lim.ring_size) for c in self.controllers
        }
        self._part_buf: dict[str, deque[tuple[int, Any]]] = {
            p: deque(maxlen=lim.ring_size) for p in self.parts
        }
        self._lock_buf: deque[tuple[int, Any]] = deque(maxlen=lim.ring_size)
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
        self._seq = (
            {OBSERVATION: SeqTracker(self._obs_max_ns)}
            | {p: SeqTracker(int(self.wire.parts[p] * 1e6)) for p in self.parts}
            | {c: SeqTracker(self._cmd_max_ns[c]) for c in self.controllers}
            | ({LOCK: SeqTracker(max(self._lock_max_ns, 1_000_000_000))}
               if self._lock_key else {})
        )
        self._obs: ObservationLike | None = None
        self._obs_rx = 0
        self._cmd: dict[str, tuple[int, InboundLike]] = {}
        self._part: dict[str, tuple[int, Any]] = {}  # the latest accepted body of each part
        self._now = 0  # the time of the step in progress [ns since start]
        self._last_obs_step = -(1 << 62)
        self._last_tick = -(1 << 62)
        self.fallback_active = False
        self.out_seq = 0
        self.rejected: Counter[str] = Counter()
        self.last_rejected: dict[str, str] = {}
        self.counts: Counter[str] = Counter()
        self._trigger = ""
        # receive -> output published, inside the bridge [ns]: the last 4096 of each path
        self._took: dict[str, deque[int]] = {
            OBSERVATION: deque(maxlen=4096),
            "command": deque(maxlen=4096),
        }

    # -- offering (any thread) --------------------------------------------------------------
    def _smoothing_access(self) -> tuple[Callable[..., list[float] | None], Callable[..., Any]]:
        """The codec's number access for ``[smoothing]``; a ConfigError when it has none, or
        (a typed output: ROS 2) when a path is not a number field of the output."""
        numbers = getattr(self.codec, "numbers", None)
        with_numbers = getattr(self.codec, "with_numbers", None)
        if not (callable(numbers) and callable(with_numbers)):
            raise ConfigError(f"smoothing.fields: the {self.wire.name} wire format cannot "
                              "read or write a command's numbers")
        if self.wire.name != "json" and numbers(self.codec.fallback, self._smooth.paths) is None:
            raise ConfigError(f"smoothing.fields: {list(self._smooth.paths)} are not all "
                              "number fields of the output message")
        return numbers, with_numbers

    def offer_observation(self, data: Any) -> None:
        self._offer(self._obs_buf, OBSERVATION, data)

    def offer_command(self, controller: str, data: Any) -> None:
        buf = self._cmd_buf.get(controller)
        if buf is None:
            self.offer_unknown(f"controller {controller!r}")
            return
        self._offer(buf, controller, data)

    def offer_part(self, name: str, data: Any) -> None:
        """An observation part (a name of ``wire.parts``)."""
        buf = self._part_buf.get(name)
        if buf is None:
            self.offer_unknown(f"part {name!r}")
            return
        self._offer(buf, name, data)

    def offer_lock(self, data: Any) -> None:
        """A message on the lock key (rta.lock v1)."""
        self._offer(self._lock_buf, LOCK, data)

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
        self.offer_rejected(
            name, "oversized", f"{size} bytes > {self.cfg.limits.max_payload_bytes}"
        )

    def offer_rejected(self, name: str, reason: str, detail: str) -> None:
        """A message the transport rejected before offering it (its size, its key's type
        or type hash): counted as ``<kind>:<reason>`` like the decoders' rejections."""
        with self._buf_lock:
            self.oversized[f"{self._kind(name)}:{reason}"] += 1
            self.last_oversized[name] = f"{reason}: {detail}"[:300]

    def _kind(self, name: str) -> str:
        if name in (OBSERVATION, LOCK) or name in self._part_buf:
            return name
        return "command"

    def _offer(self, buf: deque[tuple[int, Any]], name: str, data: Any) -> None:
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
                self._step(now, "tick")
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
                obs: list[tuple[int, Any]] = []
                cmds = []
                parts = []
                locks: list[tuple[int, Any]] = []
                for name in dirty:
                    if name == OBSERVATION:
                        obs = list(self._obs_buf)
                        self._obs_buf.clear()
                    elif name == LOCK:
                        locks = list(self._lock_buf)
                        self._lock_buf.clear()
                    elif name in self._part_buf:
                        b = self._part_buf[name]
                        parts.append((name, list(b)))
                        b.clear()
                    else:
                        b = self._cmd_buf[name]
                        cmds.append((name, list(b)))
                        b.clear()
            if locks:
                # the lock first, over everything: a change of state is a step at once
                before = self.locked()
                for rx, data in locks:
                    self._guard(self._accept_lock, LOCK, rx, data)
                if (self.locked() is None) != (before is None):
                    self._step(self.clock.now_ns(), "lock")
            for c, items in cmds:
                new = sum(self._guard(self._accept_command, c, rx, data) for rx, data in items)
                d = self.decision
                if new and d is not None and d.controller == c:
                    # latest wins: commands that arrived together go out once, the newest
                    self._publish(d, self.clock.now_ns(), "command")
                    self._took["command"].append(self.clock.now_ns() - items[-1][0])
                elif new:
                    self.counts[f"suppressed:{c}"] += new
            # parts before the observations that arrived with them: a step sees the newest
            for p, items in parts:
                for rx, data in items:
                    self._guard(self._accept_part, p, rx, data)
            for rx, data in obs:
                if self._guard(self._accept_observation, OBSERVATION, rx, data):
                    now = self.clock.now_ns()
                    self._last_obs_step = now
                    self._step(now, "observation")
                    self._took[OBSERVATION].append(self.clock.now_ns() - rx)

    def _guard(self, fn: Callable[[str, int, Any], bool], name: str, rx: int, data: Any) -> bool:
        try:
            return fn(name, rx, data)
        except WireError as exc:
            self._reject(name, exc.reason, str(exc))
        except Exception as exc:  # policy: no message ends the process; counted and kept
            reason = getattr(exc, "reason", None)
            if isinstance(exc, ValueError) and isinstance(reason, str) and reason:
                self._reject(name, reason, str(exc))  # a plug-in codec's rejection
                return False
            self._reject(name, "internal-error", f"internal-error: {type(exc).__name__}: {exc}")
            self.errors.append(f"{name}: {type(exc).__name__}: {str(exc)[:200]}")
        return False

    def _reject(self, name: str, reason: str, text: str) -> None:
        self.rejected[f"{self._kind(name)}:{reason}"] += 1
        self.last_rejected[name] = text[:300]

    def _accept_command(self, c: str, rx: int, data: Any) -> bool:
        msg = self.codec.command(c, data)
        tracker = self._seq[c]
        if tracker.admit(msg.session, msg.seq, rx) is Admission.OUT_OF_ORDER:
            raise WireError("out-of-order", f"{c}: seq {msg.seq} after {tracker.snapshot()['seq']}")
        tracker.commit(msg.session, msg.seq, rx)
        prev = self._cmd.get(c)
        if prev is None or prev[0] <= rx:
            self._cmd[c] = (rx, msg)
        return True

    def _accept_lock(self, name: str, rx: int, data: Any) -> bool:
        msg = self._decode_lock(data)
        tracker = self._seq[LOCK]
        if tracker.admit(msg.session, msg.seq, rx) is Admission.OUT_OF_ORDER:
            raise WireError("out-of-order", f"lock: seq {msg.seq} after "
                            f"{tracker.snapshot()['seq']}")
        tracker.commit(msg.session, msg.seq, rx)
        prev = self._lock_state
        if prev is None or prev[0] <= rx:
            self._lock_state = (rx, msg)
        self.counts["lock:locked" if msg.locked else "lock:unlocked"] += 1
        return True

    def locked(self, now: int | None = None) -> str | None:
        """Why the lock holds the safety controller now; None when unlocked (or no lock
        input is configured)."""
        if not self._lock_key:
            return None
        t = self._now if now is None else now
        st = self._lock_state
        if self._lock_max_ns > 0:
            limit = self._lock_max_ns / 1e6
            if st is None:
                return f"lock heartbeat: nothing received on {self._lock_key} yet"
            if t - st[0] > self._lock_max_ns:
                return (f"lock heartbeat: the last message is {(t - st[0]) / 1e6:.0f} ms "
                        f"old (max {limit:g} ms)")
        if st is not None and st[1].locked:
            return f"locked by {st[1].source or 'the lock input'}"
        return None

    def _accept_part(self, p: str, rx: int, data: Any) -> bool:
        msg = self.codec.part(p, data)
        tracker = self._seq[p]
        if tracker.admit(msg.session, msg.seq, rx) is Admission.OUT_OF_ORDER:
            raise WireError("out-of-order", f"{p}: seq {msg.seq} after {tracker.snapshot()['seq']}")
        tracker.commit(msg.session, msg.seq, rx)
        prev = self._part.get(p)
        if prev is None or prev[0] <= rx:
            self._part[p] = (rx, msg.body)
        return True

    def _accept_observation(self, name: str, rx: int, data: Any) -> bool:
        msg = self.codec.observation(data)
        if self._sim is not None:
            rx = self._sim_time(msg)
        tracker = self._seq[OBSERVATION]
        if tracker.admit(msg.session, msg.seq, rx) is Admission.OUT_OF_ORDER:
            raise WireError(
                "out-of-order", f"observation seq {msg.seq} after {tracker.snapshot()['seq']}"
            )
        tracker.commit(msg.session, msg.seq, rx)
        self._obs, self._obs_rx = msg, rx
        return True

    def _sim_time(self, msg: ObservationLike) -> int:
        """Simulation time: the observation's t_s moves the clock (never backwards) and is
        the observation's receive time."""
        t_s = getattr(msg, "t_s", None)
        if t_s is None:
            raise WireError("missing-field", 't_s is required with [clock] source = "observation"')
        if not -9.2e9 < t_s < 9.2e9:  # the clock's signed 64-bit nanoseconds
            raise WireError("out-of-range", f"t_s {t_s!r} is outside the clock's range")
        sim = self._sim
        if sim is None:  # pragma: no cover - only called in simulation time
            raise WireError("internal-error", "not in simulation time")
        ns = round(t_s * 1e9)
        if ns > sim.now_ns():
            sim.set_ns(ns)
        return self.clock.now_ns()

    def command_age_ms(self, c: str, now: int | None = None) -> float | None:
        """Age of controller ``c``'s latest command [ms], None when stale or never received."""
        item = self._cmd.get(c)
        if item is None:
            return None
        age = (self._now if now is None else now) - item[0]
        return age / 1e6 if age <= self._cmd_max_ns[c] else None

    def _step(self, now: int, trigger: str) -> Decision:
        """One step of the adapter loop at ``now``: compose, decide, publish."""
        self._now, self._trigger = now, trigger
        self.counts["steps"] += 1
        return self.step_once(now / 1e9)

    def compose(self, t_s: float) -> Observation | str:
        """The arbiter's observation from the latest accepted observation, parts and
        commands (their ages); why there is none when nothing came yet."""
        now = self._now
        o = self._obs
        if o is None:
            return "no observation received yet"
        if self.parts:
            bodies = {p: body for p, (_, body) in self._part.items()}
            composed = self.codec.compose(o, bodies)
            if isinstance(composed, str):
                return composed  # a part that never came: nothing to decide on
            o = composed
        obs_age = (now - self._obs_rx) / 1e6
        ages = {OBSERVATION: obs_age}
        reported = getattr(o, "input_ages_ms", None)
        if reported:
            for name, age in reported.items():
                ages[name] = age + obs_age  # as old at the vehicle, plus the observation's age
        for p, (rx, _) in self._part.items():
            ages[p] = (now - rx) / 1e6
        for c, (rx, _) in self._cmd.items():
            ages[command_input(c)] = (now - rx) / 1e6
        return Observation(
            t_s, o.speed_mps, o.features, o.monitors, ages, o.segment, o.segment_remaining_m,
            getattr(o, "ego", None), getattr(o, "objects", None),
        )

    def publish(self, decision: Decision) -> None:
        self._publish_decision(decision, self._trigger)
        self._publish(decision, self._now, self._trigger)

    def _publish_decision(self, d: Decision, trigger: str) -> None:
        """The step's decision on ``[keys] decisions`` (when set): who drives, who warms up
        in shadow mode, the control action the actuator applies with the command."""
        if self._decisions is None:
            return
        try:
            act = d.control_action
            o = self._obs
            msg = {
                "v": 1,
                "obs_seq": None if o is None else o.seq,
                "t_s": d.t_s,
                "trigger": trigger,
                "controller": d.controller,
                "shadow": d.shadow,
                "switched": d.switched,
                "switch_kind": None if d.switch_kind is None else d.switch_kind.value,
                "reason": d.reason.value,
                "control_action": None
                if act is None
                else {
                    "speed_cap_mps": act.speed_cap_mps,
                    "decel_request_mps2": act.decel_request_mps2,
                    "brake_mps2": act.brake_mps2,
                    "hold_lane": act.hold_lane,
                },
            }
            self._decisions(json.dumps(msg, separators=(",", ":")).encode())
        except Exception as exc:  # a closed session at shutdown; counted, never raised
            self.counts["publish-failed"] += 1
            self.errors.append(f"decisions: {type(exc).__name__}: {str(exc)[:200]}")

    def _publish(self, d: Decision, now: int, trigger: str) -> None:
        try:
            c = d.controller
            item = self._cmd.get(c)
            fresh = item is not None and now - item[0] <= self._cmd_max_ns[c]
            ctl: str | None
            if self._lock_fallback and self.locked(now) is not None:
                # locked with publish = "fallback": the fallback payload (e.g. a stop)
                fresh = False
                ctl, src, body = None, None, self.codec.fallback
            elif item is not None and fresh:
                cmd = item[1]
                ctl, src, body = c, cmd.seq, cmd.body
            else:
                # the controller in charge has no fresh command (the safety controller's are
                # stale, or nothing came yet): the configured fallback, never an old command
                ctl, src, body = None, None, self.codec.fallback
            raw = None
            if self._smooth.enabled:
                body, raw = self._smoothed(d, ctl, body, now)
            o = self._obs
            args = (ctl, self.out_seq + 1, src, None if o is None else o.seq, time.time_ns(),
                    now / 1e9, body, trigger, d.reason.value)
            # the raw command beside the smoothed one, where the wire format can carry it
            payload = self.codec.output(*args) if raw is None else self.codec.output(
                *args, raw=raw)
            self._output(payload)
        except Exception as exc:  # e.g. a closed session at shutdown; counted, never raised
            self.counts["publish-failed"] += 1
            self.errors.append(f"publish: {type(exc).__name__}: {str(exc)[:200]}")
            return
        self.out_seq += 1
        self.fallback_active = not fresh
        self.counts["outputs"] += 1
        self.counts["fallback" if not fresh else f"forwarded:{c}"] += 1

    def _smoothed(self, d: Decision, ctl: str | None, body: Any, now: int) -> tuple[Any, Any]:
        """``[smoothing]``: the body to forward and the raw one (None when unchanged). A
        change of the controller whose command goes out starts a smoothing from the last
        output's numbers (docs/bridge.md, "Smoothing"); the fallback and emergency switches
        go out raw."""
        sm, t = self._smooth, now / 1e9
        act = d.control_action
        # an emergency action (the envelope's braking) and the lock (an e-stop) go out raw
        emergency = (act is not None and act.emergency) or self.locked(now) is not None
        prev, self._out_ctl = self._out_ctl, ctl
        if ctl is None:  # the fallback: never smoothed, and nothing to smooth from after it
            sm.stop()
            sm.last_out = None
            return body, None
        if emergency:
            sm.stop()
        elif ctl != prev:
            reverse = prev is not None and self.controllers.index(ctl) < self.controllers.index(
                prev)
            if sm.wants(reverse, emergency) and sm.start(ctl, t):
                self.counts["smoothing:started"] += 1
            else:
                sm.stop()
        nums = self._numbers(body, sm.paths)
        if nums is None:  # the command lacks a named number: raw, and nothing to start from
            self.counts["smoothing:missing-field"] += 1
            sm.stop()
            sm.last_out = None
            return body, None
        out = sm.step(nums, t) if sm.target == ctl else None
        if out is None:
            sm.stop()
            sm.last_out = nums
            return body, None
        sm.last_out = out
        self.counts["smoothed"] += 1
        return self._with_numbers(body, sm.paths, out), body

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
            part_age = {p: (now - rx) / 1e6 for p, (rx, _) in self._part.items()}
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
                "parts_age_ms": part_age,
                "wire": self.wire.name,
                "rejected": rejected,
                "last_rejected": last_rejected,
                "out_of_order": {
                    k: t.counts[Admission.OUT_OF_ORDER.value] for k, t in self._seq.items()
                },
                "sequence": {k: t.snapshot() for k, t in self._seq.items()},
                "dropped": dropped,
                "unknown_keys": unknown,
                "counts": dict(self.counts),
                "faults": dict(self.arbiter.fault_counts),
                "errors": list(self.errors),
                "processing_us": {},
                "uptime_s": now / 1e9,
            }
            if self._lock_key:
                ls = self._lock_state
                why = self.locked(now)
                st["lock"] = {
                    "key": self._lock_key,
                    "locked": why is not None,
                    "why": why,
                    "source": None if ls is None else ls[1].source,
                    "age_ms": None if ls is None else (now - ls[0]) / 1e6,
                }
        # sorted outside the lock: the hot path does not wait for the status
        st["processing_us"] = {k: _percentiles_us(sorted(v)) for k, v in took.items()}
        return st


def _no_numbers(*args: Any) -> None:
    return None


def _nothing() -> None:
    return None


def _percentiles_us(sorted_ns: list[int]) -> dict[str, float | int | None]:
    n = len(sorted_ns)
    if not n:
        return {"n": 0, "p50": None, "p99": None, "max": None}

    def q(p: float) -> float:
        return round(sorted_ns[min(n - 1, int(p * n))] / 1e3, 1)

    return {"n": n, "p50": q(0.5), "p99": q(0.99), "max": round(sorted_ns[-1] / 1e3, 1)}
