"""The ROS 2 message types the bridge speaks, through rosbags' type store (extra ``ros2``).

Every type comes from rosbags' ROS 2 Jazzy store (the same definitions ``rosidl`` generates
from), except ``ackermann_msgs`` (not in the core distribution) and the bridge's own
``rta_msgs/msg/Scene``, registered from the ``.msg`` files shipped in ``msg/``. Type names
and type hashes are computed, never written down: the DDS type name is what rmw_zenoh puts
in its key expressions (``geometry_msgs::msg::dds_::Twist_``) and the hash is REP-2016's
RIHS01 as rosbags computes it (``Typestore.hash_rihs01``), which tests/test_ros2.py checks
against hashes printed by ROS 2 tools.
"""

from __future__ import annotations

from functools import cache
from importlib import resources
from typing import Any

from rta_sdk import MissingExtraError

try:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
except ImportError as exc:  # pragma: no cover - part of the ros2 extra
    raise MissingExtraError("rosbags", "ros2") from exc

ODOMETRY = "nav_msgs/msg/Odometry"
SCENE = "rta_msgs/msg/Scene"
KINEMATICS = "rta_msgs/msg/Kinematics"
TRACKED_OBJECT = "rta_msgs/msg/TrackedObject"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
DIAGNOSTIC_STATUS = "diagnostic_msgs/msg/DiagnosticStatus"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ACKERMANN = "ackermann_msgs/msg/AckermannDriveStamped"
BOOL = "std_msgs/msg/Bool"  # the lock topic (twist_mux's locks: true = locked)
COMMAND_TYPES = (TWIST, TWIST_STAMPED, ACKERMANN)
STAMPED = frozenset({TWIST_STAMPED, ACKERMANN})

# ``.msg`` files shipped with the package, registered on top of the Jazzy store
_SHIPPED = {
    "ackermann_msgs/msg/AckermannDrive": "AckermannDrive.msg",
    "ackermann_msgs/msg/AckermannDriveStamped": "AckermannDriveStamped.msg",
    SCENE: "Scene.msg",
    TRACKED_OBJECT: "TrackedObject.msg",
    KINEMATICS: "Kinematics.msg",
}
# a sequence in any message the bridge reads holds at most this many elements (a longer
# length field is rejected before anything is allocated for it)
MAX_SEQUENCE = 4096


def msg_text(name: str) -> str:
    """The ``.msg`` definition shipped for ``name`` (``rta_msgs/msg/Scene``, ackermann)."""
    return resources.files(__package__).joinpath("msg").joinpath(_SHIPPED[name]).read_text("utf-8")


@cache
def typestore() -> Any:
    """The bridge's type store: Jazzy, plus the shipped types; sequences bounded."""
    base = get_typestore(Stores.ROS2_JAZZY)
    ts = type(base)(max_sequence_length=MAX_SEQUENCE)
    ts.fielddefs.update(base.fielddefs)
    ts.types.update(base.types)
    extra: dict[str, Any] = {}
    for name in _SHIPPED:
        extra.update(get_types_from_msg(msg_text(name), name))
    ts.register(extra)
    return ts


def dds_type_name(name: str) -> str:
    """``pkg/msg/Type`` -> ``pkg::msg::dds_::Type_``, the type name in rmw_zenoh's keys."""
    pkg, kind, typ = _split(name)
    return f"{pkg}::{kind}::dds_::{typ}_"


def ros_type_name(dds: str) -> str | None:
    """The inverse of :func:`dds_type_name`; None for anything else."""
    parts = dds.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or len(parts[3]) < 2:
        return None
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


@cache
def type_hash(name: str) -> str:
    """The RIHS01 type hash of ``name`` (``RIHS01_<64 hex digits>``)."""
    return str(typestore().hash_rihs01(name))


def msg_class(name: str) -> Any:
    return typestore().types[name]


def _split(name: str) -> tuple[str, str, str]:
    parts = name.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"{name!r} is not a ROS 2 type name (package/msg/Type)")
    return parts[0], parts[1], parts[2]


# -- building messages (the bridge's own outputs and the tests' inputs) -----------------------
def time_msg(stamp_ns: int) -> Any:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    # builtin_interfaces/Time.sec is an int32: clamp rather than fail on absurd clocks
    sec = max(-(2**31), min(2**31 - 1, sec))
    return msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nsec)


def header(stamp_ns: int, frame_id: str = "") -> Any:
    return msg_class("std_msgs/msg/Header")(stamp=time_msg(stamp_ns), frame_id=frame_id)


def vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return msg_class("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def twist(linear: tuple[float, float, float], angular: tuple[float, float, float]) -> Any:
    return msg_class(TWIST)(linear=vector3(*linear), angular=vector3(*angular))


def serialize(msg: Any, name: str) -> bytes:
    """CDR (little endian, the encapsulation ROS 2 publishes) through rosbags."""
    return bytes(typestore().serialize_cdr(msg, name, little_endian=True))


def deserialize(data: bytes | memoryview, name: str) -> Any:
    return typestore().deserialize_cdr(data, name)
