"""The bridge's wire format, as a seam: JSON v1 (here) or ROS 2 messages over rmw_zenoh
(:mod:`rta_sdk.integrations.ros2.codec`).

A :class:`WireFormat` says, before the arbiter is built, which inputs exist besides the
observation and the controllers' commands (*parts* of the observation that arrive on their
own topics, such as ROS 2's scene features and monitor verdicts) and how old each may be.
Its :class:`Codec` then turns raw input (whatever the transport hands over: bytes for JSON,
payload and attachment for ROS 2) into checked messages, and outputs into bytes. Every
decoding method either returns a fully checked message or raises a ``ValueError`` with a
``reason`` attribute (:class:`~.wire.WireError` is one), the status counter it increments;
the core counts and drops anything else a codec raises as ``internal-error``.

The contract is structural (Protocols), so that a transport plug-in found through the
``rta_sdk.bridge_transports`` entry points (the ROS 2 one: ``rta_sdk.integrations.ros2``)
implements it without importing this package: adapters do not import each other.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple, Protocol

from rta_sdk import FeatureSchema, Verdict

from .config import BridgeConfig
from .wire import ObservationDecoder, ObservationMsg, decode_command, encode_output


class Inbound(NamedTuple):
    """A checked command or observation part: its sequence state and what it carries
    (``body``: for a command, what the output forwards; for a part, what ``compose`` reads)."""

    seq: int
    session: str | None
    body: Any


class ObservationLike(Protocol):
    """What the core reads of a checked observation (:class:`~.wire.ObservationMsg` is one)."""

    @property
    def seq(self) -> int: ...
    @property
    def session(self) -> str | None: ...
    @property
    def speed_mps(self) -> float: ...
    @property
    def features(self) -> Mapping[str, float]: ...
    @property
    def monitors(self) -> Mapping[str, Verdict]: ...
    @property
    def segment(self) -> int | None: ...
    @property
    def segment_remaining_m(self) -> float | None: ...


class InboundLike(Protocol):
    """What the core reads of a checked command or part (:class:`Inbound` is one)."""

    @property
    def seq(self) -> int: ...
    @property
    def session(self) -> str | None: ...
    @property
    def body(self) -> Any: ...


class Codec(Protocol):
    @property
    def fallback(self) -> Any:
        """The body published when the controller in charge has no fresh command."""
        ...

    def observation(self, data: Any) -> ObservationLike: ...

    def part(self, name: str, data: Any) -> InboundLike: ...

    def compose(self, obs: Any, parts: Mapping[str, Any]) -> ObservationLike | str:
        """The observation the arbiter steps on, from the latest observation and the latest
        accepted part bodies (by name; missing when none came yet); a string says why there
        is none yet (the bridge then fails closed with it as the detail)."""
        ...

    def command(self, controller: str, data: Any) -> InboundLike: ...

    def output(
        self,
        controller: str | None,
        seq: int,
        source_seq: int | None,
        obs_seq: int | None,
        stamp_ns: int,
        t_s: float,
        body: Any,
        trigger: str,
        reason: str,
        raw: Any = None,
    ) -> bytes:
        """The output payload; ``controller`` None with the fallback's body; ``raw`` the
        controller's own command where ``body`` is smoothed (passed only then: a codec
        without smoothing support need not take it)."""
        ...


class WireFormat(Protocol):
    name: str
    parts: Mapping[str, float]  # observation parts: name -> maximum age [ms]

    def command_max_age_ms(self, controller: str) -> float: ...

    def codec(self, schema: FeatureSchema, controllers: Sequence[str]) -> Codec: ...


class JsonWire:
    """Wire format v1 (docs/bridge.md): one observation message, no parts."""

    name = "json"
    parts: Mapping[str, float] = {}

    def __init__(self, cfg: BridgeConfig) -> None:
        self.cfg = cfg

    def command_max_age_ms(self, controller: str) -> float:
        return self.cfg.limits.command_max_age_ms

    def codec(self, schema: FeatureSchema, controllers: Sequence[str]) -> JsonCodec:
        return JsonCodec(self.cfg, schema, controllers)


class JsonCodec:
    __slots__ = (
        "_cfg_monitors",
        "_ctl_json",
        "_decoder",
        "_fallback",
        "_max_bytes",
        "_max_depth",
        "_schema",
    )

    def __init__(
        self, cfg: BridgeConfig, schema: FeatureSchema, controllers: Sequence[str]
    ) -> None:
        lim = cfg.limits
        self._max_bytes = lim.max_payload_bytes
        self._max_depth = lim.max_depth
        self._decoder = ObservationDecoder(
            schema, frozenset(cfg.observation.monitors), lim.max_payload_bytes
        )
        self._fallback = json.dumps(json.loads(cfg.fallback.payload), separators=(",", ":"))
        self._cfg_monitors = frozenset(cfg.observation.monitors)
        self._schema = schema
        self._ctl_json = {c: json.dumps(c) for c in controllers}

    @property
    def fallback(self) -> str:
        return self._fallback

    def allow_inputs(self, names: frozenset[str]) -> None:
        """The arbiter config's input names an observation may report ages of."""
        self._decoder = ObservationDecoder(
            self._schema, self._cfg_monitors, self._max_bytes, names
        )

    def observation(self, data: bytes) -> ObservationMsg:
        return self._decoder.decode(data)

    def part(self, name: str, data: Any) -> Inbound:  # pragma: no cover - JSON has no parts
        raise KeyError(name)

    def compose(self, obs: ObservationLike, parts: Mapping[str, Any]) -> ObservationLike:
        return obs

    def command(self, controller: str, data: bytes) -> Inbound:
        m = decode_command(data, self._max_bytes, controller, self._max_depth)
        return Inbound(m.seq, m.session, m.command_json)

    # -- smoothing ([smoothing]): the numbers at dotted paths of a command object ---------
    @staticmethod
    def numbers(body: str, paths: Sequence[str]) -> list[float] | None:
        """The numbers at ``paths`` of the command ``body`` (None: one is missing or not a
        number)."""
        try:
            obj = json.loads(body)
        except ValueError:
            return None
        out: list[float] = []
        for path in paths:
            v: Any = obj
            for p in path.split("."):
                if not isinstance(v, dict) or p not in v:
                    return None
                v = v[p]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return None
            out.append(float(v))
        return out

    @staticmethod
    def with_numbers(body: str, paths: Sequence[str], values: Sequence[float]) -> str:
        """``body`` with the numbers at ``paths`` replaced (compact JSON)."""
        obj = json.loads(body)
        for path, value in zip(paths, values, strict=True):
            *head, last = path.split(".")
            v = obj
            for p in head:
                v = v[p]
            v[last] = float(value)
        return json.dumps(obj, separators=(",", ":"), allow_nan=False)

    def output(
        self,
        controller: str | None,
        seq: int,
        source_seq: int | None,
        obs_seq: int | None,
        stamp_ns: int,
        t_s: float,
        body: str,
        trigger: str,
        reason: str,
        raw: str | None = None,
    ) -> bytes:
        ctl = "null" if controller is None else self._ctl_json[controller]
        return encode_output(ctl, seq, source_seq, obs_seq, stamp_ns, t_s, body, trigger, reason,
                             raw)
