"""Value types that cross the SDK's boundaries. All frozen and slotted."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from typing import Any

from .errors import ObservationError


class Verdict(IntEnum):
    """A monitor's or check's verdict. Ordered by severity (UNKNOWN is handled by policy)."""

    OK = 0
    WARNING = 1
    CRITICAL = 2
    UNKNOWN = 3


@dataclass(frozen=True, slots=True)
class Assessment:
    """A monitor verdict with a signed margin (>0: inside the safe side, <0: violated)."""

    verdict: Verdict
    margin: float = 0.0
    detail: str = ""
    component: str | None = (
        None  # failure feature this monitor reports on, e.g. camera_center_failed
    )


class Role(str, Enum):
    PERFORMANT = "performant"
    INTERMEDIATE = "intermediate"
    SAFETY = "safety"


class EventKind(str, Enum):
    """Decision events of the SMDP (SPEC section 2)."""

    START = "start"
    SCENE = "scene"
    WEATHER = "weather"
    FAILURE = "failure"
    REPAIR = "repair"
    TRAFFIC = "traffic"
    MONITOR = "monitor"


class SwitchKind(str, Enum):
    FORWARD = "forward"  # towards the safety end of the ladder
    REVERSE = "reverse"  # towards the performant end


class Reason(str, Enum):
    """Reason codes carried by every decision."""

    NO_EVENT = "no-event"
    STARTUP_HOLD = "startup-hold"
    KEEP = "keep"
    MYOPIC_FORWARD = "myopic-forward"
    CRITICAL_ALARM = "critical-alarm"
    CHECK_FAILED = "check-failed"
    STALE_INPUT = "stale-input"
    INVALID_OBSERVATION = "invalid-observation"
    TIME_BACKWARDS = "time-backwards"
    SURROGATE_FAULT = "surrogate-fault"
    OUT_OF_DOMAIN = "out-of-domain"
    MONITOR_UNKNOWN = "monitor-unknown"
    CHECK_FAULT = "check-fault"
    PLANNER_FAULT = "planner-fault"
    PLANNING = "planning"
    PLANNER_KEEP = "planner-keep"
    MYOPIC_KEEP = "myopic-keep"
    REVERSE_REQUESTED = "reverse-requested"
    DOMAIN_RULE = "domain-rule"
    HANDOVER_WARMUP = "handover-warmup"
    HANDOVER_SPEED = "handover-speed"
    HANDOVER_DONE = "handover-done"
    HANDOVER_ABORTED = "handover-aborted"
    HANDOVER_TIMEOUT = "handover-timeout"
    FIXED = "fixed-controller"
    INTERNAL_FAULT = "internal-fault"


FAULT_REASONS = frozenset(
    {
        Reason.INVALID_OBSERVATION,
        Reason.TIME_BACKWARDS,
        Reason.SURROGATE_FAULT,
        Reason.OUT_OF_DOMAIN,
        Reason.MONITOR_UNKNOWN,
        Reason.CHECK_FAULT,
        Reason.PLANNER_FAULT,
        Reason.STALE_INPUT,
        Reason.INTERNAL_FAULT,
    }
)


@dataclass(frozen=True, slots=True)
class ControllerSpec:
    """One rung of the controller ladder. Index 0 is the most performant."""

    id: str
    role: Role
    max_speed_mps: float | None = None


@dataclass(frozen=True, slots=True)
class Scores:
    """Surrogate scores of one controller in one state."""

    performance: float  # lambda^p: normalised average speed [0, 1]
    collision: float  # lambda^f: collision likelihood [0, 1]
    in_domain: bool = True  # inputs inside the model's training support


@dataclass(frozen=True, slots=True)
class ControlAction:
    """The change of control action a switch carries (SPEC section 3, switching routine)."""

    speed_cap_mps: float | None = None
    decel_request_mps2: float | None = None
    note: str = ""


@dataclass(frozen=True, slots=True)
class State:
    """SMDP state s_t = (v, w^s, w^q, d, C, Phi, Psi, omega) plus the route position.

    Hashable, so that planners can key tree nodes on it.
    """

    t_s: float
    speed_mps: float
    structural: tuple[float, ...]
    temporal: tuple[float, ...]
    traffic: float
    controller: int
    failures: tuple[int, ...]
    monitors: tuple[int, ...]
    switches: int
    segment: int = 0
    segment_remaining_m: float | None = None


def _finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ObservationError(f"{name}: expected a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise ObservationError(f"{name}: not a finite number ({v})")
    return v


_OBS_KEYS = (
    "t_s",
    "speed_mps",
    "features",
    "monitors",
    "input_ages_ms",
    "segment",
    "segment_remaining_m",
)


@dataclass(frozen=True, slots=True)
class Observation:
    """What the vehicle reports at one control step.

    ``features`` maps schema feature names to values; ``monitors`` carries verdicts
    computed outside the arbiter (in-process monitors go through the monitor bank);
    ``input_ages_ms`` the age of each input channel at ``t_s``.
    """

    t_s: float
    speed_mps: float
    features: Mapping[str, float]
    monitors: Mapping[str, Verdict | Assessment | str] = field(default_factory=dict)
    input_ages_ms: Mapping[str, float] = field(default_factory=dict)
    segment: int | None = None
    segment_remaining_m: float | None = None

    def checked(self) -> Observation:
        """This observation with verdict names turned into verdicts and numbers checked."""
        _finite("observation.t_s", self.t_s)
        _finite("observation.speed_mps", self.speed_mps)
        if not isinstance(self.monitors, Mapping) or not isinstance(self.features, Mapping):
            raise ObservationError("observation: features and monitors must be mappings")
        if all(isinstance(v, (Verdict, Assessment)) for v in self.monitors.values()):
            return self
        mons = {str(k): _verdict(f"observation.monitors.{k}", v) for k, v in self.monitors.items()}
        return Observation(
            self.t_s,
            self.speed_mps,
            self.features,
            mons,
            self.input_ages_ms,
            self.segment,
            self.segment_remaining_m,
        )

    @staticmethod
    def from_mapping(data: Mapping[str, Any]) -> Observation:
        """Build from a plain mapping (JSON, bus decode). Raises :class:`ObservationError`."""
        if not isinstance(data, Mapping):
            raise ObservationError(f"observation: expected a mapping, got {type(data).__name__}")
        extra = sorted(set(data) - set(_OBS_KEYS))
        if extra:
            raise ObservationError(f"observation: unknown keys {extra}; allowed: {list(_OBS_KEYS)}")
        for key in ("t_s", "speed_mps", "features"):
            if key not in data:
                raise ObservationError(f"observation.{key}: missing")
        feats = data["features"]
        if not isinstance(feats, Mapping):
            raise ObservationError("observation.features: expected a mapping")
        mons_raw = data.get("monitors", {})
        if not isinstance(mons_raw, Mapping):
            raise ObservationError("observation.monitors: expected a mapping")
        mons: dict[str, Verdict | Assessment] = {}
        for k, v in mons_raw.items():
            mons[str(k)] = _verdict(f"observation.monitors.{k}", v)
        ages_raw = data.get("input_ages_ms", {})
        if not isinstance(ages_raw, Mapping):
            raise ObservationError("observation.input_ages_ms: expected a mapping")
        seg = data.get("segment")
        if seg is not None and (isinstance(seg, bool) or not isinstance(seg, int) or seg < 0):
            raise ObservationError("observation.segment: expected a non-negative integer")
        rem = data.get("segment_remaining_m")
        return Observation(
            t_s=_finite("observation.t_s", data["t_s"]),
            speed_mps=_finite("observation.speed_mps", data["speed_mps"]),
            features={str(k): v for k, v in feats.items()},
            monitors=mons,
            input_ages_ms={
                str(k): _finite(f"observation.input_ages_ms.{k}", v) for k, v in ages_raw.items()
            },
            segment=seg,
            segment_remaining_m=None
            if rem is None
            else _finite("observation.segment_remaining_m", rem),
        )


def _verdict(name: str, value: object) -> Verdict | Assessment:
    if isinstance(value, (Verdict, Assessment)):
        return value
    if isinstance(value, str):
        try:
            return Verdict[value.upper()]
        except KeyError:
            raise ObservationError(
                f"{name}: unknown verdict {value!r}; allowed: {[v.name for v in Verdict]}"
            ) from None
    raise ObservationError(f"{name}: expected a verdict name, got {type(value).__name__}")


@dataclass(frozen=True, slots=True)
class PlannerAdvice:
    """What a planner says about the reverse decision at the current root."""

    controller: int | None  # recommended controller index; None: no answer yet
    done: bool  # the decision's budget or iteration count is spent
    iterations: int = 0
    elapsed_ms: float = 0.0
    stopped: str = ""
    q_values: tuple[float, ...] = ()
    visits: tuple[int, ...] = ()
    kernel: str = ""  # which search implementation answered (e.g. "python", "numba")


@dataclass(frozen=True, slots=True)
class Decision:
    """The arbiter's output for one step.

    ``controller`` is the controller in charge: the one whose commands the adapter forwards
    now. During a reverse handover it is still the outgoing controller, while ``shadow``
    names the incoming one, warming up.
    """

    t_s: float
    controller: str
    switched: bool
    reason: Reason
    events: tuple[EventKind, ...] = ()
    switch_kind: SwitchKind | None = None
    shadow: str | None = None
    control_action: ControlAction | None = None
    scores: tuple[Scores, ...] = ()
    planner: PlannerAdvice | None = None
    switches: int = 0
    fault: bool = False
    detail: str = ""

    @property
    def forward(self) -> str:
        """Deprecated alias of :attr:`controller` (it always had the same value)."""
        warnings.warn(
            "Decision.forward is deprecated and will be removed in rta-sdk 0.3; "
            "use Decision.controller",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.controller
