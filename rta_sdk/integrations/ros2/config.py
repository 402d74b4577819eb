"""The ``[ros2]`` section of the bridge config (docs/ros2.md), typed and checked.

The bridge keeps the section as a raw table (a transport plug-in's options); this module
turns it into :class:`Ros2Config` with the config layer's checks (unknown keys with their
path and the allowed names, types) and then checks what only ROS 2 knows: names, types,
the fallback's fields, and the twist_mux-like controller topics against the arbiter's
ladder (one per controller, priorities rising towards the safety controller).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rta_sdk import ConfigError
from rta_sdk.adapters import parse_dataclass

# what docs/ros2.md shows: a [ros2] section for a two-controller ladder (a learned planner
# and a conservative one) in front of a base that listens on /cmd_vel
ROS2_EXAMPLE = """[ros2]
enabled = true
domain_id = 0                        # ROS_DOMAIN_ID
node = "rta_bridge"                  # the node name ros2 node list shows
namespace = ""                       # "" or "/robot1": relative topics go under it
odometry = "/odom"                   # nav_msgs/msg/Odometry: speed = |twist.linear| [m/s]
scene = "/rta/scene"                 # rta_msgs/msg/Scene: the scene features
scene_max_age_ms = 500.0
verdicts = "/rta/verdicts"           # diagnostic_msgs/msg/DiagnosticArray ("" : none)
verdicts_max_age_ms = 500.0
kinematics = ""                      # rta_msgs/msg/Kinematics for the envelope ("": none)
kinematics_max_age_ms = 200.0
output = "/cmd_vel"                  # the one output topic, towards the base
output_type = "geometry_msgs/msg/Twist"
status = "/rta/status"               # diagnostic_msgs/msg/DiagnosticStatus at status_hz
lock = ""                            # std_msgs/msg/Bool, twist_mux's lock: true forces the
                                     # safety controller at once and holds it until false
                                     # ("": none; [lock] max_age_ms and publish apply)
qos_depth = 10

[ros2.fallback]                      # output fields when no fresh command may be forwarded
# "linear.x" = 0.0                   # (dotted paths; every field not named is zero)

# twist_mux-like: one entry per controller of the arbiter's ladder; priorities rise along
# the ladder (the last, the safety controller, has the highest); timeout_ms is the
# command's maximum age (0: limits.command_max_age_ms)
[[ros2.controllers]]
id = "performant"
topic = "/planner/cmd_vel"
type = "geometry_msgs/msg/Twist"     # or geometry_msgs/msg/TwistStamped,
priority = 10                        #    ackermann_msgs/msg/AckermannDriveStamped
timeout_ms = 200.0

[[ros2.controllers]]
id = "safety"
topic = "/safety/cmd_vel"
type = "geometry_msgs/msg/Twist"
priority = 100
timeout_ms = 200.0
"""


@dataclass(frozen=True, slots=True)
class Ros2ControllerTopic:
    """One controller's command topic (twist_mux's ``topics`` entry)."""

    id: str
    topic: str
    type: str = "geometry_msgs/msg/Twist"
    priority: int = 0
    timeout_ms: float = 0.0  # 0: limits.command_max_age_ms


@dataclass(frozen=True, slots=True)
class Ros2Config:
    """The ``[ros2]`` section of the bridge config."""

    enabled: bool = False
    domain_id: int = 0
    node: str = "rta_bridge"
    namespace: str = ""
    odometry: str = "/odom"
    scene: str = "/rta/scene"
    scene_max_age_ms: float = 500.0
    verdicts: str = "/rta/verdicts"
    verdicts_max_age_ms: float = 500.0
    kinematics: str = ""  # rta_msgs/msg/Kinematics ("": the observation carries none)
    kinematics_max_age_ms: float = 200.0
    output: str = "/cmd_vel"
    output_type: str = "geometry_msgs/msg/Twist"
    output_frame_id: str = ""  # header.frame_id when a stamped output is built
    status: str = "/rta/status"
    lock: str = ""  # std_msgs/msg/Bool: true = locked ("": no lock topic)
    qos_depth: int = 10
    fallback: dict[str, float] = field(default_factory=dict)
    controllers: list[Ros2ControllerTopic] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class BridgeSettings:
    """What the ROS 2 transport reads of the rest of the bridge config."""

    command_max_age_ms: float
    max_payload_bytes: int
    monitors: tuple[str, ...]
    lock_key: str = ""  # the bridge's JSON lock key ([lock] key): one lock input at most


def settings(cfg: Any) -> BridgeSettings:
    """From the bridge's config object (``rta_sdk.integrations.zenoh.config.BridgeConfig``;
    read by attribute, so this package does not import the zenoh one)."""
    lim = cfg.limits
    return BridgeSettings(
        float(lim.command_max_age_ms), int(lim.max_payload_bytes),
        tuple(cfg.observation.monitors), str(cfg.lock.key),
    )


def parse_ros2(table: Any) -> Ros2Config:
    """The ``[ros2]`` table as a :class:`Ros2Config`; ConfigError names what is wrong."""
    if not isinstance(table, dict):
        raise ConfigError(f"ros2: expected a table, got {type(table).__name__}")
    return parse_dataclass(Ros2Config, table, "ros2")
