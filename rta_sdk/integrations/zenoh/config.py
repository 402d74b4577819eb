"""Bridge configuration (TOML), typed and validated like the arbiter's."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from rta_sdk import ConfigError
from rta_sdk.adapters import parse_dataclass, read_toml

from .smoothing import SmoothingConfig, smoothing_problems

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DEFAULT_CONFIG = """# rta bridge default configuration (rta bridge --print-default-config)

[zenoh]
mode = "router"                  # router (no zenohd needed) | peer | client (connect to a router)
listen = ["tcp/127.0.0.1:7447"]
connect = []
multicast_scouting = false
config_file = ""                 # a zenoh JSON5 config applied first: TLS, authentication, ACL
allow_open_network = false       # true: accept listening beyond loopback without config_file
                                 # (anyone on that network can publish commands)

[keys]
observation = "rta/vehicle/observation"       # JSON, schema rta.observation v1
command_prefix = "rta/controller"             # <prefix>/<controller id>/command
output = "rta/actuator/command"               # the forwarded command, schema rta.output v1
records = "rta/bridge/records"                # decision records (JSON)
status = "rta/bridge/status"                  # published at status_hz, and a queryable
liveliness = "rta/bridge/alive"
decisions = ""                   # when set: every step's decision (controller, shadow,
                                 # control action) as JSON, for controllers that warm up
                                 # in shadow mode and actuators that apply the speed cap

[limits]
rate_hz = 50.0                   # with no observation for 1/rate_hz, the arbiter steps anyway
observation_max_age_ms = 200.0   # older (or never received): fail closed to safety
command_max_age_ms = 100.0       # an older command is never forwarded
max_payload_bytes = 65536        # larger messages are rejected before they are decoded
max_depth = 16                   # deepest nesting of a command object
ring_size = 64                   # bounded buffer per input key (oldest dropped, counted):
                                 # 64 ms of stall at 1 kHz
status_hz = 5.0

[clock]
# bridge: the bridge's own monotonic clock (deployments). observation: simulation time, the
# observations' t_s (required then) through a manual clock: receive times, input ages, the
# arbiter's time and the records all read the latest observation's t_s, and no tick steps
# the arbiter between observations (a simulator in lock-step, docs/sim-wire.md)
source = "bridge"

[observation]
# the verdict names the vehicle may report in "monitors"; any other name is rejected
# (the arbiter fails closed when a monitor it has seen goes missing, so one stray
# message must not be able to add a name)
monitors = ["occlusion"]

[fallback]
# published on the output key when the safety controller's own commands are stale
payload = '{"type": "stop", "decel_mps2": 3.0}'

[lock]
# a lock / e-stop input (docs/bridge.md, "Lock"): while locked the safety controller drives,
# forced at once and held until released, over every other input
key = ""                         # empty: no lock input; e.g. "rta/operator/lock" (rta.lock v1)
max_age_ms = 0.0                 # 0: latched (locked until an unlock message); > 0: a
                                 # heartbeat: no lock message for this long counts as locked
publish = "safety"               # while locked: "safety" forwards the safety controller's
                                 # commands; "fallback" publishes the fallback payload

[smoothing]
# rate limits on the forwarded command at a switch (docs/bridge.md, "Smoothing"); off while
# no field is named. Each field: a dotted path to a number of the command ("accel_mps2";
# ROS 2: a field of the output type, "linear.x"), max_rate [units/s], max_rate_change
# [units/s^2] (0: none). The fallback and emergency switches are never smoothed.
window_s = 2.0                   # the longest a smoothing lasts after a switch
switches = "reverse"             # "reverse": towards the performant controller only; "all"
# [[smoothing.fields]]
# path = "accel_mps2"
# max_rate = 2.0
# max_rate_change = 4.0

[arbiter]
config = ""                      # arbiter TOML (empty: the defaults); an empty
                                 # switching.initial_controller means the safety controller
records_path = ""                # also append decision records to this file (relative
                                 # paths: to this file's folder)
schema = ""                      # the feature schema: "" the default (AV) schema;
                                 # "model-set" the schema in the manifest of the arbiter
                                 # config's surrogate.model_set (e.g. the highway testbed's)

[ros2]
# ROS 2 messages over rmw_zenoh instead of the JSON keys (extra ros2, docs/ros2.md):
# observations from nav_msgs/Odometry + rta_msgs/Scene + diagnostic_msgs/DiagnosticArray,
# commands per controller topic, one output topic, status as DiagnosticStatus
enabled = false
"""


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    mode: Literal["router", "peer", "client"] = "router"
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    config_file: str = ""
    allow_open_network: bool = False


@dataclass(frozen=True, slots=True)
class KeysConfig:
    observation: str = "rta/vehicle/observation"
    command_prefix: str = "rta/controller"
    output: str = "rta/actuator/command"
    records: str = "rta/bridge/records"
    status: str = "rta/bridge/status"
    liveliness: str = "rta/bridge/alive"
    decisions: str = ""


@dataclass(frozen=True, slots=True)
class LimitsConfig:
    rate_hz: float = 50.0
    observation_max_age_ms: float = 200.0
    command_max_age_ms: float = 100.0
    max_payload_bytes: int = 65536
    max_depth: int = 16
    ring_size: int = 64
    status_hz: float = 5.0


@dataclass(frozen=True, slots=True)
class ClockConfig:
    source: Literal["bridge", "observation"] = "bridge"


@dataclass(frozen=True, slots=True)
class ObservationSection:
    monitors: list[str] = field(default_factory=lambda: ["occlusion"])


@dataclass(frozen=True, slots=True)
class FallbackConfig:
    payload: str = '{"type": "stop", "decel_mps2": 3.0}'


@dataclass(frozen=True, slots=True)
class LockConfig:
    key: str = ""
    max_age_ms: float = 0.0
    publish: Literal["safety", "fallback"] = "safety"


@dataclass(frozen=True, slots=True)
class ArbiterSection:
    config: str = ""
    records_path: str = ""
    schema: Literal["", "model-set"] = ""


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    keys: KeysConfig = field(default_factory=KeysConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    clock: ClockConfig = field(default_factory=ClockConfig)
    observation: ObservationSection = field(default_factory=ObservationSection)
    fallback: FallbackConfig = field(default_factory=FallbackConfig)
    lock: LockConfig = field(default_factory=LockConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    arbiter: ArbiterSection = field(default_factory=ArbiterSection)
    # the transport plug-ins' sections, by plug-in name: a top-level table named like a
    # plug-in of the entry-point group rta_sdk.bridge_transports (``[ros2]``: docs/ros2.md)
    # holds its options, checked by the plug-in that reads them
    transports: dict[str, dict[str, Any]] = field(default_factory=dict)
    base_dir: str = "."

    @property
    def ros2(self) -> dict[str, Any]:
        """The ``[ros2]`` section (deprecated attribute: use ``transports["ros2"]``)."""
        return self.transports.get("ros2", {})


TRANSPORTS_GROUP = "rta_sdk.bridge_transports"


def transport_names() -> frozenset[str]:
    """The names of the installed transport plug-ins (entry points; their extras may be
    missing: a name is known from the package's metadata alone)."""
    from importlib import metadata

    return frozenset(ep.name for ep in metadata.entry_points(group=TRANSPORTS_GROUP))


_LOCAL_HOSTS = ("localhost", "::1", "[::1]")


def is_local_endpoint(endpoint: str) -> bool:
    """Whether a zenoh endpoint (``tcp/127.0.0.1:7447``, ``tls/[::1]:0``,
    ``unixsock-stream//tmp/s``) can only be reached from this machine."""
    proto, _, rest = endpoint.partition("/")
    if proto.startswith("unixsock") or proto == "vsock":
        return True
    host = rest.split("#", 1)[0].split("?", 1)[0]
    host = host.rsplit(":", 1)[0] if ":" in host else host
    return host in _LOCAL_HOSTS or host.startswith("127.")


def exposed_endpoints(cfg: BridgeConfig) -> list[str]:
    """The ``listen`` endpoints reachable beyond loopback."""
    return [e for e in cfg.zenoh.listen if not is_local_endpoint(e)]


def _no_constant(name: str) -> object:
    raise ValueError(f"{name} is not a JSON number")


def load_bridge_config(path: str | Path | None) -> BridgeConfig:
    if path is None:
        data = tomllib.loads(DEFAULT_CONFIG)
        base = "."
    else:
        p = Path(path)
        data = read_toml(p)
        base = str(p.parent)
    data["base_dir"] = base
    # a transport plug-in's own section: taken out before the bridge's keys are checked
    plugins = transport_names()
    data["transports"] = {k: data.pop(k) for k in list(data) if k in plugins}
    cfg = parse_dataclass(BridgeConfig, data)
    lim = cfg.limits
    errs = []
    for name in ("rate_hz", "observation_max_age_ms", "command_max_age_ms", "status_hz"):
        if getattr(lim, name) <= 0:
            errs.append(f"limits.{name}: must be > 0")
    if lim.ring_size < 1:
        errs.append("limits.ring_size: must be >= 1")
    if lim.max_payload_bytes < 64:
        errs.append("limits.max_payload_bytes: must be >= 64")
    if lim.max_depth < 1:
        errs.append("limits.max_depth: must be >= 1")
    if not 0 <= cfg.lock.max_age_ms <= 60_000:  # NaN fails too
        errs.append(f"lock.max_age_ms: must be in [0, 60000] (0: latched), got "
                    f"{cfg.lock.max_age_ms!r}")
    errs += smoothing_problems(cfg.smoothing)
    if cfg.lock.key and cfg.lock.key in (cfg.keys.observation, cfg.keys.output):
        errs.append(f"lock.key: {cfg.lock.key!r} is already the observation or output key")
    open_ = exposed_endpoints(cfg)
    if open_ and not cfg.zenoh.config_file and not cfg.zenoh.allow_open_network:
        errs.append(
            f"zenoh.listen: {', '.join(open_)} can be reached beyond this machine and no "
            "zenoh.config_file (access control, authentication, TLS) is given: anyone on that "
            "network could publish observations and commands. Listen on 127.0.0.1, give a "
            "zenoh.config_file (docs/bridge.md, Security), or set zenoh.allow_open_network = "
            "true to accept it"
        )
    for i, name in enumerate(cfg.observation.monitors):
        if not name or len(name) > 64:
            errs.append(f"observation.monitors[{i}]: a name of 1-64 characters")
    try:
        fb = json.loads(cfg.fallback.payload, parse_constant=_no_constant)
        if not isinstance(fb, dict):
            errs.append("fallback.payload: must be a JSON object")
    except ValueError as exc:
        errs.append(f"fallback.payload: not JSON ({exc})")
    if errs:
        raise ConfigError(errs)
    return cfg
