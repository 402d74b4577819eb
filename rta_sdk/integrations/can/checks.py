"""Frame integrity checks: a registry of checksum algorithms, selected by name in the signal map.

Built in (the algorithms of opendbc's ``can/common.cc``, re-implemented here):

- ``toyota``: the last byte is ``(sum of the other bytes + length + the id's bytes) & 0xFF``;
- ``honda``: the low nibble of the last byte is ``(8 - (sum of the nibbles of the id and of
  the payload, the checksum nibble left out)) & 0xF``, plus 3 for an extended (29-bit) id.

Plug-ins: a callable ``(frame_id, data) -> bool`` registered under the entry-point group
``rta_sdk.can_checksums`` (the name is the map's ``checksum = "..."``), found lazily.

Counters are not a per-brand algorithm: a message's rolling counter is a DBC signal (Honda's
2-bit ``COUNTER`` in bits 4-5 of the last byte, Toyota's 4-bit ones), named by the map's
``counter = "COUNTER"``. :class:`CounterCheck` applies one rule to every such counter.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata

from rta_sdk import ConfigError

ChecksumFn = Callable[[int, bytes], bool]
ENTRY_POINT_GROUP = "rta_sdk.can_checksums"


def toyota_checksum(frame_id: int, data: bytes) -> int:
    """opendbc's Toyota checksum of ``data`` (its last byte is where it is carried)."""
    s = len(data) + sum(data[:-1])
    a = frame_id
    while a:
        s += a & 0xFF
        a >>= 8
    return s & 0xFF


_NIBBLES = bytes((b & 0xF) + (b >> 4) for b in range(256))  # a byte's two nibbles, summed


def honda_checksum(frame_id: int, data: bytes) -> int:
    """opendbc's Honda checksum of ``data`` (carried in the low nibble of its last byte)."""
    s = 0
    a = frame_id
    while a:
        s += a & 0xF
        a >>= 4
    if data:
        # every nibble of the payload but the checksum nibble itself (the last one)
        s += sum(data[:-1].translate(_NIBBLES)) + (data[-1] >> 4)
    s = 8 - s
    if frame_id > 0x7FF:
        s += 3
    return s & 0xF


def _toyota_ok(frame_id: int, data: bytes) -> bool:
    return bool(data) and toyota_checksum(frame_id, data) == data[-1]


def _honda_ok(frame_id: int, data: bytes) -> bool:
    return bool(data) and honda_checksum(frame_id, data) == data[-1] & 0xF


BUILTIN: dict[str, ChecksumFn] = {"toyota": _toyota_ok, "honda": _honda_ok}


def checksum_names() -> list[str]:
    """Every name the map may use: ``none``, the built-ins, then the installed plug-ins."""
    eps = sorted(ep.name for ep in metadata.entry_points(group=ENTRY_POINT_GROUP))
    return ["none", *sorted(BUILTIN), *[n for n in eps if n not in BUILTIN]]


def checksum(name: str) -> ChecksumFn | None:
    """The check named ``name`` (``None`` for ``none``); an unknown name lists the allowed."""
    if name == "none":
        return None
    fn = BUILTIN.get(name)
    if fn is not None:
        return fn
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            obj = ep.load()
            if not callable(obj):
                raise ConfigError(f"checksum {name!r}: entry point {ep.value} is not callable")
            return obj  # type: ignore[no-any-return]
    raise ConfigError(f"checksum: unknown algorithm {name!r}; allowed names: {checksum_names()}")


@dataclass(slots=True)
class CounterCheck:
    """One message's rolling counter (``modulus`` values, e.g. 4 for Honda's 2 bits).

    A counter equal to the previous frame's means a sender that repeats a frame (frozen,
    or a replay attack): the frame is rejected. A counter that skips values means lost
    frames: the frame is accepted (its data are valid) and the jump is counted. After a
    silence of more than ``reset_after_s`` (no frame at all: the message's signals went
    stale) the counter starts afresh: any value is accepted.
    """

    modulus: int
    reset_after_s: float = float("inf")
    last: int | None = None
    last_t: float = float("-inf")
    jumps: int = 0

    def accept(self, value: int, t: float = 0.0) -> bool:
        last, last_t = self.last, self.last_t
        self.last, self.last_t = value, t
        if last is None or t - last_t > self.reset_after_s:
            return True
        if value == last:
            return False
        if (value - last) % self.modulus != 1:
            self.jumps += 1
        return True
