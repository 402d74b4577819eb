"""rmw_zenoh's wire conventions (ros2/rmw_zenoh, docs/design.md), without ROS installed.

- Data key of a topic: ``<domain_id>/<fully qualified name, no leading slash>/<DDS type
  name>/<type hash>``, e.g. ``0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45...``.
- Liveliness token of a node: ``@ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/
  <namespace>/<node name>``; of a publisher (``MP``) or subscription (``MS``): the node's
  chunks with the entity's id and kind, then ``<topic>/<type name>/<type hash>/<qos>``.
  Names in tokens are *mangled*: every ``/`` becomes ``%``; an empty enclave or namespace
  is ``%``.
- QoS in a token: only what differs from rmw_zenoh's defaults (reliable, volatile, keep
  last 42, infinite deadline, lifespan and lease, automatic liveliness) is written, as
  ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
  <liveliness>,<lease s>,<ns>`` with rmw's enum numbers.
- Attachment of every published message: the sequence number (int64, little endian), the
  source timestamp (int64 ns since the epoch, little endian), the GID's length (one byte,
  16) and the 16-byte GID: 33 bytes, zenoh-ext's serialization of (int64, int64, bytes).
- GID of an entity: XXH3-128 of its liveliness key, low 64 bits then high 64 bits, each
  little endian (rmw_zenoh's ``Entity``; the design document only says "16 bytes").
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

from rta_sdk import MissingExtraError

from .messages import dds_type_name, type_hash

ADMIN_SPACE = "@ros2_lv"
GID_BYTES = 16
ATTACHMENT_BYTES = 8 + 8 + 1 + GID_BYTES
_ATTACHMENT = struct.Struct("<qqB16s")
INT64_MAX = (1 << 63) - 1
DEFAULT_DEPTH = 42  # rmw_zenoh's default history depth (qos.cpp)

# a ROS 2 name token: letters, digits, underscores (design.ros2.org, topic and service names)
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


class EntityKind(str, Enum):
    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"


class Reliability(int, Enum):  # rmw_qos_reliability_policy_e
    RELIABLE = 1
    BEST_EFFORT = 2


@dataclass(frozen=True, slots=True)
class Qos:
    """The part of a QoS profile a token carries; durability volatile, history keep-last."""

    reliability: Reliability = Reliability.RELIABLE
    depth: int = 10

    def keyexpr(self) -> str:
        rel = "" if self.reliability is Reliability.RELIABLE else str(self.reliability.value)
        depth = "" if self.depth == DEFAULT_DEPTH else str(self.depth)
        # reliability : durability : history,depth : deadline : lifespan : liveliness,lease
        return f"{rel}::,{depth}:,:,:,,"


def check_name(name: str, what: str) -> str:
    """A fully qualified ROS 2 name (``/a/b``); returns it without the leading slash."""
    if not name.startswith("/") or (name.endswith("/") and name != "/"):
        raise ValueError(f"{what}: {name!r} must be a fully qualified name such as /cmd_vel")
    parts = name[1:].split("/") if name != "/" else []
    if not parts or not all(_TOKEN.fullmatch(p) for p in parts):
        raise ValueError(
            f"{what}: {name!r}: each part must be letters, digits and underscores, "
            "not starting with a digit"
        )
    if "__" in name:
        raise ValueError(f"{what}: {name!r}: double underscores are not allowed")
    return name[1:]


def qualified(namespace: str, topic: str) -> str:
    """The fully qualified name of ``topic``: absolute topics stay, relative ones go under
    the namespace (``""`` is the root)."""
    if topic.startswith("/"):
        return topic
    ns = namespace.rstrip("/")
    return f"{ns}/{topic}" if ns else f"/{topic}"


def mangle(name: str) -> str:
    return name.replace("/", "%") if name else "%"


def topic_key(domain_id: int, topic: str, type_name: str) -> str:
    """The data key expression of ``topic`` (fully qualified) with ROS type ``type_name``."""
    name = check_name(topic, "topic")
    return f"{domain_id}/{name}/{dds_type_name(type_name)}/{type_hash(type_name)}"


def topic_key_any_type(domain_id: int, topic: str) -> str:
    """Every type and hash on ``topic``: the bridge subscribes here, so that a publisher
    with another type or definition is seen, counted and rejected, not silently unmatched."""
    return f"{domain_id}/{check_name(topic, 'topic')}/*/*"


class Node(NamedTuple):
    domain_id: int
    zid: str  # the zenoh session id, as zenoh prints it
    node_id: int
    namespace: str  # "" or "/a/b"
    name: str
    enclave: str = ""

    def token(self) -> str:
        return "/".join(self._chunks(self.node_id, EntityKind.NODE))

    def entity_token(
        self, entity_id: int, kind: EntityKind, topic: str, type_name: str, qos: Qos
    ) -> str:
        return "/".join(
            [
                *self._chunks(entity_id, kind),
                mangle(topic),
                dds_type_name(type_name),
                type_hash(type_name),
                qos.keyexpr(),
            ]
        )

    def _chunks(self, entity_id: int, kind: EntityKind) -> list[str]:
        return [
            ADMIN_SPACE,
            str(self.domain_id),
            self.zid,
            str(self.node_id),
            str(entity_id),
            kind.value,
            mangle(self.enclave),
            mangle(self.namespace),
            self.name,
        ]


def gid(token: str) -> bytes:
    """The 16-byte GID of the entity with liveliness key ``token``."""
    try:
        import xxhash
    except ImportError as exc:  # pragma: no cover - part of the ros2 extra
        raise MissingExtraError("xxhash", "ros2") from exc
    # intdigest() is (high64 << 64) | low64: little endian puts low64 first, each half LE
    return int(xxhash.xxh3_128_intdigest(token.encode())).to_bytes(16, "little")


class Attachment(NamedTuple):
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes


class AttachmentError(ValueError):
    """An attachment that is not rmw_zenoh's 33 bytes."""


def encode_attachment(seq: int, stamp_ns: int, source_gid: bytes) -> bytes:
    if len(source_gid) != GID_BYTES:
        raise ValueError(f"a GID has {GID_BYTES} bytes, got {len(source_gid)}")
    return _ATTACHMENT.pack(seq, stamp_ns, GID_BYTES, source_gid)


def decode_attachment(data: bytes | None) -> Attachment:
    if data is None:
        raise AttachmentError("no attachment (rmw_zenoh attaches seq, timestamp and GID)")
    if len(data) != ATTACHMENT_BYTES:
        raise AttachmentError(f"{len(data)} bytes, expected {ATTACHMENT_BYTES}")
    seq, stamp, n, g = _ATTACHMENT.unpack(data)
    if n != GID_BYTES:
        raise AttachmentError(f"GID length {n}, expected {GID_BYTES}")
    return Attachment(seq, stamp, g)


class Publisher:
    """The sequence state of one of the bridge's publishers: the attachment for each put."""

    __slots__ = ("gid", "seq")

    def __init__(self, source_gid: bytes) -> None:
        self.gid = source_gid
        self.seq = 0

    def attachment(self, stamp_ns: int) -> bytes:
        self.seq += 1
        return _ATTACHMENT.pack(self.seq, stamp_ns, GID_BYTES, self.gid)
