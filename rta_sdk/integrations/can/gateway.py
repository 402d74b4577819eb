"""Live CAN adapter: observations from an input bus, the arbiter in the loop, and a gateway
that re-transmits only the command frames of the controller whose commands are to be
forwarded now (``Decision.controller``). Every other controller's command frame is suppressed
and counted; a command frame older than ``max_command_age_ms`` when it would be sent is
dropped and counted. A controller in charge whose command frames stop (none within
``max_command_age_ms``) is stale: the ``active_commands`` monitor turns CRITICAL and the
arbiter switches forward.

One owner per bus. Received frames go through a bounded queue (latest frames win when it is
full, and the overflow is counted). Use as a context manager; works with any python-can
interface (the tests use ``virtual`` and ``udp_multicast``).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import Counter, deque
from types import TracebackType
from typing import Any

from rta_sdk import Arbiter, Decision
from rta_sdk.types import Assessment, Verdict

from .decode import FrameDecoder, ObservationBuilder
from .mapping import SignalMap


class CanGateway:
    def __init__(
        self,
        smap: SignalMap,
        db: Any | None,
        arbiter: Arbiter,
        bus_in: Any,
        bus_out: Any,
        *,
        max_command_age_ms: float = 100.0,
        queue_size: int = 4096,
    ) -> None:
        import can

        self.map = smap
        self.arbiter = arbiter
        self.bus_in, self.bus_out = bus_in, bus_out
        self._cmd = {i: c.controller for c in smap.commands for i in c.ids}
        self.decoder = FrameDecoder(smap, db, self._cmd)
        self.builder = ObservationBuilder(smap, self.decoder)
        self.max_cmd_age_s = max_command_age_ms / 1e3
        self._q: deque[Any] = deque(maxlen=queue_size)
        self._lock = threading.Lock()
        self._last_cmd: dict[str, float] = {}
        self.counts: Counter[str] = Counter()
        self.decision: Decision | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        self._notifier = can.Notifier(bus_in, [self._on_frame], timeout=0.05)

    def _on_frame(self, msg: Any) -> None:
        with self._lock:
            if len(self._q) == self._q.maxlen:
                self.counts["queue-overflow"] += 1
            self._q.append((time.monotonic(), msg))

    def now(self) -> float:
        return time.monotonic() - self._t0

    def poll(self) -> Decision:
        """Process queued frames, step the arbiter once, forward allowed commands."""
        with self._lock:
            items = list(self._q)
            self._q.clear()
        cmds = []
        for rx, msg in items:
            t = rx - self._t0
            if msg.arbitration_id in self._cmd:
                cmds.append((rx, msg))
            self.decoder.feed(t, msg.arbitration_id, bytes(msg.data), bool(msg.is_error_frame))
        now = time.monotonic()
        for rx, msg in cmds:
            self._last_cmd[self._cmd[msg.arbitration_id]] = rx
        obs = self.builder.observation(self.now())
        # the controller in charge (and one warming up to take over) must be sending its
        # command frames: a silent one is stale, and forces the forward switch
        prev = self.decision
        need = {self.arbiter.active} | (
            {prev.shadow} if prev is not None and prev.shadow else set()
        )
        fresh = all(now - self._last_cmd.get(c, -1e9) <= self.max_cmd_age_s for c in need)
        mons = dict(obs.monitors)
        mons["active_commands"] = Assessment(
            Verdict.OK if fresh else Verdict.CRITICAL,
            0.0,
            "command frames fresh" if fresh else f"no fresh command frames from {sorted(need)}",
        )
        d = self.arbiter.step(dataclasses.replace(obs, monitors=mons))
        self.decision = d
        for rx, msg in cmds:
            owner = self._cmd[msg.arbitration_id]
            if owner != d.controller:
                self.counts[f"suppressed:{owner}"] += 1
            elif now - rx > self.max_cmd_age_s:
                self.counts["stale-command"] += 1
            else:
                self.bus_out.send(msg)
                self.counts[f"forwarded:{owner}"] += 1
        return d

    def run(self, rate_hz: float | None = None) -> None:
        """Poll at ``rate_hz`` (default: the map's step rate) in a thread until closed."""
        period = 1.0 / (rate_hz or self.map.step.rate_hz)

        def loop() -> None:
            nxt = time.monotonic()
            while not self._stop.is_set():
                self.poll()
                nxt += period
                self._stop.wait(max(0.0, nxt - time.monotonic()))

        self._thread = threading.Thread(target=loop, name="rta-can-gateway", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._notifier.stop()
        self.arbiter.close()

    def __enter__(self) -> CanGateway:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
