"""The bridge's ROS 2 transport: rmw_zenoh's keys, attachments and liveliness tokens.

Loaded by the bridge (``rta_sdk.integrations.zenoh.bridge``) through the entry point
``ros2`` of the group ``rta_sdk.bridge_transports`` when the config's ``[ros2]`` section has
``enabled = true``; it implements the bridge's ``Transport`` protocol structurally, so the
two adapters do not import each other.

Per topic the bridge subscribes to ``<domain>/<topic>/*/*``, every type name and hash, so
that a publisher of another type, or of the same type name with another definition (another
RIHS01 hash), is counted and rejected (``type-mismatch``, ``type-hash-mismatch``) instead of
silently never matching as it would between two ROS 2 nodes. It declares a node token and
one ``MS``/``MP`` token per subscription and publisher, as rmw_zenoh does, so ROS 2's graph
tools (``ros2 node list``, ``ros2 topic list``, ``ros2 topic info -v``) see the bridge.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

from . import messages as m
from .codec import (
    KINEMATICS_PART,
    LOCK_INPUT,
    SCENE_PART,
    VERDICTS_PART,
    Ros2Wire,
    status_message,
)
from .config import parse_ros2, settings
from .rmw import (
    EntityKind,
    Node,
    Publisher,
    Qos,
    gid,
    topic_key,
    topic_key_any_type,
)

OBSERVATION = "observation"  # the bridge core's name of the observation input


class CoreInputs(Protocol):
    """What the transport calls on the bridge core (``BridgeCore``)."""

    errors: Any

    def offer_observation(self, data: Any) -> None: ...
    def offer_part(self, name: str, data: Any) -> None: ...
    def offer_command(self, controller: str, data: Any) -> None: ...
    def offer_lock(self, data: Any) -> None: ...
    def offer_oversized(self, name: str, size: int) -> None: ...
    def offer_rejected(self, name: str, reason: str, detail: str) -> None: ...


def make_transport(cfg: Any, controllers: Sequence[str]) -> Ros2Transport | None:
    """The entry point: the bridge config (read by attribute) and the arbiter's ladder.
    A disabled section is read (its keys and types checked) and gives None."""
    r = parse_ros2(cfg.transports.get("ros2", {}))
    if not r.enabled:
        return None
    return Ros2Transport(Ros2Wire(r, settings(cfg), controllers), list(controllers))


class Ros2Transport:
    def __init__(self, wire: Ros2Wire, controllers: list[str]) -> None:
        self.wire = wire
        self.controllers = controllers
        self.qos = Qos(depth=wire.section.qos_depth)
        self._entities: list[Any] = []
        self._tokens: list[Any] = []
        self._next_id = 0
        self.node: Node | None = None
        self.token_keys: list[str] = []  # every liveliness key declared (tests, docs)
        self._status: Callable[[bytes], None] | None = None

    # -- declarations ---------------------------------------------------------------------
    def _node(self, session: Any) -> Node:
        if self.node is None:
            r = self.wire.section
            self.node = Node(r.domain_id, str(session.info.zid()), 0, r.namespace, r.node)
            self._token(session, self.node.token())
        return self.node

    def _token(self, session: Any, key: str) -> None:
        self._tokens.append(session.liveliness().declare_token(key))
        self.token_keys.append(key)

    def _entity_token(self, session: Any, kind: EntityKind, topic: str, type_name: str) -> str:
        node = self._node(session)
        self._next_id += 1
        key = node.entity_token(self._next_id, kind, topic, type_name, self.qos)
        self._token(session, key)
        return key

    def _publisher(self, session: Any, topic: str, type_name: str) -> Callable[[bytes], None]:
        import zenoh

        key = topic_key(self.wire.section.domain_id, topic, type_name)
        pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._entities.append(pub)
        state = Publisher(gid(self._entity_token(session, EntityKind.PUBLISHER, topic, type_name)))

        def put(payload: bytes) -> None:
            # every message carries rmw_zenoh's attachment: seq, source time [ns], GID
            pub.put(payload, attachment=state.attachment(time.time_ns()))

        return put

    def open_output(self, session: Any) -> Callable[[bytes], None]:
        r = self.wire.section
        out = self._publisher(session, self.wire.topic(r.output), r.output_type)
        self._status = self._publisher(session, self.wire.topic(r.status), m.DIAGNOSTIC_STATUS)
        return out

    def open_inputs(self, session: Any, core: CoreInputs) -> None:
        r = self.wire.section
        inputs: list[tuple[str, str, str, Callable[[Any], None]]] = [
            (OBSERVATION, r.odometry, m.ODOMETRY, core.offer_observation),
            (SCENE_PART, r.scene, m.SCENE, lambda d: core.offer_part(SCENE_PART, d)),
        ]
        if r.verdicts:
            inputs.append(
                (
                    VERDICTS_PART,
                    r.verdicts,
                    m.DIAGNOSTIC_ARRAY,
                    lambda d: core.offer_part(VERDICTS_PART, d),
                )
            )
        if r.kinematics:
            inputs.append(
                (
                    KINEMATICS_PART,
                    r.kinematics,
                    m.KINEMATICS,
                    lambda d: core.offer_part(KINEMATICS_PART, d),
                )
            )
        if r.lock:
            inputs.append((LOCK_INPUT, r.lock, m.BOOL, core.offer_lock))
        for c in self.controllers:
            t = self.wire.topics[c]
            inputs.append((c, t.topic, t.type, _command_offer(core, c)))
        for name, topic, type_name, offer in inputs:
            full = self.wire.topic(topic)
            self._subscribe(session, core, name, full, type_name, offer)

    def _subscribe(
        self,
        session: Any,
        core: CoreInputs,
        name: str,
        topic: str,
        type_name: str,
        offer: Callable[[Any], None],
    ) -> None:
        domain = self.wire.section.domain_id
        expected = topic_key(domain, topic, type_name)
        dds, hash_ = m.dds_type_name(type_name), m.type_hash(type_name)
        max_bytes = self.wire.bridge.max_payload_bytes

        def on_sample(sample: Any) -> None:
            try:
                key = str(sample.key_expr)
                if key != expected:
                    head, _, got_hash = key.rpartition("/")
                    got_type = head.rpartition("/")[2]
                    if got_type != dds:
                        core.offer_rejected(
                            name, "type-mismatch", f"{topic}: type {got_type[:80]}, expected {dds}"
                        )
                    else:
                        core.offer_rejected(
                            name,
                            "type-hash-mismatch",
                            f"{topic}: {dds} with hash {got_hash[:80]}, expected {hash_} "
                            "(another definition of the type)",
                        )
                    return
                payload = sample.payload
                n = len(payload)
                if n > max_bytes:  # never copied out of the transport
                    core.offer_oversized(name, n)
                    return
                att = sample.attachment
                offer((payload.to_bytes(), None if att is None else att.to_bytes()))
            except Exception as exc:  # policy: a callback never raises into zenoh
                core.errors.append(f"{name} callback: {type(exc).__name__}: {exc}"[:250])

        self._entities.append(
            session.declare_subscriber(topic_key_any_type(domain, topic), on_sample)
        )
        self._entity_token(session, EntityKind.SUBSCRIPTION, topic, type_name)

    # -- status ---------------------------------------------------------------------------
    def publish_status(self, status: Mapping[str, Any]) -> None:
        if self._status is None:
            return
        msg = status_message(status, self.wire.section.node, self.controllers[-1])
        self._status(m.serialize(msg, m.DIAGNOSTIC_STATUS))

    def describe(self) -> str:
        r = self.wire.section
        return (
            f"ROS 2 (rmw_zenoh, domain {r.domain_id}, node {r.node}): output "
            f"{self.wire.topic(r.output)} [{r.output_type}]"
        )

    def close(self) -> None:
        for t in reversed(self._tokens):
            try:
                t.undeclare()
            except Exception:  # a session already closed: nothing left to undeclare
                continue
        self._tokens.clear()
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:
                continue
        self._entities.clear()


def _command_offer(core: CoreInputs, controller: str) -> Callable[[Any], None]:
    def offer(data: Any) -> None:
        core.offer_command(controller, data)

    return offer
