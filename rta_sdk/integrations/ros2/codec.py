"""ROS 2 messages as the bridge's wire format (the ``[ros2]`` section, docs/ros2.md).

Inputs (each a CDR payload with rmw_zenoh's attachment, see :mod:`.rmw`):

- the observation: ``nav_msgs/msg/Odometry`` on ``odometry``; speed = |twist.twist.linear|
  [m/s] (the frame does not matter for a norm); a step for every one accepted;
- observation parts, each with its own maximum age and seq/GID state: the scene features
  (``rta_msgs/msg/Scene`` on ``scene``) and the monitor verdicts
  (``diagnostic_msgs/msg/DiagnosticArray`` on ``verdicts``: level OK/WARN/ERROR/STALE ->
  OK/WARNING/CRITICAL/UNKNOWN, names from ``[observation] monitors``), as Autoware reports
  its monitors; the latest accepted of each goes into every step;
- the ego's kinematics and the tracked objects for the arbiter's envelope
  (``rta_msgs/msg/Kinematics`` on ``kinematics``, when configured), checked field by field
  as the arbiter checks them;
- commands: ``geometry_msgs/msg/Twist``, ``TwistStamped`` or
  ``ackermann_msgs/msg/AckermannDriveStamped`` per controller topic.

The sequence rule of docs/bridge.md holds per topic with the attachment's sequence number
as ``seq`` and the publisher's GID as ``session`` (a restarted ROS 2 node has a new zenoh
session id, so a new GID). Every field the bridge uses is checked: a NaN or infinite
velocity is never forwarded, a scene must carry exactly the schema's features in range.

The output carries, on one topic of ``output_type``, the command of the controller in
charge: the received bytes unchanged when its topic has the output's type (as twist_mux
forwards), else converted between ``Twist`` and ``TwistStamped`` (the stamp from the
command's attachment). The fallback is a message of the output type, all zero unless
``[ros2.fallback]`` names fields; a stamped one is stamped when it is published.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from itertools import pairwise
from typing import Any, NamedTuple

from rta_sdk import (
    ConfigError,
    EgoState,
    FeatureSchema,
    ObservationError,
    RtaError,
    TrackedObject,
    Verdict,
)
from rta_sdk.adapters import (
    MAX_OBJECTS,
    OBJECT_KINDS,
    InboundObservation,
    coerce_ego,
    coerce_objects,
)

from . import messages as m
from .config import BridgeSettings, Ros2Config
from .rmw import AttachmentError, check_name, decode_attachment, qualified

MAX_MONITORS = 32  # statuses in one verdict array (the JSON wire format's bound too)

SCENE_PART = "scene"
VERDICTS_PART = "verdicts"
KINEMATICS_PART = "kinematics"
LOCK_INPUT = "lock"  # the lock topic's input name (the core's LOCK)
SEQ_LIMIT = 1 << 63
SEGMENT_LIMIT = 1 << 31
# diagnostic_msgs/DiagnosticStatus levels -> verdicts (OK 0, WARN 1, ERROR 2, STALE 3)
LEVELS = {0: Verdict.OK, 1: Verdict.WARNING, 2: Verdict.CRITICAL, 3: Verdict.UNKNOWN}
VERDICT_LEVELS = {v: k for k, v in LEVELS.items()}
# the conversions a controller topic may need towards the output's type
CONVERTIBLE = {
    (m.TWIST, m.TWIST),
    (m.TWIST, m.TWIST_STAMPED),
    (m.TWIST_STAMPED, m.TWIST),
    (m.TWIST_STAMPED, m.TWIST_STAMPED),
    (m.ACKERMANN, m.ACKERMANN),
}


class WireError(RtaError, ValueError):
    """A rejected message; ``reason`` is the status counter it increments (the bridge's
    codec contract: a ValueError with a ``reason``)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


Observation = InboundObservation  # a checked observation, the adapters' shared type


class Inbound(NamedTuple):
    seq: int
    session: str | None
    body: Any


class LockMsg(NamedTuple):
    """A lock message as the bridge's core reads it (the fields of rta.lock v1's)."""

    seq: int
    session: str | None
    locked: bool
    source: str


class Ros2Wire:
    """The ``[ros2]`` section checked against the arbiter's ladder ``controllers``; raises
    ConfigError listing every problem."""

    name = "ros2"

    def __init__(self, r: Ros2Config, bridge: BridgeSettings, controllers: Sequence[str]) -> None:
        self.bridge = bridge
        self.section = r
        errs = _check(r, list(controllers))
        if r.lock and bridge.lock_key:
            errs.append(f"ros2.lock: {r.lock!r} and lock.key {bridge.lock_key!r}: one lock "
                        "input at most (the [lock] table's max_age_ms and publish apply to "
                        "either)")
        if errs:
            raise ConfigError(errs)
        self.topics = {t.id: t for t in r.controllers}
        parts = {SCENE_PART: r.scene_max_age_ms}
        if r.verdicts:
            parts[VERDICTS_PART] = r.verdicts_max_age_ms
        if r.kinematics:
            parts[KINEMATICS_PART] = r.kinematics_max_age_ms
        self.parts: Mapping[str, float] = parts
        # the lock input's name for the core (its status, its messages): the topic
        self.lock_input = self.topic(r.lock) if r.lock else ""

    def topic(self, name: str) -> str:
        """The fully qualified name of a configured topic."""
        return qualified(self.section.namespace, name)

    def command_max_age_ms(self, controller: str) -> float:
        t = self.topics[controller].timeout_ms
        return t if t > 0 else self.bridge.command_max_age_ms

    def codec(self, schema: FeatureSchema, controllers: Sequence[str]) -> Ros2Codec:
        return Ros2Codec(self, schema)


def _check(r: Ros2Config, ladder: list[str]) -> list[str]:
    errs: list[str] = []
    if r.domain_id < 0 or r.domain_id > 232:  # ROS_DOMAIN_ID's range
        errs.append(f"ros2.domain_id: {r.domain_id} outside [0, 232]")
    if not r.node or not all(c.isalnum() or c == "_" for c in r.node) or r.node[0].isdigit():
        errs.append(f"ros2.node: {r.node!r} is not a node name (letters, digits, _)")
    if r.namespace:
        try:
            check_name(r.namespace, "ros2.namespace")
        except ValueError as exc:
            errs.append(str(exc))
    topics = {"odometry": r.odometry, "scene": r.scene, "output": r.output, "status": r.status}
    if r.verdicts:
        topics["verdicts"] = r.verdicts
    if r.kinematics:
        topics["kinematics"] = r.kinematics
    if r.lock:
        topics["lock"] = r.lock
    for i, t in enumerate(r.controllers):
        topics[f"controllers[{i}].topic"] = t.topic
    seen: dict[str, str] = {}
    for key, topic in topics.items():
        full = qualified(r.namespace, topic)
        try:
            check_name(full, f"ros2.{key}")
        except ValueError as exc:
            errs.append(str(exc))
        if full in seen:
            errs.append(f"ros2.{key}: {full} is also ros2.{seen[full]}")
        seen.setdefault(full, key)
    for name in ("scene_max_age_ms", "verdicts_max_age_ms", "kinematics_max_age_ms"):
        if not getattr(r, name) > 0:
            errs.append(f"ros2.{name}: must be > 0")
    if not 1 <= r.qos_depth <= 10_000:
        errs.append(f"ros2.qos_depth: {r.qos_depth} outside [1, 10000]")
    if r.output_type not in m.COMMAND_TYPES:
        errs.append(f"ros2.output_type: {r.output_type!r}; allowed: {list(m.COMMAND_TYPES)}")
    else:
        allowed = numeric_fields(r.output_type)
        for path in r.fallback:
            if path not in allowed:
                errs.append(
                    f"ros2.fallback.{path}: not a number field of {r.output_type}; "
                    f"allowed: {allowed}"
                )
    ids = [t.id for t in r.controllers]
    if sorted(ids) != sorted(ladder) or len(set(ids)) != len(ids):
        errs.append(
            f"ros2.controllers: ids {ids}; need exactly one per controller of the arbiter's "
            f"ladder {ladder}"
        )
    else:
        by_id = {t.id: t for t in r.controllers}
        prio = [by_id[c].priority for c in ladder]
        if any(a >= b for a, b in pairwise(prio)):
            errs.append(
                "ros2.controllers: priorities must rise along the ladder "
                f"{ladder} (the safety controller last and highest), got {prio}"
            )
    for i, t in enumerate(r.controllers):
        if t.type not in m.COMMAND_TYPES:
            errs.append(f"ros2.controllers[{i}].type: {t.type!r}; allowed: {list(m.COMMAND_TYPES)}")
        elif r.output_type in m.COMMAND_TYPES and (t.type, r.output_type) not in CONVERTIBLE:
            errs.append(
                f"ros2.controllers[{i}].type: {t.type} cannot be forwarded as "
                f"{r.output_type} (Twist and TwistStamped convert into each other; Ackermann "
                "commands need an Ackermann output)"
            )
        if t.timeout_ms < 0:
            errs.append(f"ros2.controllers[{i}].timeout_ms: must be >= 0")
    return errs


def numeric_fields(name: str, prefix: str = "") -> list[str]:
    """Dotted paths of the float fields of ``name`` (the fallback's allowed keys)."""
    out: list[str] = []
    for fname, desc in m.typestore().fielddefs[name][1]:
        kind, rest = desc
        if kind.name == "NAME":
            if rest not in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time"):
                out += numeric_fields(rest, f"{prefix}{fname}.")
        elif kind.name == "BASE" and rest[0] in ("float32", "float64"):
            out.append(prefix + fname)
    return out


def _zero(name: str) -> Any:
    """A message of ``name`` with every field zero (numbers), empty (strings)."""
    kwargs: dict[str, Any] = {}
    for fname, desc in m.typestore().fielddefs[name][1]:
        kind, rest = desc
        if kind.name == "NAME":
            kwargs[fname] = _zero(rest)
        elif rest[0] == "string":
            kwargs[fname] = ""
        elif rest[0] in ("float32", "float64"):
            kwargs[fname] = 0.0
        else:
            kwargs[fname] = 0
    return m.msg_class(name)(**kwargs)


def _set(msg: Any, path: str, value: float) -> None:
    *head, last = path.split(".")
    for p in head:
        msg = getattr(msg, p)
    setattr(msg, last, float(value))


def _get(msg: Any, path: tuple[str, ...]) -> Any:
    for p in path:
        msg = getattr(msg, p)
    return msg


class Ros2Codec:
    """Decoding and encoding for one bridge (its schema, its ``[ros2]`` section)."""

    def __init__(self, wire: Ros2Wire, schema: FeatureSchema) -> None:
        r = wire.section
        self._wire = wire
        self._schema = schema
        self._names = frozenset(schema.names)
        self._monitors = frozenset(wire.bridge.monitors)
        self._out_type = r.output_type
        self._frame_id = r.output_frame_id
        self._types = {c: t.type for c, t in wire.topics.items()}
        self._checked = {
            t: tuple(tuple(p.split(".")) for p in numeric_fields(t)) for t in m.COMMAND_TYPES
        }
        self._scene_topic = wire.topic(r.scene)
        self._verdicts_topic = wire.topic(r.verdicts) if r.verdicts else ""
        self._kinematics_topic = wire.topic(r.kinematics) if r.kinematics else ""
        self._lock_topic = wire.lock_input
        fb = _zero(self._out_type)
        for path, value in r.fallback.items():
            _set(fb, path, value)
        self._fallback_msg = fb
        self._stamped = self._out_type in m.STAMPED
        self._fallback_bytes = m.serialize(fb, self._out_type)

    @property
    def fallback(self) -> bytes:
        return self._fallback_bytes

    # -- the attachment and the payload ---------------------------------------------------
    @staticmethod
    def _meta(data: tuple[bytes, bytes | None]) -> tuple[int, int, str]:
        try:
            a = decode_attachment(data[1])
        except AttachmentError as exc:
            raise WireError("bad-attachment", str(exc)) from None
        if a.sequence_number < 0:
            raise WireError("out-of-range", f"sequence number {a.sequence_number} < 0")
        if a.source_timestamp_ns < 0:
            raise WireError("out-of-range", f"source timestamp {a.source_timestamp_ns} < 0")
        return a.sequence_number, a.source_timestamp_ns, a.gid.hex()

    @staticmethod
    def _decode(payload: bytes, name: str) -> Any:
        try:
            return m.deserialize(payload, name)
        except Exception as exc:  # SerdeError, and whatever a hostile payload provokes
            raise WireError("malformed", f"not a CDR {name}: {str(exc)[:120]}") from None

    # -- observation ----------------------------------------------------------------------
    def observation(self, data: tuple[bytes, bytes | None]) -> Observation:
        seq, stamp, session = self._meta(data)
        odo = self._decode(data[0], m.ODOMETRY)
        lin = odo.twist.twist.linear
        speed = math.sqrt(lin.x * lin.x + lin.y * lin.y + lin.z * lin.z)
        if not math.isfinite(speed):
            raise WireError("nan", "twist.twist.linear is not finite")
        st = odo.header.stamp
        return Observation(seq, stamp, session, speed, {}, {}, t_s=st.sec + st.nanosec * 1e-9)

    def part(self, name: str, data: tuple[bytes, bytes | None]) -> Inbound:
        seq, _, session = self._meta(data)
        if name == SCENE_PART:
            return Inbound(seq, session, self._scene(data[0]))
        if name == VERDICTS_PART:
            return Inbound(seq, session, self._verdicts(data[0]))
        if name == KINEMATICS_PART:
            return Inbound(seq, session, self._kinematics(data[0]))
        raise WireError("internal-error", f"no part {name!r}")

    def _kinematics(self, payload: bytes) -> tuple[EgoState, tuple[TrackedObject, ...]]:
        k = self._decode(payload, m.KINEMATICS)
        if len(k.objects) > MAX_OBJECTS:
            raise WireError("invalid-kinematics", f"{len(k.objects)} objects > {MAX_OBJECTS}")
        px, py = list(k.ego_path_x_m), list(k.ego_path_y_m)
        if len(px) != len(py):
            raise WireError("invalid-kinematics", f"ego path: {len(px)} x but {len(py)} y")
        ego = {
            "x_m": float(k.ego_x_m), "y_m": float(k.ego_y_m),
            "heading_rad": float(k.ego_heading_rad), "length_m": float(k.ego_length_m),
            "width_m": float(k.ego_width_m), "yaw_rate_rps": float(k.ego_yaw_rate_rps),
            "lane_heading_rad": float(k.ego_lane_heading_rad) if k.has_lane_heading else None,
            "target_lane": int(k.ego_target_lane),
            "path": [(float(x), float(y)) for x, y in zip(px, py)] if px else None,
        }
        objects = []
        for i, o in enumerate(k.objects):
            kind = int(o.kind)
            if not 0 <= kind < len(OBJECT_KINDS):
                raise WireError("invalid-kinematics", f"objects[{i}].kind: {kind} not in 0-3")
            frenet = bool(o.has_lane_frame)
            objects.append({
                "id": str(o.id), "kind": OBJECT_KINDS[kind], "x_m": float(o.x_m),
                "y_m": float(o.y_m), "heading_rad": float(o.heading_rad),
                "speed_mps": float(o.speed_mps), "length_m": float(o.length_m),
                "width_m": float(o.width_m), "yaw_rate_rps": float(o.yaw_rate_rps),
                "lane": int(o.lane) if o.has_lane else None,
                "s_m": float(o.s_m) if frenet else None,
                "d_m": float(o.d_m) if frenet else None,
                "s_speed_mps": float(o.s_speed_mps) if frenet else None,
                "d_speed_mps": float(o.d_speed_mps) if frenet else None,
            })
        try:
            return coerce_ego(ego, "kinematics.ego"), coerce_objects(objects, "kinematics.objects")
        except ObservationError as exc:
            raise WireError("invalid-kinematics", str(exc)[:200]) from None

    def _scene(self, payload: bytes) -> tuple[dict[str, float], int | None, float | None]:
        sc = self._decode(payload, m.SCENE)
        names, values = list(sc.names), [float(v) for v in sc.values]
        if len(names) != len(values):
            raise WireError("invalid-features", f"{len(names)} names but {len(values)} values")
        feats = dict(zip(names, values))
        if len(feats) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})[:5]
            raise WireError("invalid-features", f"repeated names {dup}")
        if feats.keys() != self._names:
            missing = sorted(self._names - feats.keys())
            unknown = sorted(feats.keys() - self._names)[:5]
            raise WireError(
                "invalid-features",
                "; ".join(
                    ([f"missing {missing}"] if missing else [])
                    + ([f"unknown {unknown}; allowed: {sorted(self._names)}"] if unknown else [])
                ),
            )
        bad = [n for n, v in feats.items() if not math.isfinite(v)]
        if bad:
            raise WireError("nan", f"features {sorted(bad)[:5]} not finite")
        problems = self._schema.problems(feats)
        if problems:
            raise WireError("invalid-features", "; ".join(problems[:3]))
        seg = int(sc.segment)
        rem = float(sc.segment_remaining_m)
        if not math.isfinite(rem):
            raise WireError("nan", "segment_remaining_m is not finite")
        return feats, (seg if seg >= 0 else None), (rem if rem >= 0 else None)

    def _verdicts(self, payload: bytes) -> dict[str, Verdict]:
        arr = self._decode(payload, m.DIAGNOSTIC_ARRAY)
        if len(arr.status) > MAX_MONITORS:
            raise WireError("out-of-range", f"{len(arr.status)} statuses > {MAX_MONITORS}")
        out: dict[str, Verdict] = {}
        for st in arr.status:
            name = st.name
            if name not in self._monitors:
                # the arbiter fails closed when a monitor it has seen goes missing: one
                # stray message must not be able to add a name
                raise WireError(
                    "unknown-monitor",
                    f"{name[:40]!r}; this bridge accepts {sorted(self._monitors)}",
                )
            if name in out:
                raise WireError("duplicate-monitor", f"{name!r} twice in one array")
            verdict = LEVELS.get(int(st.level))
            if verdict is None:
                raise WireError("out-of-range", f"{name}: level {int(st.level)} not in 0-3")
            out[name] = verdict
        return out

    def compose(self, obs: Observation, parts: Mapping[str, Any]) -> Observation | str:
        scene = parts.get(SCENE_PART)
        if scene is None:
            return f"no scene received yet on {self._scene_topic}"
        mons: dict[str, Verdict] = {}
        if self._verdicts_topic:
            got = parts.get(VERDICTS_PART)
            if got is None:
                return f"no monitor verdicts received yet on {self._verdicts_topic}"
            mons = got
        ego = objects = None
        if self._kinematics_topic:
            kin = parts.get(KINEMATICS_PART)
            if kin is None:
                return f"no kinematics received yet on {self._kinematics_topic}"
            ego, objects = kin
        feats, seg, rem = scene
        return Observation(
            obs.seq, obs.stamp_ns, obs.session, obs.speed_mps, feats, mons, obs.t_s, seg, rem,
            ego=ego, objects=objects,
        )

    # -- smoothing ([smoothing]): number fields of the output message ----------------------
    def numbers(self, body: bytes, paths: Sequence[str]) -> list[float] | None:
        """The fields at ``paths`` of an output message (None: not all number fields)."""
        try:
            msg = m.deserialize(body, self._out_type)
            vals = [_get(msg, tuple(p.split("."))) for p in paths]
        except Exception:  # a path the type does not have
            return None
        if not all(isinstance(v, float) for v in vals):
            return None
        return [float(v) for v in vals]

    def with_numbers(self, body: bytes, paths: Sequence[str], values: Sequence[float]) -> bytes:
        msg = m.deserialize(body, self._out_type)
        for path, value in zip(paths, values, strict=True):
            _set(msg, path, value)
        return m.serialize(msg, self._out_type)

    # -- the lock -------------------------------------------------------------------------
    def lock(self, data: tuple[bytes, bytes | None]) -> LockMsg:
        """A ``std_msgs/msg/Bool`` on the lock topic as the core's lock message: ``data``
        true locks; the sequence number and the publisher's GID from rmw_zenoh's attachment
        (out-of-order and restarted publishers are told apart as for any topic)."""
        seq, _, session = self._meta(data)
        msg = self._decode(data[0], m.BOOL)
        return LockMsg(seq, session, bool(msg.data), self._lock_topic)

    # -- commands and outputs -------------------------------------------------------------
    def command(self, controller: str, data: tuple[bytes, bytes | None]) -> Inbound:
        seq, stamp, session = self._meta(data)
        typ = self._types[controller]
        msg = self._decode(data[0], typ)
        for path in self._checked[typ]:
            if not math.isfinite(_get(msg, path)):
                raise WireError("nan", f"{'.'.join(path)} is not finite")
        out = self._out_type
        if typ == out:
            body = bytes(data[0])  # forwarded unchanged
        elif typ == m.TWIST:  # -> TwistStamped, stamped when the command was published
            body = m.serialize(
                m.msg_class(out)(header=m.header(stamp, self._frame_id), twist=msg), out
            )
        else:  # TwistStamped -> Twist
            body = m.serialize(msg.twist, out)
        return Inbound(seq, session, body)

    def output(
        self,
        controller: str | None,
        seq: int,
        source_seq: int | None,
        obs_seq: int | None,
        stamp_ns: int,
        t_s: float,
        body: bytes,
        trigger: str,
        reason: str,
        raw: bytes | None = None,  # a typed message has no room for it: in the status
    ) -> bytes:
        if controller is None and self._stamped:
            # a stamped fallback carries the time it is published, not the time it was built
            self._fallback_msg.header = m.header(stamp_ns, self._frame_id)
            return m.serialize(self._fallback_msg, self._out_type)
        return body


def status_message(st: Mapping[str, Any], node: str, safety: str) -> Any:
    """The bridge's status (core.status()) as a ``diagnostic_msgs/msg/DiagnosticStatus``:
    OK while a controller other than the safety one drives, WARN while the safety one
    does, ERROR while the fallback goes out or the arbiter failed closed on a fault."""
    ctl = st.get("controller")
    if st.get("fallback_active"):
        level, msg = 2, "fallback published: no fresh command of the controller in charge"
    elif ctl is None:
        level, msg = 2, "no decision yet"
    elif st.get("reason") in ("stale-input", "internal-fault"):
        level, msg = 2, f"{ctl} in charge, failed closed ({st.get('reason')})"
    elif ctl == safety:
        level, msg = 1, f"{ctl} in charge ({st.get('reason')})"
    else:
        level, msg = 0, f"{ctl} in charge ({st.get('reason')})"
    counts = st.get("counts", {})
    values: dict[str, Any] = {
        "controller": ctl,
        "shadow": st.get("shadow"),
        "reason": st.get("reason"),
        "detail": st.get("detail"),
        "switches": st.get("switches"),
        "fallback_active": st.get("fallback_active"),
        "observation_age_ms": st.get("observation_age_ms"),
        "outputs": counts.get("outputs", 0),
        "rejected": sum(st.get("rejected", {}).values()),
        "errors": len(st.get("errors", [])),
        "uptime_s": st.get("uptime_s"),
    }
    for c, age in st.get("command_age_ms", {}).items():
        values[f"command_age_ms:{c}"] = age
    for p, age in st.get("parts_age_ms", {}).items():
        values[f"{p}_age_ms"] = age
    for k, n in sorted(st.get("rejected", {}).items()):
        values[f"rejected:{k}"] = n
    kv = m.msg_class("diagnostic_msgs/msg/KeyValue")
    return m.msg_class(m.DIAGNOSTIC_STATUS)(
        level=level,
        name=f"{node}: arbiter",
        message=msg,
        hardware_id="",
        values=[kv(key=k, value="" if v is None else _text(v)) for k, v in values.items()],
    )


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)[:200]
