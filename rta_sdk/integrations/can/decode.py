"""Frame decoding: the signal map applied to CAN frames, with checks and freshness."""

from __future__ import annotations

import math
import statistics
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from rta_sdk import ConfigError, Observation, av_schema
from rta_sdk.types import Assessment, Verdict

from .mapping import SignalConfig, SignalMap


def toyota_checksum(frame_id: int, data: bytes) -> int:
    """opendbc's Toyota checksum: (sum of the other bytes + length + id bytes) & 0xFF."""
    return (sum(data[:-1]) + len(data) + (frame_id & 0xFF) + ((frame_id >> 8) & 0xFF)) & 0xFF


@dataclass(slots=True)
class Stats:
    frames: int = 0
    decoded: int = 0
    unknown_ids: Counter[int] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    errors: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "decoded": self.decoded,
            "rejected": dict(self.rejected),
            "unknown_ids": {f"0x{k:X}": v for k, v in sorted(self.unknown_ids.items())},
            "unknown_frames": sum(self.unknown_ids.values()),
        }


@dataclass(frozen=True, slots=True)
class _Source:
    cfg: SignalConfig
    dbc_message: Any  # cantools Message or None (raw layout)


class FrameDecoder:
    """Decodes mapped frames into named values with timestamps; counts the rest."""

    def __init__(
        self, smap: SignalMap, db: Any | None, command_ids: Mapping[int, str] | None = None
    ) -> None:
        self.map = smap
        self.stats = Stats()
        self._by_id: dict[int, list[_Source]] = {}
        self._commands = dict(command_ids or {})
        problems = []
        for s in smap.signals:
            if s.message:
                if db is None:
                    problems.append(f"signal {s.name!r}: needs a DBC for message {s.message!r}")
                    continue
                try:
                    msg = db.get_message_by_name(s.message)
                except KeyError:
                    problems.append(f"signal {s.name!r}: message {s.message!r} is not in the DBC")
                    continue
                if s.signal not in [sg.name for sg in msg.signals]:
                    problems.append(
                        f"signal {s.name!r}: {s.message!r} has no signal {s.signal!r}; "
                        f"allowed: {[sg.name for sg in msg.signals]}"
                    )
                    continue
                self._by_id.setdefault(msg.frame_id, []).append(_Source(s, msg))
            else:
                self._by_id.setdefault(s.id, []).append(_Source(s, None))
        if problems:
            raise ConfigError(problems)
        self.values: dict[str, tuple[float, float]] = {}  # name -> (value in SI, t)
        self._counters: dict[tuple[int, str], int] = {}

    @property
    def mapped_ids(self) -> set[int]:
        return set(self._by_id)

    def feed(self, t: float, frame_id: int, data: bytes, is_error: bool = False) -> bool:
        """Decode one frame. Returns True when it updated a mapped value."""
        st = self.stats
        st.frames += 1
        if is_error:
            st.rejected["error-frame"] += 1
            return False
        sources = self._by_id.get(frame_id)
        if sources is None:
            if frame_id not in self._commands:
                st.unknown_ids[frame_id] += 1
            return False
        updated = False
        decoded: dict[str, Any] | None = None
        for src in sources:
            c = src.cfg
            if c.checksum == "toyota" and (not data or toyota_checksum(frame_id, data) != data[-1]):
                st.rejected["checksum"] += 1
                return False
            try:
                if src.dbc_message is not None:
                    if decoded is None:
                        decoded = src.dbc_message.decode(data, decode_choices=False)
                    raw = float(decoded[c.signal])
                    if c.counter:
                        cnt = int(decoded[c.counter])
                        key = (frame_id, c.counter)
                        last = self._counters.get(key)
                        self._counters[key] = cnt
                        if last is not None and cnt == last:
                            st.rejected["counter"] += 1
                            return False
                    value = raw * c.unit_factor
                else:
                    if len(data) < c.start_byte + c.length:
                        st.rejected["short-frame"] += 1
                        return False
                    r = int.from_bytes(
                        data[c.start_byte : c.start_byte + c.length], c.byteorder, signed=c.signed
                    )
                    value = (r * c.factor + c.offset) * c.unit_factor
            except Exception as exc:  # malformed payload: reject, count, go on
                st.rejected["decode-error"] += 1
                if len(st.errors) < 20:
                    st.errors.append(f"t={t:.6f} id=0x{frame_id:X}: {exc}")
                return False
            if not math.isfinite(value):
                st.rejected["non-finite"] += 1
                return False
            self.values[c.name] = (value, t)
            updated = True
        if updated:
            st.decoded += 1
        return updated

    def ages_ms(self, t: float) -> dict[str, float]:
        return {n: (t - ts) * 1e3 for n, (_, ts) in self.values.items()}


class ObservationBuilder:
    """Turns the decoder's latest values into arbiter observations at the step rate.

    Speed sources (role ``speed``) are fused by the Kalman speed check when filterpy is
    installed (its verdict becomes the ``speed_sensors`` monitor), else by the median of the
    fresh sources.
    """

    def __init__(self, smap: SignalMap, decoder: FrameDecoder, use_kalman: bool = True) -> None:
        self.map = smap
        self.dec = decoder
        self.speed_sources = [s.name for s in smap.signals if s.role == "speed"]
        self._feature_sig = [s for s in smap.signals if s.role in ("feature", "failure")]
        self._max_age = {s.name: s.max_age_ms for s in smap.signals}
        self._kalman = None
        if use_kalman and self.speed_sources:
            try:
                from rta_sdk.monitors.kalman import SpeedEstimator

                self._kalman = SpeedEstimator(self.speed_sources)
            except ImportError:
                self._kalman = None
        schema = av_schema()
        self._defaults = {f.name: float(max(f.low, min(f.high, 0.0))) for f in schema.features}
        self._defaults.update(smap.features)
        self._last_fed: dict[str, float] = {}

    def observation(self, t: float) -> Observation:
        vals = self.dec.values
        ages = self.dec.ages_ms(t)
        feats = dict(self._defaults)
        for s in self._feature_sig:
            if s.name in vals:
                feats[s.feature] = vals[s.name][0]
        fresh = {
            n: vals[n][0] for n in self.speed_sources if n in vals and ages[n] <= self._max_age[n]
        }
        monitors: dict[str, Assessment | Verdict | str] = {}
        if self._kalman is not None:
            new = {n: v for n, v in fresh.items() if vals[n][1] != self._last_fed.get(n)}
            for n in new:
                self._last_fed[n] = vals[n][1]
            a = self._kalman.assess({"t_s": t, "speeds": new}, t)
            monitors["speed_sensors"] = a
            speed = max(self._kalman.speed_mps, 0.0)
        else:
            speed = max(statistics.median(fresh.values()), 0.0) if fresh else 0.0
        return Observation(
            t_s=t,
            speed_mps=speed,
            features=feats,
            monitors=monitors,
            input_ages_ms=ages,
        )
