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
max_age_ms = 100.0         # rule of thumb: 2-3 periods of its message (docs/can.md)
checksum = "toyota"        # none | toyota | honda | a plug-in (checks.py), per frame
counter = ""               # a counter signal of the message: a repeated value is rejected
noise_mps = 0.316          # the source's noise for the speed check (1 sigma) [m/s]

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

[speed_check]              # the Kalman speed check (rta_sdk._monitors.kalman)
max_gap_s = 0.5            # no speed sample for longer: UNKNOWN, then re-initialised

[gateway]                  # the live gateway only
max_command_age_ms = 100.0
timestamps = "host"        # host: frame timestamps on the host's clock; device: own clock
```

A shipped map is loaded by name (``load_map("honda_speed")``) through importlib.resources,
so it works from any install (zip included); its DBC comes with it.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from rta_sdk import ConfigError, RtaConfig, load_config
from rta_sdk.adapters import InputConfig, bounded, parse_dataclass

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PACKAGE = "rta_sdk.integrations.can"
SHIPPED = {"toyota_speed": "toyota_speed.toml", "honda_speed": "honda_speed.toml"}
DEFAULT_MAP = "toyota_speed"
_RESOURCE = "resource:"  # base_dir of a shipped map: inside the package


@dataclass(frozen=True, slots=True)
class DbcConfig:
    path: str = ""
    strict: bool = False


@dataclass(frozen=True, slots=True)
class StepConfig:
    rate_hz: float = bounded(20.0, gt=0)
    # rate: the arbiter steps at rate_hz; message: once per frame of this DBC message (a
    # simulator in lock-step sends it last in each step)
    on: Literal["rate", "message"] = "rate"
    message: str = ""


@dataclass(frozen=True, slots=True)
class SignalConfig:
    name: str
    # speed | feature | failure; and for a simulator on the bus: monitor (a verdict code:
    # 0 OK, 1 WARNING, 2 CRITICAL, 3 UNKNOWN, anything else absent), input_age (the age
    # [ms] of the arbiter input named by `input`, measured by the sender), time (the
    # sender's clock [s]), segment, segment_remaining (the route position [m]), sequence
    # (the sender's step counter, echoed in the gateway's decision message)
    role: Literal[
        "speed", "feature", "failure", "monitor", "input_age", "time", "segment",
        "segment_remaining", "sequence",
    ] = "speed"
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
    input: str = ""  # for role input_age: the arbiter input whose age it carries
    max_age_ms: float = bounded(200.0, gt=0)
    safety_relevant: bool = True
    checksum: str = "none"  # a name in checks.checksum_names()
    counter: str = ""  # a counter signal of the same DBC message
    noise_mps: float = bounded(0.316, gt=0)  # 1 sigma, for the speed check [m/s]


@dataclass(frozen=True, slots=True)
class CommandConfig:
    controller: str
    ids: list[int]


@dataclass(frozen=True, slots=True)
class SpeedCheckConfig:
    """The Kalman speed check's settings (see :mod:`rta_sdk._monitors.kalman`)."""

    # sigma of the white-noise acceleration (q = sigma^2)
    accel_noise_mps2: float = bounded(2.45, gt=0)
    window: int = bounded(20, ge=2)
    stuck_s: float = bounded(1.0, gt=0)
    stuck_motion_mps: float = bounded(0.5, gt=0)
    # a wheel reading 0 below this fused speed is under its range, not stuck (a stop)
    stop_floor_mps: float = bounded(1.5, ge=0, le=5.0)
    max_gap_s: float = bounded(0.5, gt=0)
    noise_frac: float = bounded(0.01, ge=0, lt=1)  # noise growing with speed (tyre radius, ...)
    resync_s: float = bounded(0.25, gt=0)
    enabled: bool = True  # false: the speed is the median of the fresh sources, unchecked


@dataclass(frozen=True, slots=True)
class GatewayConfig:
    """The live gateway's settings (see :mod:`.gateway`)."""

    max_command_age_ms: float = bounded(100.0, gt=0)
    timestamps: Literal["host", "device"] = "host"
    # device timestamps: offset = min delay over this window
    offset_window_s: float = bounded(10.0, gt=0)
    # host timestamps: a frame from further ahead is counted
    max_clock_ahead_ms: float = bounded(5.0, gt=0)
    # host: the gateway's own monotonic clock; frames: simulation time, the value of the
    # role-time signal (needs step.on = "message"): receive times, ages and the arbiter's
    # time all read it
    clock: Literal["host", "frames"] = "host"
    # a DBC message the gateway sends on the output bus after each step: who is in charge,
    # who warms up, the control action (signals: T_S, OBS_SEQ, CONTROLLER, SHADOW, SWITCHED,
    # SWITCH_KIND, REASON, HAS_CAP, SPEED_CAP, DECEL; docs/sim-wire.md)
    decision_message: str = ""
    # a command frame must decode as its DBC message (its length, finite values within the
    # signals' minimum and maximum): otherwise it is dropped (bad-command:<controller>), not
    # forwarded, and does not count as a fresh command of its controller
    check_commands: bool = False


@dataclass(frozen=True, slots=True)
class SignalMap:
    dbc: DbcConfig = field(default_factory=DbcConfig)
    step: StepConfig = field(default_factory=StepConfig)
    signals: list[SignalConfig] = field(default_factory=list)
    commands: list[CommandConfig] = field(default_factory=list)
    features: dict[str, float] = field(default_factory=dict)
    speed_check: SpeedCheckConfig = field(default_factory=SpeedCheckConfig)
    gateway: GatewayConfig = field(default_factory=GatewayConfig)
    base_dir: str = "."


def shipped_map(name: str) -> Traversable:
    """A map shipped with the package, by name (``toyota_speed``, ``honda_speed``)."""
    if name not in SHIPPED:
        raise ConfigError(f"map {name!r}: no such shipped map; shipped: {sorted(SHIPPED)}")
    return resources.files(PACKAGE) / "data" / SHIPPED[name]


def load_map(path: str | Path | Traversable) -> SignalMap:
    """Load a signal map: a TOML file, or a shipped map's name (see :data:`SHIPPED`).

    Every problem is reported at once, each prefixed with the file: what the parser checks
    (unknown keys, types, the ranges declared on the fields), then the rules across keys
    (:func:`_signal_problems`, :func:`_same_frame_checks`, :func:`_timing_problems`)."""
    origin, base, text = _map_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML ({exc})") from exc
    data["base_dir"] = base
    try:
        m = parse_dataclass(SignalMap, data)
    except ConfigError as exc:
        raise ConfigError([f"{origin}: {x}" for x in exc.problems]) from exc
    problems = _signal_problems(m) + _same_frame_checks(m) + _timing_problems(m)
    problems += [f"commands[{i}].ids: empty" for i, c in enumerate(m.commands) if not c.ids]
    if problems:
        raise ConfigError([f"{origin}: {x}" for x in problems])
    return m


def _map_text(path: str | Path | Traversable) -> tuple[str, str, str]:
    """(origin for messages, base folder of relative paths, the TOML text)."""
    if isinstance(path, str) and path in SHIPPED and not Path(path).exists():
        res = shipped_map(path)
        return f"{path} (shipped map)", f"{_RESOURCE}data", res.read_text("utf-8")
    if isinstance(path, (str, Path)):
        p = Path(path)
        if p.is_dir():
            raise ConfigError(f"{p}: is a directory, not a signal map")
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start})") from exc
        except OSError as exc:
            hint = ""
            if isinstance(path, str) and not p.suffix and p.parent == Path("."):
                # a bare name: a shipped map's, mistyped?
                import difflib

                close = difflib.get_close_matches(path, sorted(SHIPPED), n=1)
                hint = (f"; did you mean the shipped map {close[0]!r}?" if close else
                        f"; the shipped maps: {', '.join(sorted(SHIPPED))}")
            raise ConfigError(f"{p}: cannot read ({exc.strerror or exc}){hint}") from exc
        return str(p), str(p.parent), text
    return str(path), f"{_RESOURCE}data", path.read_text("utf-8")


def _signal_problems(m: SignalMap) -> list[str]:
    """What a signal needs beside its own keys' ranges: a unique name, a source (a DBC
    message or a byte layout inside the frame), what its role requires, known checks."""
    from .checks import checksum_names

    problems = []
    names = checksum_names()
    seen: dict[str, int] = {}
    for i, s in enumerate(m.signals):
        if s.name in seen:
            problems.append(f"signals[{i}].name: {s.name!r} also names signals[{seen[s.name]}]")
        seen.setdefault(s.name, i)
        if not s.message and s.id < 0:
            problems.append(f"signals[{i}]: give message + signal (DBC) or id + byte layout")
        if s.message and not s.signal:
            problems.append(f"signals[{i}].signal: missing for message {s.message!r}")
        if s.role in ("feature", "failure") and not s.feature:
            problems.append(f"signals[{i}].feature: required for role {s.role!r}")
        if s.role == "input_age" and not s.input:
            problems.append(f"signals[{i}].input: required for role 'input_age'")
        if s.length < 1 or s.length > 8 or s.start_byte < 0 or s.start_byte + s.length > 64:
            problems.append(f"signals[{i}]: byte layout outside the frame")
        if s.checksum not in names:
            problems.append(
                f"signals[{i}].checksum: unknown algorithm {s.checksum!r}; allowed names: {names}"
            )
        if s.counter and not s.message:
            problems.append(f"signals[{i}].counter: needs a DBC message (message + signal)")
    return problems


def _timing_problems(m: SignalMap) -> list[str]:
    """The step trigger and the gateway's clock agree with the signals."""
    problems = []
    if m.step.on == "message" and not m.step.message:
        problems.append("step.message: required with step.on = 'message'")
    if m.gateway.clock == "frames" and (
        m.step.on != "message" or not any(s.role == "time" for s in m.signals)
    ):
        problems.append(
            "gateway.clock = 'frames': needs step.on = 'message' and a role-time signal"
        )
    return problems


def _same_frame_checks(m: SignalMap) -> list[str]:
    """Signals of one frame share its checks: they must name the same checksum/counter."""
    out = []
    first: dict[str, tuple[int, SignalConfig]] = {}
    for i, s in enumerate(m.signals):
        key = f"message {s.message!r}" if s.message else f"id 0x{s.id:X}"
        if key not in first:
            first[key] = (i, s)
            continue
        j, o = first[key]
        for attr in ("checksum", "counter"):
            a, b = getattr(s, attr), getattr(o, attr)
            if a != b and a and b and "none" not in (a, b):
                out.append(
                    f"signals[{i}].{attr}: {a!r} but signals[{j}] of the same {key} says {b!r}"
                )
    return out


def arbiter_config(m: SignalMap, base: RtaConfig | None = None) -> RtaConfig:
    """``base`` (default: the default config) with every mapped signal as a monitored
    input: its ``max_age_ms`` and whether it is safety-relevant."""
    import dataclasses

    cfg = base or load_config()
    inputs = [InputConfig(s.name, s.max_age_ms, s.safety_relevant) for s in m.signals]
    # the base config's own inputs (a camera's), whose ages come in role-input_age signals
    names = {i.name for i in inputs}
    inputs += [i for i in cfg.monitors.inputs if i.name not in names]
    return dataclasses.replace(cfg, monitors=dataclasses.replace(cfg.monitors, inputs=inputs))


def resolve(m: SignalMap, rel: str) -> Path | Traversable:
    """A path named in the map (its DBC): relative to the map's file, or inside the
    package for a shipped map."""
    q = Path(rel)
    if q.is_absolute():
        return q
    if m.base_dir.startswith(_RESOURCE):
        res = resources.files(PACKAGE)
        for part in (*m.base_dir[len(_RESOURCE) :].split("/"), *q.parts):
            res = res / part
        return res
    return Path(m.base_dir) / q
