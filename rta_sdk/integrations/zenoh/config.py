"""Bridge configuration (TOML), typed and validated like the arbiter's."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from rta_sdk import ConfigError
from rta_sdk.config import parse_dataclass, read_toml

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

[keys]
observation = "rta/vehicle/observation"       # JSON, schema rta.observation v1
command_prefix = "rta/controller"             # <prefix>/<controller id>/command
output = "rta/actuator/command"               # the forwarded command, schema rta.output v1
records = "rta/bridge/records"                # decision records (JSON)
status = "rta/bridge/status"                  # published at status_hz, and a queryable
liveliness = "rta/bridge/alive"

[limits]
rate_hz = 50.0                   # the arbiter also steps at this rate without new input
observation_max_age_ms = 200.0   # older (or never received): fail closed to safety
command_max_age_ms = 100.0       # an older command is never forwarded
max_payload_bytes = 65536
ring_size = 8                    # latest-wins buffer per input key
status_hz = 5.0

[fallback]
# published on the output key when the safety controller's own commands are stale
payload = '{"type": "stop", "decel_mps2": 3.0}'

[arbiter]
config = ""                      # arbiter TOML (empty: the defaults)
records_path = ""                # also write decision records to this file
"""


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    mode: Literal["router", "peer", "client"] = "router"
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    config_file: str = ""


@dataclass(frozen=True, slots=True)
class KeysConfig:
    observation: str = "rta/vehicle/observation"
    command_prefix: str = "rta/controller"
    output: str = "rta/actuator/command"
    records: str = "rta/bridge/records"
    status: str = "rta/bridge/status"
    liveliness: str = "rta/bridge/alive"


@dataclass(frozen=True, slots=True)
class LimitsConfig:
    rate_hz: float = 50.0
    observation_max_age_ms: float = 200.0
    command_max_age_ms: float = 100.0
    max_payload_bytes: int = 65536
    ring_size: int = 8
    status_hz: float = 5.0


@dataclass(frozen=True, slots=True)
class FallbackConfig:
    payload: str = '{"type": "stop", "decel_mps2": 3.0}'


@dataclass(frozen=True, slots=True)
class ArbiterSection:
    config: str = ""
    records_path: str = ""


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    keys: KeysConfig = field(default_factory=KeysConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    fallback: FallbackConfig = field(default_factory=FallbackConfig)
    arbiter: ArbiterSection = field(default_factory=ArbiterSection)
    base_dir: str = "."


def load_bridge_config(path: str | Path | None) -> BridgeConfig:
    if path is None:
        data = tomllib.loads(DEFAULT_CONFIG)
        base = "."
    else:
        p = Path(path)
        data = read_toml(p)
        base = str(p.parent)
    data["base_dir"] = base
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
    import json

    try:
        json.loads(cfg.fallback.payload)
    except json.JSONDecodeError as exc:
        errs.append(f"fallback.payload: not JSON ({exc.msg})")
    if errs:
        raise ConfigError(errs)
    return cfg
