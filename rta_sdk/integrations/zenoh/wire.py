"""Wire format v1 (JSON, zenoh encoding application/json). Schemas in docs/bridge.md.

Chosen by measurement (benchmarks/bench_wire.py): JSON is self-describing, versioned by a
field and writable from any language; zenoh's own serializer is faster but positional and
typed, so every client would need zenoh-ext and a schema in code.

Every decoder here either returns a fully checked message or raises :class:`WireError`
whose ``reason`` names the status counter it increments. Nothing a payload can contain
(size, nesting depth, number size, encoding, types, values) makes a decoder raise anything
else (the stdlib decoder this replaced died on a 5,000-digit integer, a ``ValueError``, and
on 5,000 nested ``[``, a ``RecursionError``).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from typing import Any, NamedTuple

from rta_sdk import (
    EgoState,
    FeatureKind,
    FeatureSchema,
    MissingExtraError,
    ObservationError,
    RtaError,
    TrackedObject,
    Verdict,
)
from rta_sdk.adapters import InboundObservation, coerce_ego, coerce_objects

try:
    import orjson
except ImportError as exc:  # pragma: no cover - part of the zenoh extra
    raise MissingExtraError("orjson", "zenoh") from exc

VERSION = 1  # of every message the bridge sends, and of what it accepts
# v2: an observation may also carry the ego's kinematics and the tracked objects (``ego``,
# ``objects``); every other message, and a v2 observation without them, is as v1
OBSERVATION_VERSIONS = (1, 2)
KINEMATICS_FIELDS = frozenset({"ego", "objects"})
SEQ_LIMIT = 1 << 63  # seq, stamp_ns: non-negative integers below 2^63 (a signed 64-bit range)
SESSION_MAX_CHARS = 64
MAX_MONITORS = 32
SEGMENT_LIMIT = 1 << 31

OBSERVATION_FIELDS = frozenset(
    {
        "v",
        "seq",
        "stamp_ns",
        "session",
        "t_s",
        "speed_mps",
        "features",
        "monitors",
        "segment",
        "segment_remaining_m",
        "input_ages_ms",
    }
)
OBSERVATION_FIELDS_V2 = OBSERVATION_FIELDS | KINEMATICS_FIELDS
COMMAND_FIELDS = frozenset({"v", "controller", "seq", "stamp_ns", "session", "command"})
LOCK_FIELDS = frozenset({"v", "seq", "stamp_ns", "session", "locked", "source"})
LOCK_SOURCE_MAX_CHARS = 64
_VERDICTS = {v.name: v for v in Verdict}
_FMAX = sys.float_info.max


class WireError(RtaError, ValueError):
    """A rejected message; ``reason`` is the counter it increments in the status."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# a checked observation (the adapters' shared type; the ROS 2 transport decodes into it too)
ObservationMsg = InboundObservation


class CommandMsg(NamedTuple):
    """A checked command. ``command_json`` is the command object re-encoded as compact,
    strict JSON (what the output carries), so the hot path never encodes it again."""

    controller: str
    seq: int
    stamp_ns: int
    session: str | None
    command_json: str


# one JSON encoder for the non-hot-path messages (json.dumps with arguments builds one per call)
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def _load(payload: bytes, max_bytes: int, versions: tuple[int, ...] = (VERSION,)
          ) -> dict[str, Any]:
    if len(payload) > max_bytes:
        raise WireError("oversized", f"{len(payload)} bytes > {max_bytes}")
    try:
        # orjson is strict RFC 8259 (no NaN/Infinity, UTF-8 only, no lone surrogates), bounds
        # nesting at 1024 levels without recursing on the C stack, and is 3x faster than the
        # stdlib here (docs/performance.md)
        obj = orjson.loads(payload)
    except orjson.JSONDecodeError as exc:
        msg = str(exc)
        if "depth limit" in msg:
            raise WireError("too-deep", "nesting deeper than 1024 levels") from None
        if "infinity" in msg:  # 1e999, or an integer of hundreds of digits
            raise WireError("out-of-range", "a number beyond the double range") from None
        raise WireError("malformed", f"not JSON ({_short(msg, 120)})") from None
    except Exception as exc:  # MemoryError and anything else the decoder may raise
        raise WireError("malformed", f"not decodable ({type(exc).__name__})") from None
    if type(obj) is not dict:
        raise WireError("malformed", f"not a JSON object (a JSON {_kind(obj)})")
    v = obj.get("v")
    if type(v) is not int or v not in versions:
        speaks = " and ".join(f"v{x}" for x in versions)
        raise WireError("unknown-version", f"v = {_short(v)}; this bridge speaks {speaks}")
    return obj


def _fields(obj: dict[str, Any], allowed: frozenset[str]) -> None:
    extra = obj.keys() - allowed
    if extra:
        names = ", ".join(sorted(_short(k) for k in extra)[:5])
        raise WireError("unknown-field", f"{names}; allowed: {sorted(allowed)}")


def _count(obj: dict[str, Any], key: str) -> int:
    """seq and stamp_ns: an integer in [0, 2^63)."""
    if key not in obj:
        raise WireError("missing-field", key)
    x = obj[key]
    if type(x) is not int:
        raise WireError("wrong-type", f"{key} must be an integer, got a JSON {_kind(x)}")
    if not 0 <= x < SEQ_LIMIT:
        raise WireError("out-of-range", f"{key} must be in [0, 2^63), got {_short(x)}")
    return x


def _session(s: Any) -> str | None:
    if s is None:
        return None
    if type(s) is str and 0 < len(s) <= SESSION_MAX_CHARS:
        return s
    if type(s) is int and 0 <= s < SEQ_LIMIT:
        return str(s)
    if not isinstance(s, str) or not 0 < len(s) <= SESSION_MAX_CHARS:
        raise WireError(
            "wrong-type",
            f"session must be a string of 1-{SESSION_MAX_CHARS} characters or an integer "
            f"in [0, 2^63), got {_short(s)}",
        )
    return s


def _number(x: Any, where: str) -> float:
    if type(x) is float:
        v = x
    elif type(x) is int:
        try:
            v = float(x)
        except OverflowError:
            raise WireError("out-of-range", f"{where} is too large") from None
    else:
        raise WireError("wrong-type", f"{where} must be a number, got a JSON {_kind(x)}")
    if not math.isfinite(v):
        raise WireError("nan", f"{where} is not finite")
    return v


class ObservationDecoder:
    """Decodes and fully checks observations: everything the arbiter would reject is
    rejected here, so a message is either accepted in full or not at all.

    ``monitors``: the verdict names the vehicle may report (None: any name); ``inputs``:
    the input names whose ages it may report in ``input_ages_ms`` (the arbiter config's
    ``[[monitors.inputs]]``).
    """

    __slots__ = ("_inputs", "_monitors", "_names", "_schema", "_spec", "max_bytes")

    def __init__(
        self,
        schema: FeatureSchema,
        monitors: frozenset[str] | None,
        max_bytes: int,
        inputs: frozenset[str] = frozenset(),
    ) -> None:
        self._inputs = inputs
        self._schema = schema
        # (name, low, high, integer, a bool is allowed): schema.Feature.problem, precompiled
        self._spec = tuple(
            (f.name, f.low, f.high, f.integer, f.kind is FeatureKind.FAILURE)
            for f in schema.features
        )
        self._names = frozenset(f.name for f in schema.features)
        self._monitors = monitors
        self.max_bytes = max_bytes

    def decode(self, payload: bytes) -> ObservationMsg:
        # each check: a fast test of the common case, then the precise error on failure
        obj = _load(payload, self.max_bytes, OBSERVATION_VERSIONS)
        allowed = OBSERVATION_FIELDS if obj["v"] == 1 else OBSERVATION_FIELDS_V2
        if not obj.keys() <= allowed:
            _fields(obj, allowed)
        seq: int = obj.get("seq")  # type: ignore[assignment]
        if type(seq) is not int or not 0 <= seq < SEQ_LIMIT:
            _count(obj, "seq")
        stamp: int = obj.get("stamp_ns")  # type: ignore[assignment]
        if type(stamp) is not int or not 0 <= stamp < SEQ_LIMIT:
            _count(obj, "stamp_ns")
        session = obj.get("session")
        if session is not None:
            session = _session(session)
        speed = obj.get("speed_mps")
        if type(speed) is not float or not 0.0 <= speed <= _FMAX:
            speed = _speed(obj)
        t_s = obj.get("t_s")
        if t_s is not None and (type(t_s) is not float or not -_FMAX <= t_s <= _FMAX):
            t_s = _number(t_s, "t_s")
        features = self._features(obj.get("features"))
        mons = obj.get("monitors")
        mons = _monitors(mons, self._monitors) if mons else {}
        seg = obj.get("segment")
        if seg is not None and (type(seg) is not int or not 0 <= seg < SEGMENT_LIMIT):
            raise WireError(
                "wrong-type", f"segment must be an integer in [0, 2^31), got {_short(seg)}"
            )
        rem = obj.get("segment_remaining_m")
        if rem is not None:
            rem = _number(rem, "segment_remaining_m")
            if rem < 0:
                raise WireError("out-of-range", f"segment_remaining_m must be >= 0, got {rem:g}")
        ages = obj.get("input_ages_ms")
        if ages is not None:
            ages = _ages(ages, self._inputs)
        ego, objects = obj.get("ego"), obj.get("objects")
        if ego is not None or objects is not None:
            ego, objects = _kinematics(ego, objects)
        return ObservationMsg(seq, stamp, session, speed, features, mons, t_s, seg, rem, ages,
                              ego, objects)

    def _features(self, raw: Any) -> dict[str, float]:
        if type(raw) is not dict:
            if raw is None:
                raise WireError("missing-field", "features")
            raise WireError("wrong-type", f"features must be an object, got a JSON {_kind(raw)}")
        if raw.keys() != self._names:
            missing = sorted(self._names - raw.keys())
            extra = ", ".join(sorted(_short(k) for k in raw.keys() - self._names)[:5])
            raise WireError(
                "invalid-features",
                (f"missing {missing}" if missing else "")
                + ("; " if missing and extra else "")
                + (f"unknown {extra}; allowed: {sorted(self._names)}" if extra else ""),
            )
        out: dict[str, float] = {}
        for name, low, high, integer, failure in self._spec:
            x = raw[name]
            if type(x) is float and low <= x <= high and not (integer and not x.is_integer()):
                out[name] = x
            else:
                out[name] = _feature(name, x, low, high, integer, failure)
        return out


def _feature(name: str, x: Any, low: float, high: float, integer: bool, failure: bool) -> float:
    t = type(x)
    v: float
    if t is float:
        v = x
    elif t is int or (t is bool and failure):
        try:
            v = float(x)
        except OverflowError:
            raise WireError("out-of-range", f"features.{name} is too large") from None
    else:
        raise WireError("wrong-type", f"features.{name} must be a number, got a JSON {_kind(x)}")
    if not low <= v <= high:
        if not math.isfinite(v):
            raise WireError("nan", f"features.{name} is not finite")
        raise WireError("invalid-features", f"features.{name}: {v:g} outside [{low:g}, {high:g}]")
    if integer and not v.is_integer():
        raise WireError("invalid-features", f"features.{name}: {v:g} is not an integer")
    return v


def _speed(obj: dict[str, Any]) -> float:
    if "speed_mps" not in obj:
        raise WireError("missing-field", "speed_mps")
    v = _number(obj["speed_mps"], "speed_mps")
    if v < 0:
        raise WireError("out-of-range", f"speed_mps must be >= 0, got {v:g}")
    return v


def _kinematics(ego: Any, objects: Any) -> tuple[EgoState | None, tuple[TrackedObject, ...] | None]:
    """The ego and objects of an observation, checked as the arbiter checks them
    (``rta_sdk._kinematics``): an object list is at most 256 objects of bounded fields."""
    try:
        return (None if ego is None else coerce_ego(ego, "ego"),
                None if objects is None else coerce_objects(objects, "objects"))
    except ObservationError as exc:
        raise WireError("invalid-kinematics", _short(str(exc), 200)) from None


def decode_observation(
    payload: bytes,
    max_bytes: int,
    schema: FeatureSchema,
    monitors: frozenset[str] | None = None,
) -> ObservationMsg:
    """One-off :meth:`ObservationDecoder.decode` (the bridge keeps a decoder)."""
    return ObservationDecoder(schema, monitors, max_bytes).decode(payload)


def _monitors(raw: Any, allowed: frozenset[str] | None) -> dict[str, Verdict]:
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise WireError("wrong-type", f"monitors must be an object, got a JSON {_kind(raw)}")
    if len(raw) > MAX_MONITORS:
        raise WireError("out-of-range", f"{len(raw)} monitors > {MAX_MONITORS}")
    out: dict[str, Verdict] = {}
    for name, value in raw.items():
        if allowed is not None and name not in allowed:
            # the arbiter keeps every monitor name it has seen and fails closed when one goes
            # missing: a single message must not be able to add a name
            raise WireError(
                "unknown-monitor", f"{_short(name)}; this bridge accepts {sorted(allowed)}"
            )
        verdict = _VERDICTS.get(value) if isinstance(value, str) else None
        if verdict is None:
            raise WireError(
                "wrong-type",
                f"monitors.{_short(name)} must be one of {list(_VERDICTS)}, got {_short(value)}",
            )
        out[name] = verdict
    return out


def _ages(raw: Any, allowed: frozenset[str]) -> dict[str, float]:
    if not isinstance(raw, dict):
        raise WireError("wrong-type", f"input_ages_ms must be an object, got a JSON {_kind(raw)}")
    out: dict[str, float] = {}
    for name, value in raw.items():
        if name not in allowed:
            raise WireError(
                "unknown-input",
                f"input_ages_ms.{_short(name)}; the arbiter's inputs are {sorted(allowed)}",
            )
        if type(value) is bool or not isinstance(value, (int, float)):
            raise WireError(
                "wrong-type", f"input_ages_ms.{_short(name)} must be a number, got {_short(value)}"
            )
        age = float(value) if -_FMAX <= value <= _FMAX else math.inf
        if not 0.0 <= age <= _FMAX:
            raise WireError(
                "out-of-range",
                f"input_ages_ms.{_short(name)} must be a finite number >= 0, got {_short(value)}",
            )
        out[name] = age
    return out


def decode_command(payload: bytes, max_bytes: int, controller: str, max_depth: int) -> CommandMsg:
    """Decode and check a command on the key of ``controller``. The ``command`` object is
    any JSON object up to ``max_depth`` levels deep, forwarded unchanged."""
    obj = _load(payload, max_bytes)
    _fields(obj, COMMAND_FIELDS)
    if obj.get("controller") != controller:
        raise WireError(
            "wrong-controller",
            f"controller {_short(obj.get('controller'))} on the key of {controller!r}",
        )
    seq = _count(obj, "seq")
    stamp = _count(obj, "stamp_ns")
    session = _session(obj.get("session"))
    cmd = obj.get("command")
    if cmd is None:
        raise WireError("missing-field", "command")
    if not isinstance(cmd, dict):
        raise WireError("wrong-type", f"command must be an object, got a JSON {_kind(cmd)}")
    _depth_at_most(cmd, max_depth)
    try:
        text = orjson.dumps(cmd).decode()
    except Exception as exc:  # e.g. an integer orjson decodes but will not encode
        raise WireError("out-of-range", f"command not re-encodable ({_short(str(exc))})") from None
    return CommandMsg(controller, seq, stamp, session, text)


class LockMsg(NamedTuple):
    """rta.lock v1: ``locked`` true forces the safety controller until a message with
    false; ``source`` names who (an operator console, an e-stop button)."""

    seq: int
    session: str | None
    locked: bool
    source: str


def decode_lock(payload: bytes, max_bytes: int) -> LockMsg:
    obj = _load(payload, max_bytes)
    _fields(obj, LOCK_FIELDS)
    seq = _count(obj, "seq")
    if "stamp_ns" in obj:
        _count(obj, "stamp_ns")
    session = _session(obj.get("session"))
    locked = obj.get("locked")
    if type(locked) is not bool:
        raise WireError("missing-field" if locked is None else "wrong-type",
                        f"locked must be true or false, got {_short(locked)}")
    source = obj.get("source", "")
    if type(source) is not str or len(source) > LOCK_SOURCE_MAX_CHARS:
        raise WireError("wrong-type", f"source must be a string of at most "
                        f"{LOCK_SOURCE_MAX_CHARS} characters, got {_short(source)}")
    return LockMsg(seq, session, locked, source)


def _depth_at_most(root: dict[str, Any], max_depth: int) -> None:
    # iterative: a recursive walk is what a deep payload would overflow
    stack: list[tuple[Any, int]] = [(root, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > max_depth:
            raise WireError("too-deep", f"command nested deeper than {max_depth} levels")
        if isinstance(node, dict):
            stack.extend((v, depth + 1) for v in node.values() if isinstance(v, (dict, list)))
        elif isinstance(node, list):
            stack.extend((v, depth + 1) for v in node if isinstance(v, (dict, list)))


def encode(obj: Mapping[str, Any]) -> bytes:
    """A v1 message (status and other non-hot-path messages)."""
    return _ENCODER.encode({"v": VERSION, **obj}).encode()


def encode_output(
    controller_json: str,
    seq: int,
    source_seq: int | None,
    obs_seq: int | None,
    stamp_ns: int,
    t_s: float,
    command_json: str,
    trigger: str,
    reason: str,
    raw_json: str | None = None,
) -> bytes:
    """The output message, assembled from pre-encoded parts (the hot path):
    ``controller_json`` is the controller id as JSON, ``"null"`` for the fallback;
    ``raw_json``: the controller's own command where ``command`` is a smoothed one
    (``raw_command``, docs/bridge.md "Smoothing"). The same bytes as :func:`encode` of the
    same fields."""
    src = "null" if source_seq is None else str(source_seq)
    obs = "null" if obs_seq is None else str(obs_seq)
    fb = "true" if controller_json == "null" else "false"
    raw = "" if raw_json is None else f',"raw_command":{raw_json}'
    return (
        f'{{"v":1,"controller":{controller_json},"seq":{seq},"source_seq":{src},"obs_seq":{obs},"stamp_ns":{stamp_ns},'
        f'"t_s":{t_s!r},"fallback":{fb},"command":{command_json},"trigger":"{trigger}",'
        f'"reason":"{reason}"{raw}}}'
    ).encode()


def _kind(x: Any) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "boolean"
    if isinstance(x, (int, float)):
        return "number"
    if isinstance(x, str):
        return "string"
    if isinstance(x, list):
        return "array"
    return "object"


def _short(x: Any, n: int = 40) -> str:
    """A bounded repr for error details (a payload may hold a 60 KiB string)."""
    if isinstance(x, int) and not isinstance(x, bool) and x.bit_length() > 128:
        return f"an integer of {x.bit_length()} bits"
    try:
        r = repr(x)
    except Exception:  # repr of a huge or odd value must not escape either
        return f"a {type(x).__name__}"
    return r if len(r) <= n else r[: n - 3] + "..."
