"""Wire format v1 (JSON, zenoh encoding application/json). Schemas in docs/bridge.md.

Chosen by measurement (benchmarks/bench_wire.py): an observation is 354 bytes of JSON,
6.7 us to encode and 9.7 us to decode in Python, 1 % of the 1 ms bridge budget; zenoh's
own serializer is faster (1-2 us, 89 bytes) but positional and typed, so every client would
need zenoh-ext and a schema in code. JSON is self-describing, versioned by a field, and
writable from any language.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

VERSION = 1


class WireError(ValueError):
    """A rejected message; ``reason`` is the counter it increments in the status."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Command:
    controller: str
    seq: int
    stamp_ns: int
    command: dict[str, Any]


def _finite_tree(x: Any, where: str) -> None:
    if isinstance(x, float) and not math.isfinite(x):
        raise WireError("nan", f"{where} is not finite")
    if isinstance(x, dict):
        for k, v in x.items():
            _finite_tree(v, f"{where}.{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            _finite_tree(v, f"{where}[{i}]")


def _load(payload: bytes, max_bytes: int) -> dict[str, Any]:
    if len(payload) > max_bytes:
        raise WireError("oversized", f"{len(payload)} bytes > {max_bytes}")
    try:
        obj = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WireError("malformed", str(exc)) from None
    if not isinstance(obj, dict):
        raise WireError("malformed", "not a JSON object")
    v = obj.get("v")
    if v != VERSION:
        raise WireError("unknown-version", f"v = {v!r}; this bridge speaks v{VERSION}")
    _finite_tree(obj, "message")
    return obj


def _int(obj: dict[str, Any], key: str) -> int:
    x = obj.get(key)
    if isinstance(x, bool) or not isinstance(x, int) or x < 0:
        raise WireError("wrong-type", f"{key} must be a non-negative integer")
    return x


def parse_observation(payload: bytes, max_bytes: int) -> tuple[int, dict[str, Any]]:
    """(seq, the observation mapping for rta_sdk.Observation.from_mapping)."""
    obj = _load(payload, max_bytes)
    seq = _int(obj, "seq")
    _int(obj, "stamp_ns")
    obs: dict[str, Any] = {
        k: obj[k]
        for k in ("t_s", "speed_mps", "features", "monitors", "segment", "segment_remaining_m")
        if k in obj
    }
    for k in ("t_s", "speed_mps"):
        if isinstance(obs.get(k), bool) or not isinstance(obs.get(k), (int, float)):
            raise WireError("wrong-type", f"{k} must be a number")
    if not isinstance(obs.get("features"), dict):
        raise WireError("wrong-type", "features must be an object")
    return seq, obs


def parse_command(payload: bytes, max_bytes: int, controller: str) -> Command:
    obj = _load(payload, max_bytes)
    if obj.get("controller") != controller:
        raise WireError(
            "wrong-controller", f"controller {obj.get('controller')!r} on the key of {controller!r}"
        )
    cmd = obj.get("command")
    if not isinstance(cmd, dict):
        raise WireError("wrong-type", "command must be an object")
    return Command(controller, _int(obj, "seq"), _int(obj, "stamp_ns"), cmd)


def encode(obj: dict[str, Any]) -> bytes:
    return json.dumps({"v": VERSION, **obj}, separators=(",", ":"), allow_nan=False).encode()
