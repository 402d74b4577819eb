"""Typed, validated configuration.

TOML at the edge, frozen dataclasses inside. :func:`load_config` rejects unknown keys with
their dotted path and the allowed names, checks types, ranges and cross-field rules, and
reports every problem at once in a :class:`~rta_sdk._errors.ConfigError`. Units are in the
field names (``_ms``, ``_s``, ``_mps``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import types
import typing
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from ._errors import ConfigError
from ._schema import FeatureSchema, av_schema
from ._strategies import STRATEGY_TABLE

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

STRATEGIES = tuple(STRATEGY_TABLE)  # the names, in the table's order (strategies.py)


@dataclass(frozen=True, slots=True)
class Bound:
    """A numeric key's allowed range, declared once in its field's metadata (``bounded``) and
    checked for parsed and typed configs alike by :func:`_check_bounds`."""

    gt: float | None = None
    ge: float | None = None
    le: float | None = None
    lt: float | None = None

    def problem(self, value: float) -> str | None:
        lo_ok = (self.gt is None or value > self.gt) and (self.ge is None or value >= self.ge)
        hi_ok = (self.le is None or value <= self.le) and (self.lt is None or value < self.lt)
        if lo_ok and hi_ok:
            return None  # NaN fails every comparison above: reported
        lo = (f"({self.gt:g}" if self.gt is not None
              else f"[{self.ge:g}" if self.ge is not None else "")
        hi = (f"{self.le:g}]" if self.le is not None
              else f"{self.lt:g})" if self.lt is not None else "")
        if lo and hi:
            return f"must be in {lo}, {hi}, got {value!r}"
        if lo:
            return f"must be {'>' if lo[0] == '(' else '>='} {lo[1:]}, got {value!r}"
        return f"must be {'<=' if hi[-1] == ']' else '<'} {hi[:-1]}, got {value!r}"


def bounded(default: Any, *, gt: float | None = None, ge: float | None = None,
            le: float | None = None, lt: float | None = None) -> Any:
    """A dataclass field with a default whose value must lie in a range (None, where the type
    allows it, is the key left out). A required field: ``field(metadata={"bound": ...})``.
    Checked by :func:`parse_dataclass` and for the arbiter's config by every loader."""
    return field(default=default, metadata={"bound": Bound(gt, ge, le, lt)})


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    id: str
    role: Literal["performant", "intermediate", "safety"]
    max_speed_mps: float | None = bounded(None, gt=0, le=150.0)


@dataclass(frozen=True, slots=True)
class RewardConfig:
    """Weights of R = a1*lp - a2*lf [- a3*lc on reverse switches] (paper, section 2.2)."""

    a1: float = bounded(1.0, ge=0)
    a2: float = bounded(1.0, gt=0)  # no collision term: the planner ignores risk
    a3: float = bounded(0.5, ge=0)
    # m_s: most switches possible in the planning horizon
    max_switches: int = bounded(10, ge=1, le=1000)


@dataclass(frozen=True, slots=True)
class EventsConfig:
    """Event detection: what counts as a change (noise below these never makes an event)."""

    # change of any temporal feature since the last event [feature units]
    weather_step: float = bounded(5.0, gt=0)
    traffic_level_edges: list[float] = field(default_factory=lambda: [2.5, 5.5])
    # [traffic units] beyond an edge before the level changes
    traffic_hysteresis: float = bounded(0.5, ge=0)
    monitor_events: bool = True
    # while a rung other than the performant one drives, with no handover or search pending,
    # make a TIMER event after this long without any other event, so that the reverse switch
    # is reconsidered in a scene that does not change (None: only the paper's events)
    redecide_s: float | None = bounded(10.0, gt=0, le=3600.0)


@dataclass(frozen=True, slots=True)
class ForbidRule:
    """Reverse switches are forbidden where ``feature`` takes one of ``values``."""

    feature: str
    values: list[float]


def _default_forbid() -> list[ForbidRule]:
    # Proxies for intersections / roundabouts / lane changes on the inferred AV labels:
    # traffic signs present (signalised junctions) and the highest curvature class.
    return [ForbidRule("traffic_signs", [1.0]), ForbidRule("road_curvature", [2.0])]


@dataclass(frozen=True, slots=True)
class SwitchingConfig:
    domain_rules: bool = True
    forbid: list[ForbidRule] = field(default_factory=_default_forbid)
    handover_speed_mps: float = bounded(10.0, gt=0, le=150.0)
    warmup_s: float = bounded(1.0, ge=0, le=60.0)
    handover_timeout_s: float = bounded(30.0, gt=0, le=600.0)
    forward_decel_mps2: float = bounded(3.0, gt=0, le=15.0)
    forward_speed_cap_mps: float | None = bounded(None, gt=0, le=150.0)
    # the authors' code: 5 s without controller selection
    startup_hold_s: float = bounded(0.0, ge=0, le=300.0)
    initial_controller: str = ""  # empty: the first (performant) controller


@dataclass(frozen=True, slots=True)
class PlanningConfig:
    budget_ms: float = bounded(20.0, gt=0, le=60_000.0)  # total compute per reverse decision
    max_iterations: int = bounded(500, ge=1, le=10_000_000)
    # planning done inside one step(), after the forward decision
    slice_ms: float = bounded(2.0, gt=0, le=60_000.0)
    # while no decision is planned: score-table prefetch for the next one, inside step()
    # after the decision, at most this long per step (0: only in Arbiter.think's idle time)
    prefetch_ms: float = bounded(1.0, ge=0, le=60_000.0)
    c_uct: float = bounded(math.sqrt(2.0), ge=0)
    gamma: float = bounded(0.9, gt=0, le=1)
    # gamma**(duration/tau) instead of per step
    time_discount_tau_s: float | None = bounded(None, gt=0)
    horizon_scenes: int = bounded(3, ge=1, le=64)
    tau_q_s: float = bounded(20.0, gt=0, le=3600.0)
    max_depth: int = bounded(16, ge=1, le=1024)
    default_segment_m: float = bounded(50.0, gt=0, le=100_000.0)
    seed: int = 0
    # search implementation: "auto" (the compiled kernel where numba is installed, else the
    # interpreted search), "python" or "numba" (fails without the `fast` extra)
    kernel: Literal["auto", "python", "numba"] = "auto"
    # exploration scaled to the returns: Q normalised by the tree's value range ("minmax")
    # or plain UCT on raw values ("none", c_uct then assumes returns in [0, 1])
    value_normalisation: Literal["minmax", "none"] = "minmax"
    max_tree_nodes: int = bounded(100_000, ge=1, le=100_000_000)  # nodes below the root, at most
    max_score_cells: int = 131_072  # score-table cells kept (least recently used dropped)
    # kernel: weather queries around the root filled on a miss
    fill_weather_steps: int = bounded(4, ge=0)
    # kernel: surrogate rows per fill, at most
    max_fill_rows: int = bounded(8192, ge=1, le=1_000_000)
    # interpreted search: pause Python's cyclic GC during a search (process-wide: off
    # unless the host application wants it; the kernel's tree holds no Python objects)
    pause_gc: bool = False


@dataclass(frozen=True, slots=True)
class InputConfig:
    name: str
    max_age_ms: float = field(metadata={"bound": Bound(gt=0, le=60_000.0)})
    safety_relevant: bool = True


@dataclass(frozen=True, slots=True)
class BankMonitorConfig:
    """An in-process monitor, built by name from the built-in table or an entry point."""

    name: str  # its verdict's name in the monitor state and the records
    kind: str  # built-in (occlusion, blur, ood, kalman-speed, ...) or entry-point name
    component: str = ""  # failure feature its permanent faults set in Phi; empty: none
    # its sample's maximum age; None: monitors.sample_max_age_ms
    max_age_ms: float | None = bounded(None, gt=0, le=60_000.0)
    options: dict[str, Any] = field(default_factory=dict)  # keyword arguments of its factory


@dataclass(frozen=True, slots=True)
class MonitorsConfig:
    unknown_policy: Literal["fail-closed", "ignore"] = "fail-closed"
    warning_forces_switch: bool = False
    inputs: list[InputConfig] = field(default_factory=list)
    # verdicts that must arrive with every observation; a missing one is UNKNOWN
    expected: list[str] = field(default_factory=list)
    bank: list[BankMonitorConfig] = field(default_factory=list)
    # a bank monitor with no newer sample is UNKNOWN
    sample_max_age_ms: float = bounded(500.0, gt=0, le=60_000.0)
    # a bank fault persisting this long is permanent (Phi)
    permanent_after_s: float = bounded(5.0, ge=0, le=3600.0)


@dataclass(frozen=True, slots=True)
class SurrogateConfig:
    kind: Literal["onnx", "table"] = "onnx"
    models_dir: str = ""  # empty: $RTA_MODELS_DIR, else the models shipped with the SDK
    model_set: str = ""  # a shipped model set (rta_sdk/models/<set>); empty: the default set
    out_of_domain: Literal["fail-closed", "warn"] = "fail-closed"
    # lambda^p on one speed scale for all controllers, or each normalised by its own maximum
    performance_scale: Literal["common", "per-controller"] = "common"
    # how one row is scored on the forward path: onnxruntime (the reference), the compiled
    # evaluator of extra "fast" (an error where it cannot be used), or it where it can
    evaluator: Literal["onnxruntime", "compiled", "auto"] = "onnxruntime"


@dataclass(frozen=True, slots=True)
class RecordsConfig:
    path: str = ""  # empty: no records file
    mode: Literal["append", "truncate"] = "append"  # an existing file is kept or emptied
    flush: Literal["every", "interval"] = "every"
    flush_interval_ms: float = bounded(1000.0, gt=0, le=60_000.0)
    every_step: bool = False  # also record steps without event, switch or fault


@dataclass(frozen=True, slots=True)
class LimitsConfig:
    """Guard rails of the arbiter against hostile input and misbehaving plug-ins."""

    # a monitor/check/surrogate call or a planner slice overrun
    plugin_call_ms: float = bounded(100.0, gt=0, le=60_000.0)
    # distinct monitor names tracked; more is an invalid input
    max_monitor_names: int = bounded(64, ge=1, le=10_000)
    # a forward jump of t_s larger than this is rejected
    max_time_jump_s: float = bounded(60.0, gt=0, le=86_400.0)
    # rejected-time steps, increasing among themselves, that
    reanchor_after_steps: int = bounded(20, ge=1, le=10_000)
    # re-anchor the time line (a clock reset or one absurd timestamp cannot lock it forever)


@dataclass(frozen=True, slots=True)
class RssConfig:
    """Responsibility-Sensitive Safety (Shalev-Shwartz et al. 2017): the worst cases the safe
    distances assume. Brakes and accelerations are magnitudes [m/s^2]."""

    response_time_s: float = bounded(0.3, ge=0, le=5)  # rho of the ego
    other_response_time_s: float = bounded(0.3, ge=0, le=5)  # rho of the other road users
    # acceleration during the response time (0: none)
    accel_max_mps2: float = bounded(0.0, ge=0, le=10)
    # the least braking of a rear vehicle's proper response
    brake_min_mps2: float = bounded(6.0, ge=0.5, le=15)
    brake_max_mps2: float = bounded(8.0, ge=0.5, le=15)  # the hardest braking of a front vehicle
    # oncoming traffic: the braking of the one in its lane
    brake_min_correct_mps2: float = bounded(3.0, ge=0.5, le=15)
    lateral: bool = True  # also the lateral safe distance (a situation is dangerous only if
    # both distances are unsafe); false: longitudinal only, lateral overlap decides
    lat_accel_max_mps2: float = bounded(0.2, ge=0, le=5)
    lat_brake_min_mps2: float = bounded(0.8, ge=0.1, le=10)
    lat_margin_m: float = bounded(0.1, ge=0, le=5)  # mu, the lateral fluctuation margin [m]
    # the ego moves towards a vehicle beside or behind it (a cut-in of its own) when its
    # lateral speed in the lane frame towards it exceeds this [m/s]
    lat_speed_threshold_mps: float = bounded(0.2, ge=0, le=5)


@dataclass(frozen=True, slots=True)
class TtcConfig:
    """Time to collision over predicted footprints (oriented rectangles)."""

    horizon_s: float = bounded(1.5, ge=0.1, le=10)  # how far ahead footprints are predicted
    step_s: float = bounded(0.1, ge=0.01, le=1)  # prediction step
    margin_m: float = bounded(0.3, ge=0, le=5)  # clearance required around the ego's footprint [m]
    use_path: bool = True  # the ego along its planned path where the observation has one


@dataclass(frozen=True, slots=True)
class EnvelopeConfig:
    """The kinematic safety envelope of the forward switch (docs/safety-manual.md)."""

    checks: list[Literal["rss", "ttc"]] = field(default_factory=list)  # empty: no envelope
    rss: RssConfig = field(default_factory=RssConfig)
    ttc: TtcConfig = field(default_factory=TtcConfig)
    # the proper response to a conflict ahead: brake at least this hard [m/s^2]
    brake_mps2: float = bounded(6.0, ge=1, le=15)
    # the way back after an envelope-caused forward switch: "clear-hold" hands back once
    # every envelope check has been clear for return_hold_s (at any speed; where the domain
    # rules allow a reverse switch, unless return_domain_rules is false); "planner": as after
    # any forward switch
    return_rule: Literal["clear-hold", "planner"] = "clear-hold"
    return_hold_s: float = bounded(1.0, ge=0, le=60)
    return_domain_rules: bool = True
    # the arithmetic: "auto" (compiled with the `fast` extra where numba is installed, else
    # interpreted), "python" (the interpreted reference) or "numba" (fails without `fast`)
    kernel: Literal["auto", "python", "numba"] = "auto"


@dataclass(frozen=True, slots=True)
class RouteSegment:
    length_m: float = field(metadata={"bound": Bound(gt=0)})
    features: dict[str, float]


def route_from_labels(
    labels: Sequence[Sequence[float]],
    lengths_m: Sequence[float],
    names: Sequence[str] = ("road_type", "road_curvature", "traffic_signs", "traffic_density"),
) -> list[RouteSegment]:
    """A route from per-segment scene labels (the AV schema's four by default) and lengths."""
    return [
        RouteSegment(float(length), {n: float(v) for n, v in zip(names, lab)})
        for lab, length in zip(labels, lengths_m)
    ]


def _default_controllers() -> list[ControllerConfig]:
    return [
        ControllerConfig("performant", "performant", 8.0),
        ControllerConfig("safety", "safety", 5.0),
    ]


@dataclass(frozen=True, slots=True)
class RtaConfig:
    strategy: str = "dynamic-simplex"  # a name of rta_sdk._strategies.STRATEGY_TABLE
    controllers: list[ControllerConfig] = field(default_factory=_default_controllers)
    reward: RewardConfig = field(default_factory=RewardConfig)
    events: EventsConfig = field(default_factory=EventsConfig)
    switching: SwitchingConfig = field(default_factory=SwitchingConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    monitors: MonitorsConfig = field(default_factory=MonitorsConfig)
    surrogate: SurrogateConfig = field(default_factory=SurrogateConfig)
    records: RecordsConfig = field(default_factory=RecordsConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig)
    route: list[RouteSegment] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = _strip_none(dataclasses.asdict(self))
        return out

    def digest(self) -> str:
        """sha256 of the canonical JSON of the resolved config (goes into decision records)."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()


def _strip_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _strip_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_strip_none(v) for v in value]
    return value


def did_you_mean(value: object, choices: Sequence[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``choices`` to a mistyped string (difflib's
    ratio at least 0.6), else ""."""
    if not isinstance(value, str) or not choices:
        return ""
    import difflib

    close = difflib.get_close_matches(value, list(choices), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


T = TypeVar("T")


def _type_name(tp: Any) -> str:
    if tp is type(None):
        return "none"
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, path: str, errors: list[str]) -> Any:
    if tp is Any:
        return value  # free-form (plug-in options): checked by the plug-in's factory
    origin = get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, path, errors)
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            errors.append(f"{path}: {value!r} is not allowed; allowed values: {list(allowed)}"
                          f"{did_you_mean(value, [a for a in allowed if isinstance(a, str)])}")
        return value
    if origin is list:
        (item,) = get_args(tp)
        if not isinstance(value, list):
            errors.append(f"{path}: expected a list, got {type(value).__name__}")
            return []
        return [_convert(item, v, f"{path}[{i}]", errors) for i, v in enumerate(value)]
    if origin is dict:
        _, vt = get_args(tp)
        if not isinstance(value, Mapping):
            errors.append(f"{path}: expected a table, got {type(value).__name__}")
            return {}
        return {str(k): _convert(vt, v, f"{path}.{k}", errors) for k, v in value.items()}
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _build(tp, value, path, errors)
    if tp is bool:
        if not isinstance(value, bool):
            errors.append(f"{path}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            errors.append(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            errors.append(f"{path}: expected a number, got {value!r}")
            return value
        if not math.isfinite(float(value)):
            errors.append(f"{path}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            errors.append(f"{path}: expected a string, got {value!r}")
        return value
    raise TypeError(f"config type {tp!r} not supported")  # programming error, not user input


def _build(cls: type[T], data: Any, path: str, errors: list[str]) -> T:
    where = path or "<root>"
    if not isinstance(data, Mapping):
        errors.append(f"{where}: expected a table, got {type(data).__name__}")
        return cls()
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    for key in unknown:
        p = f"{path}.{key}" if path else key
        errors.append(f"{p}: unknown key; allowed names: {sorted(fields)}"
                      f"{did_you_mean(key, list(fields))}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        p = f"{path}.{name}" if path else name
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], p, errors)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            errors.append(f"{p}: missing required key")
    try:
        return cls(**kwargs)
    except TypeError:
        return cls() if not errors else _placeholder(cls)


def _placeholder(cls: type[T]) -> T:
    try:
        return cls()
    except TypeError:
        return typing.cast(T, None)


def _parse_toml(text: str, origin: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML ({exc})") from exc
    except RecursionError:
        raise ConfigError(f"{origin}: not valid TOML (nested too deeply)") from None


def _read_text(path: str | Path) -> str:
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start})") from exc
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror or exc})") from exc


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a mapping; unreadable or invalid files raise ConfigError naming it."""
    return _parse_toml(_read_text(path), str(path))


def parse_dataclass(cls: type[T], data: Mapping[str, Any], path: str = "") -> T:
    """Build any config dataclass from a mapping with this module's checks (unknown keys
    with their path and the allowed names, types, Literals, the ranges of ``bounded``
    fields). For adapters' own configs."""
    errors: list[str] = []
    out = _build(cls, data, path, errors)
    if not errors:
        _check_bounds(out, path, errors)
    if errors:
        raise ConfigError(errors)
    return out


def _check_bounds(value: Any, path: str, errs: list[str]) -> None:
    """Every ``bounded`` field of a config tree (dataclasses, lists, tables), at its key path."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            v = getattr(value, f.name)
            p = f"{path}.{f.name}" if path else f.name
            bound: Bound | None = f.metadata.get("bound")
            if bound is not None and isinstance(v, (int, float)) and not isinstance(v, bool):
                prob = bound.problem(v)
                if prob:
                    errs.append(f"{p}: {prob}")
            _check_bounds(v, p, errs)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_bounds(v, f"{path}[{i}]", errs)


def _validate(cfg: RtaConfig, schema: FeatureSchema) -> list[str]:
    """Every rule across keys, after the build (types, Literals, unknown keys) succeeded; the
    numeric ranges of single keys are declared on their fields (``bounded``)."""
    errs: list[str] = []
    _check_bounds(cfg, "", errs)
    errs.extend(_validate_controllers(cfg.controllers))
    if list(cfg.events.traffic_level_edges) != sorted(cfg.events.traffic_level_edges):
        errs.append("events.traffic_level_edges: must be increasing")
    errs.extend(_validate_switching(cfg.switching, schema, [c.id for c in cfg.controllers]))
    p = cfg.planning
    if p.max_score_cells < 2 * (p.max_depth + p.max_fill_rows):
        # one iteration may miss at every step; the table must hold what it reads
        errs.append(
            f"planning.max_score_cells: must be >= 2 x (max_depth + max_fill_rows) = "
            f"{2 * (p.max_depth + p.max_fill_rows)}"
        )
    errs.extend(_validate_monitors(cfg.monitors, schema))
    errs.extend(_validate_envelope(cfg.envelope))
    errs.extend(_validate_route(cfg.route, schema))
    errs.extend(_validate_bounds(cfg))
    return errs


def _validate_controllers(ctrls: list[ControllerConfig]) -> list[str]:
    errs: list[str] = []
    if len(ctrls) < 2:
        errs.append("controllers: at least two controllers are required (performant ... safety)")
    ids = [c.id for c in ctrls]
    if len(set(ids)) != len(ids):
        errs.append(f"controllers: duplicate ids {ids}")
    if ctrls and ctrls[-1].role != "safety":
        errs.append("controllers: the last controller must have role 'safety'")
    if ctrls and ctrls[0].role != "performant":
        errs.append("controllers: the first controller must have role 'performant'")
    for i, c in enumerate(ctrls[1:-1], start=1):
        if c.role != "intermediate":
            errs.append(f"controllers[{i}].role: inner rungs must be 'intermediate'")
    errs.extend(f"controllers[{i}].id: must not be empty" for i, c in enumerate(ctrls) if not c.id)
    return errs


def _validate_route(route: list[RouteSegment], schema: FeatureSchema) -> list[str]:
    errs: list[str] = []
    for i, seg in enumerate(route):
        for name, value in seg.features.items():
            if name not in schema:
                errs.append(
                    f"route[{i}].features.{name}: not in the schema; "
                    f"allowed names: {list(schema.names)}"
                )
            elif prob := schema[name].problem(value):
                errs.append(f"route[{i}].features.{prob}")
    return errs


def _validate_switching(s: SwitchingConfig, schema: FeatureSchema, ids: list[str]) -> list[str]:
    errs: list[str] = []
    for i, rule in enumerate(s.forbid):
        if rule.feature not in schema:
            errs.append(
                f"switching.forbid[{i}].feature: {rule.feature!r} is not in the schema; "
                f"allowed names: {list(schema.names)}"
            )
            continue
        for value in rule.values:
            prob = schema[rule.feature].problem(value)
            if prob:
                errs.append(f"switching.forbid[{i}].values: {prob} (the rule could never match)")
    if s.initial_controller and s.initial_controller not in ids:
        errs.append(
            f"switching.initial_controller: {s.initial_controller!r} is not a controller id; "
            f"allowed values: {ids}"
        )
    if s.handover_timeout_s < s.warmup_s:
        errs.append(
            f"switching.handover_timeout_s: {s.handover_timeout_s:g} is shorter than "
            f"switching.warmup_s {s.warmup_s:g}; no handover could ever complete"
        )
    return errs


def _validate_monitors(m: MonitorsConfig, schema: FeatureSchema) -> list[str]:
    errs: list[str] = []
    seen: set[str] = set()
    for i, inp in enumerate(m.inputs):
        if inp.name in seen:
            errs.append(f"monitors.inputs[{i}].name: duplicate input {inp.name!r}")
        if not inp.name:
            errs.append(f"monitors.inputs[{i}].name: must not be empty")
        seen.add(inp.name)
    names: set[str] = set()
    for i, name in enumerate(m.expected):
        if not name or name in names:
            errs.append(f"monitors.expected[{i}]: empty or duplicate name {name!r}")
        names.add(name)
    for i, b in enumerate(m.bank):
        if not b.name or b.name in names:
            errs.append(f"monitors.bank[{i}].name: empty or duplicate name {b.name!r}")
        names.add(b.name)
        if b.component and b.component not in schema.failure:
            errs.append(
                f"monitors.bank[{i}].component: {b.component!r} is not a failure feature; "
                f"allowed values: {list(schema.failure)}"
            )
    if "freshness" in names:
        errs.append("monitors: the name 'freshness' is reserved for the input-freshness verdict")
    return errs


# the envelope's keys carry their plausible ranges ([low, high]) in their fields (bounded)
MAX_TTC_STEPS = 200  # ttc.horizon_s / ttc.step_s, at most


def _validate_envelope(e: EnvelopeConfig) -> list[str]:
    errs: list[str] = []
    if len(set(e.checks)) != len(e.checks):
        errs.append(f"envelope.checks: duplicate names {e.checks}")
    r = e.rss
    if r.brake_min_mps2 > r.brake_max_mps2:
        errs.append(
            f"envelope.rss.brake_min_mps2: {r.brake_min_mps2:g} exceeds "
            f"envelope.rss.brake_max_mps2 {r.brake_max_mps2:g}"
        )
    if e.brake_mps2 < r.brake_min_mps2:
        errs.append(
            f"envelope.brake_mps2: {e.brake_mps2:g} is below envelope.rss.brake_min_mps2 "
            f"{r.brake_min_mps2:g}, the braking the safe distances assume"
        )
    if e.ttc.step_s > 0 and e.ttc.horizon_s / e.ttc.step_s > MAX_TTC_STEPS:
        errs.append(
            f"envelope.ttc.step_s: {e.ttc.horizon_s / e.ttc.step_s:.0f} prediction steps over "
            f"envelope.ttc.horizon_s, at most {MAX_TTC_STEPS}"
        )
    return errs


def _validate_bounds(cfg: RtaConfig) -> list[str]:
    """Rules that keep every step() bounded in time (a budget or slice beyond a minute, a
    unit mistake, is refused by the fields' own ranges)."""
    errs: list[str] = []
    p = cfg.planning
    if p.slice_ms > p.budget_ms:
        errs.append(
            f"planning.slice_ms: {p.slice_ms:g} ms exceeds planning.budget_ms {p.budget_ms:g} ms"
        )
    return errs


def config_from_mapping(data: Mapping[str, Any], schema: FeatureSchema | None = None) -> RtaConfig:
    """Build and validate a config from a plain mapping (parsed TOML, JSON, code)."""
    errors: list[str] = []
    cfg = _build(RtaConfig, data, "", errors)
    strategy = data.get("strategy", cfg.strategy) if isinstance(data, Mapping) else None
    if isinstance(strategy, str) and strategy not in STRATEGY_TABLE:
        # checked beside the build errors: every problem is reported at once
        errors.append(
            f"strategy: {strategy!r} is not allowed; allowed values: {list(STRATEGY_TABLE)}"
            f"{did_you_mean(strategy, list(STRATEGY_TABLE))}"
        )
    if not errors:
        sch = schema or av_schema()
        errors.extend(_validate(cfg, sch))
    if errors:
        raise ConfigError(errors)
    return cfg


config_from_dict = config_from_mapping  # the earlier name


def _as_mapping(value: Any) -> Any:
    """A config tree built in code as the plain mapping a parsed one is (leaves untouched)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _as_mapping(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [_as_mapping(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _as_mapping(v) for k, v in value.items()}
    return value


def validate_config(config: RtaConfig, schema: FeatureSchema | None = None) -> RtaConfig:
    """Check a config built in code (``RtaConfig(...)``, ``dataclasses.replace``) by every rule
    a parsed one passes: types, allowed values, ranges, the rules across keys. Returns it."""
    if not isinstance(config, RtaConfig):
        raise ConfigError(f"config: expected an RtaConfig, got {type(config).__name__}")
    config_from_mapping(_as_mapping(config), schema)
    return config


def config_from_toml(
    text: str, schema: FeatureSchema | None = None, origin: str = "<string>"
) -> RtaConfig:
    """Build and validate a config from TOML text."""
    return config_from_mapping(_parse_toml(text, origin), schema)


def load_config(
    path: str | Path | None = None,
    schema: FeatureSchema | None = None,
) -> RtaConfig:
    """Load a config from a TOML file (any name), or the documented defaults (None).

    Build one from TOML text with :func:`config_from_toml` and from a mapping with
    :func:`config_from_mapping`. (Passing either here still works for one release, with a
    ``DeprecationWarning``.)
    """
    if path is None:
        return config_from_mapping({}, schema)
    if isinstance(path, Mapping):
        warnings.warn(
            "load_config(mapping) is deprecated; use config_from_mapping(mapping)",
            DeprecationWarning,
            stacklevel=2,
        )
        return config_from_mapping(path, schema)
    if isinstance(path, str) and "\n" in path:
        warnings.warn(
            "load_config(toml_text) is deprecated; use config_from_toml(text)",
            DeprecationWarning,
            stacklevel=2,
        )
        return config_from_toml(path, schema)
    return config_from_toml(_read_text(path), schema, origin=str(path))


def default_config_text() -> str:
    """The documented default config (``rta config default``)."""
    from importlib import resources

    text = resources.files("rta_sdk").joinpath("data/default.toml").read_text(encoding="utf-8")
    return text.replace("{strategies}", ", ".join(STRATEGY_TABLE))


def to_toml(data: Mapping[str, Any]) -> str:
    """Render a resolved config mapping as TOML (the subset our configs use)."""
    lines: list[str] = []

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {scalar(x)}" for k, x in v.items()) + " }"
        raise TypeError(type(v))

    def is_table_list(v: Any) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    def emit(prefix: str, table: Mapping[str, Any]) -> None:
        def nested(k: str, v: Any) -> bool:
            return (isinstance(v, dict) and k != "features") or is_table_list(v)

        simple = {k: v for k, v in table.items() if not nested(k, v)}
        for k, v in simple.items():
            lines.append(f"{k} = {scalar(v)}")
        for k, v in table.items():
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict) and k != "features":
                lines.append("")
                lines.append(f"[{name}]")
                emit(name, v)
            elif is_table_list(v):
                for item in v:
                    lines.append("")
                    lines.append(f"[[{name}]]")
                    emit(name, item)

    emit("", data)
    return "\n".join(lines).strip() + "\n"
