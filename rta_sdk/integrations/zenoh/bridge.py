"""The bridge daemon: Zenoh in, the real arbiter, Zenoh out.

Threads: Zenoh delivers samples on its own threads into bounded, latest-wins buffers (one per
input key); one worker thread owns the arbiter and does everything else, so the arbiter is
never shared. The worker wakes on every input and at ``limits.rate_hz``.

Forwarding rules (docs/bridge.md): the output only ever carries the command of the controller
the arbiter names in ``Decision.controller`` (during a handover: still the outgoing one); a
command older than ``command_max_age_ms`` is never forwarded; a missing or stale observation,
or stale commands of the controller in charge, fail closed to the safety controller; if the
safety controller's own commands are stale the configured fallback is published instead and
the status says so.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any

from rta_sdk import Arbiter, Decision, RtaConfig, RtaError, load_config
from rta_sdk.config import InputConfig
from rta_sdk.records import RecordWriter

from .config import BridgeConfig
from .wire import Command, WireError, encode, parse_command, parse_observation


class BridgeError(RtaError):
    """The bridge cannot start (cannot listen, cannot connect, bad zenoh config)."""


class _Publish:
    """A file-like sink that publishes each decision record line on a key, and also writes
    it to a file when one is given."""

    def __init__(self, pub: Any, file: Any | None = None) -> None:
        self._pub = pub
        self._file = file

    def write(self, text: str) -> int:
        for line in text.splitlines():
            if line:
                self._pub.put(line.encode())
        if self._file is not None:
            self._file.write(text)
        return len(text)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()


def zenoh_config(cfg: BridgeConfig) -> Any:
    import zenoh

    z = cfg.zenoh
    try:
        if z.config_file:
            p = Path(z.config_file)
            p = p if p.is_absolute() else Path(cfg.base_dir) / p
            # ${CONFIG_DIR} in the JSON5 file stands for its own folder (certificates,
            # credential dictionaries next to it)
            text = p.read_text(encoding="utf-8").replace("${CONFIG_DIR}", str(p.parent.resolve()))
            c = zenoh.Config.from_json5(text)
        else:
            c = zenoh.Config()
        c.insert_json5("mode", json.dumps(z.mode))
        c.insert_json5("scouting/multicast/enabled", json.dumps(z.multicast_scouting))
        if z.listen:
            c.insert_json5("listen/endpoints", json.dumps(z.listen))
        if z.connect:
            c.insert_json5("connect/endpoints", json.dumps(z.connect))
    except Exception as exc:
        raise BridgeError(f"zenoh configuration rejected: {exc}") from exc
    return c


class Bridge:
    def __init__(self, cfg: BridgeConfig, arbiter_cfg: RtaConfig | None = None) -> None:
        self.cfg = cfg
        base = arbiter_cfg
        if base is None:
            if cfg.arbiter.config:
                p = Path(cfg.arbiter.config)
                base = load_config(p if p.is_absolute() else Path(cfg.base_dir) / p)
            else:
                base = load_config()
        import dataclasses

        lim = cfg.limits
        inputs = [
            InputConfig("observation", lim.observation_max_age_ms, True),
        ]
        self.arbiter_cfg = dataclasses.replace(
            base, monitors=dataclasses.replace(base.monitors, inputs=inputs)
        )
        self.controllers = [c.id for c in self.arbiter_cfg.controllers]
        self.safety = self.controllers[-1]
        self.rejected: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._obs_buf: deque[tuple[float, bytes]] = deque(maxlen=lim.ring_size)
        self._cmd_buf: dict[str, deque[tuple[float, bytes]]] = {
            c: deque(maxlen=lim.ring_size) for c in self.controllers
        }
        self._wake = threading.Event()
        self.stop = threading.Event()
        self._latest_cmd: dict[str, tuple[float, Command]] = {}
        self._last_cmd_seq: dict[str, int] = {}
        self._obs: dict[str, Any] | None = None
        self._obs_rx = 0.0
        self._obs_seq = -1
        self._out_seq = 0
        self.decision: Decision | None = None
        self.fallback_active = False
        self._t0 = time.monotonic()
        self._session: Any = None
        self._entities: list[Any] = []
        self.arbiter: Arbiter | None = None
        self._file: Any = None
        self.started_ns = time.time_ns()

    # -- zenoh side --------------------------------------------------------------------
    def open(self) -> None:
        import zenoh

        k = self.cfg.keys
        try:
            self._session = zenoh.open(zenoh_config(self.cfg))
        except BridgeError:
            raise
        except Exception as exc:
            z = self.cfg.zenoh
            where = f"listen on {z.listen}" if z.listen else ""
            if z.connect:
                where += f" connect to {z.connect}"
            raise BridgeError(f"cannot open the zenoh session ({where.strip()}): {exc}") from exc
        s = self._session
        lim = self.cfg.limits

        def on_obs(sample: Any) -> None:
            data = sample.payload.to_bytes()
            with self._lock:
                self._obs_buf.append((time.monotonic(), data))
            self._wake.set()

        self._entities.append(s.declare_subscriber(k.observation, on_obs))
        for c in self.controllers:

            def on_cmd(sample: Any, c: str = c) -> None:
                data = sample.payload.to_bytes()
                with self._lock:
                    self._cmd_buf[c].append((time.monotonic(), data))
                self._wake.set()

            self._entities.append(s.declare_subscriber(f"{k.command_prefix}/{c}/command", on_cmd))
        self._out = s.declare_publisher(
            k.output,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._status_pub = s.declare_publisher(k.status, encoding=zenoh.Encoding.APPLICATION_JSON)
        rec_pub = s.declare_publisher(k.records, encoding=zenoh.Encoding.APPLICATION_JSON)
        self._entities += [self._out, self._status_pub, rec_pub]
        self._entities.append(s.declare_queryable(k.status, self._on_query))
        self._token = s.liveliness().declare_token(k.liveliness)
        if self.cfg.arbiter.records_path:
            try:
                self._file = open(self.cfg.arbiter.records_path, "a", encoding="utf-8")
            except OSError as exc:
                raise BridgeError(f"{self.cfg.arbiter.records_path}: cannot open ({exc})") from exc
        records = RecordWriter(_Publish(rec_pub, self._file))  # type: ignore[arg-type]
        self.arbiter = Arbiter(self.arbiter_cfg, records=records)
        _ = lim

    def _on_query(self, query: Any) -> None:
        query.reply(self.cfg.keys.status, json.dumps(self.status()).encode())

    def status(self) -> dict[str, Any]:
        d = self.decision
        now = time.monotonic()
        return {
            "v": 1,
            "controller": d.controller if d else None,
            "forward": d.controller if d else None,
            "reason": d.reason.value if d else None,
            "switches": d.switches if d else 0,
            "fallback_active": self.fallback_active,
            "observation_age_ms": (now - self._obs_rx) * 1e3 if self._obs is not None else None,
            "command_age_ms": {c: (now - rx) * 1e3 for c, (rx, _) in self._latest_cmd.items()},
            "rejected": dict(self.rejected),
            "counts": dict(self.counts),
            "faults": dict(self.arbiter.fault_counts) if self.arbiter else {},
            "uptime_s": now - self._t0,
        }

    # -- the worker --------------------------------------------------------------------
    def _drain(self) -> tuple[bool, list[str]]:
        lim = self.cfg.limits
        with self._lock:
            obs = list(self._obs_buf)
            self._obs_buf.clear()
            cmds = {c: list(b) for c, b in self._cmd_buf.items() if b}
            for b in self._cmd_buf.values():
                b.clear()
        new_obs = False
        for rx, data in obs:
            try:
                seq, o = parse_observation(data, lim.max_payload_bytes)
            except WireError as exc:
                self.rejected[f"observation:{exc.reason}"] += 1
                continue
            if seq <= self._obs_seq:
                self.rejected["observation:out-of-order"] += 1
                continue
            self._obs_seq, self._obs, self._obs_rx, new_obs = seq, o, rx, True
        new_cmd = []
        for c, items in cmds.items():
            for rx, data in items:
                try:
                    cmd = parse_command(data, lim.max_payload_bytes, c)
                except WireError as exc:
                    self.rejected[f"command:{exc.reason}"] += 1
                    continue
                if cmd.seq <= self._last_cmd_seq.get(c, -1):
                    self.rejected["command:out-of-order"] += 1
                    continue
                self._last_cmd_seq[c] = cmd.seq
                self._latest_cmd[c] = (rx, cmd)
                new_cmd.append(c)
        return new_obs, new_cmd

    def _fresh_cmd(self, c: str, now: float) -> Command | None:
        item = self._latest_cmd.get(c)
        if item is None or (now - item[0]) * 1e3 > self.cfg.limits.command_max_age_ms:
            return None
        return item[1]

    def _step(self, now: float) -> Decision:
        arb = self.arbiter
        assert arb is not None  # opened before the worker runs
        if self._obs is None:
            return arb.step({"t_s": now - self._t0})  # nothing received: fail closed
        o = dict(self._obs)
        age_s = now - self._obs_rx
        # the arbiter runs on the bridge's monotonic clock: mixing the vehicle's clock with
        # receive times could make time go backwards under transport jitter
        o["t_s"] = now - self._t0
        o["input_ages_ms"] = {"observation": age_s * 1e3}
        mons = dict(o.get("monitors") or {})
        # the controller in charge, and one warming up to take over, must be publishing:
        # stale commands of either force the forward switch (and abort the handover)
        d = self.decision
        need = {arb.active} | ({d.shadow} if d is not None and d.shadow else set())
        ok = all(self._fresh_cmd(c, now) is not None for c in need)
        mons["active_commands"] = "OK" if ok else "CRITICAL"
        o["monitors"] = mons
        return arb.step(o)

    def _publish(self, d: Decision, now: float, trigger: str) -> None:
        cmd = self._fresh_cmd(d.controller, now)
        if cmd is None:
            if d.controller == self.safety:
                self.fallback_active = True
                self._out_seq += 1
                self._out.put(
                    encode(
                        {
                            "controller": None,
                            "seq": self._out_seq,
                            "stamp_ns": time.time_ns(),
                            "fallback": True,
                            "command": json.loads(self.cfg.fallback.payload),
                            "trigger": trigger,
                            "reason": d.reason.value,
                        }
                    )
                )
                self.counts["fallback"] += 1
            else:
                self.counts["no-fresh-command"] += 1
            return
        self.fallback_active = False
        self._out_seq += 1
        self._out.put(
            encode(
                {
                    "controller": cmd.controller,
                    "seq": self._out_seq,
                    "source_seq": cmd.seq,
                    "stamp_ns": time.time_ns(),
                    "fallback": False,
                    "command": cmd.command,
                    "trigger": trigger,
                    "reason": d.reason.value,
                }
            )
        )
        self.counts[f"forwarded:{cmd.controller}"] += 1

    def run(self) -> None:
        lim = self.cfg.limits
        period = 1.0 / lim.rate_hz
        status_period = 1.0 / lim.status_hz
        next_tick = time.monotonic()
        next_status = next_tick
        while not self.stop.is_set():
            self._wake.wait(timeout=max(0.0, next_tick - time.monotonic()))
            self._wake.clear()
            new_obs, new_cmd = self._drain()
            now = time.monotonic()
            tick = now >= next_tick
            if new_obs or tick or self.decision is None:
                prev = self.decision.controller if self.decision else None
                self.decision = self._step(now)
                if new_obs or self.decision.controller != prev or tick:
                    self._publish(self.decision, now, "observation" if new_obs else "tick")
            elif self.decision is not None and self.decision.controller in new_cmd:
                self._publish(self.decision, now, "command")
            for c in new_cmd:
                if self.decision is not None and c != self.decision.controller:
                    self.counts[f"suppressed:{c}"] += 1
            if tick:
                next_tick = max(next_tick + period, now)
            if now >= next_status:
                self._status_pub.put(json.dumps(self.status()).encode())
                next_status = now + status_period

    def close(self) -> None:
        self.stop.set()
        if self.arbiter is not None:
            self.arbiter.close()
        if self._file is not None:
            self._file.close()
            self._file = None
        try:
            if getattr(self, "_token", None) is not None:
                self._token.undeclare()
            for e in reversed(self._entities):
                e.undeclare()
        finally:
            if self._session is not None:
                self._session.close()
                self._session = None


def run_daemon(cfg: BridgeConfig) -> int:
    b = Bridge(cfg)
    try:
        b.open()
    except BridgeError as exc:
        print(f"rta bridge: {exc}", file=sys.stderr)
        b.close()
        return 2

    def stop(signum: int, frame: Any) -> None:
        b.stop.set()
        b._wake.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    z = cfg.zenoh
    print(
        f"rta bridge: {z.mode} on {z.listen or z.connect}; controllers {b.controllers}; "
        f"output {cfg.keys.output}",
        flush=True,
    )
    try:
        b.run()
    finally:
        b.close()
    print("rta bridge: stopped, records flushed", flush=True)
    return 0
