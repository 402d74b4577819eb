"""The signal map: which CAN signals become which observation fields (TOML).

```toml
[dbc]
path = "toyota.dbc"        # relative paths are relative to the map file
strict = false

[step]
rate_hz = 20.0             # the arbiter steps at this rate of log (or bus) time

[[signals]]
name = "speed"             # the source's name
message = "SPEED"          # a DBC message and signal ...
signal = "SPEED"
unit_factor = 0.2777778    # DBC unit (km/h) -> SI (m/s)
role = "speed"             # speed | feature | failure
max_age_ms = 100.0
checksum = "toyota"        # none | toyota: checked on the message's last byte
counter = ""               # name of a counter signal in the message, checked to advance

[[signals]]
name = "wheel_fl"          # ... or a raw id with a byte layout
id = 0xB0
start_byte = 0
length = 2
byteorder = "big"
factor = 0.01              # raw -> unit
unit_factor = 0.2777778
role = "speed"

[[commands]]               # which frames are each controller's command frames
controller = "performant"
ids = [0x2E4]

[features]                 # constant schema features not on the bus
road_type = 0.0
```
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from rta_sdk import ConfigError, RtaConfig, load_config
from rta_sdk.config import InputConfig, parse_dataclass, read_toml


@dataclass(frozen=True, slots=True)
class DbcConfig:
    path: str = ""
    strict: bool = False


@dataclass(frozen=True, slots=True)
class StepConfig:
    rate_hz: float = 20.0


@dataclass(frozen=True, slots=True)
class SignalConfig:
    name: str
    role: Literal["speed", "feature", "failure"] = "speed"
    message: str = ""
    signal: str = ""
    id: int = -1
    start_byte: int = 0
    length: int = 2
    byteorder: Literal["big", "little"] = "big"
    signed: bool = False
    factor: float = 1.0
    offset: float = 0.0
    unit_factor: float = 1.0
    feature: str = ""  # for role feature / failure: the schema feature it sets
    max_age_ms: float = 200.0
    safety_relevant: bool = True
    checksum: Literal["none", "toyota"] = "none"
    counter: str = ""


@dataclass(frozen=True, slots=True)
class CommandConfig:
    controller: str
    ids: list[int]


@dataclass(frozen=True, slots=True)
class SignalMap:
    dbc: DbcConfig = field(default_factory=DbcConfig)
    step: StepConfig = field(default_factory=StepConfig)
    signals: list[SignalConfig] = field(default_factory=list)
    commands: list[CommandConfig] = field(default_factory=list)
    features: dict[str, float] = field(default_factory=dict)
    base_dir: str = "."


def load_map(path: str | Path) -> SignalMap:
    p = Path(path)
    data = read_toml(p)
    data["base_dir"] = str(p.parent)
    m = parse_dataclass(SignalMap, data)
    problems = []
    for i, s in enumerate(m.signals):
        if not s.message and s.id < 0:
            problems.append(f"signals[{i}]: give message + signal (DBC) or id + byte layout")
        if s.message and not s.signal:
            problems.append(f"signals[{i}].signal: missing for message {s.message!r}")
        if s.role in ("feature", "failure") and not s.feature:
            problems.append(f"signals[{i}].feature: required for role {s.role!r}")
        if s.length < 1 or s.length > 8 or s.start_byte < 0 or s.start_byte + s.length > 64:
            problems.append(f"signals[{i}]: byte layout outside the frame")
        if s.max_age_ms <= 0:
            problems.append(f"signals[{i}].max_age_ms: must be > 0")
    if m.step.rate_hz <= 0:
        problems.append("step.rate_hz: must be > 0")
    if problems:
        raise ConfigError([f"{p}: {x}" for x in problems])
    return m


def arbiter_config(m: SignalMap, base: RtaConfig | None = None) -> RtaConfig:
    """``base`` (default: the default config) with every mapped signal as a monitored
    input: its ``max_age_ms`` and whether it is safety-relevant."""
    import dataclasses

    cfg = base or load_config()
    inputs = [InputConfig(s.name, s.max_age_ms, s.safety_relevant) for s in m.signals]
    return dataclasses.replace(cfg, monitors=dataclasses.replace(cfg.monitors, inputs=inputs))


def resolve(m: SignalMap, rel: str) -> Path:
    q = Path(rel)
    return q if q.is_absolute() else Path(m.base_dir) / q
