"""Runtime monitors: the :class:`Monitor` protocol, the :class:`MonitorBank` and plug-ins.

A monitor turns one sample (an image, a speed reading, ...) into an
:class:`~rta_sdk._types.Assessment`. The bank calls its monitors, treats a monitor that
raises or returns something that is not an ``Assessment`` as UNKNOWN (the arbiter fails
closed on UNKNOWN unless configured otherwise), tells permanent from intermittent faults by
how long they persist, and hands the arbiter the verdicts that become Phi and Psi.

Plug-ins: the built-in table :data:`BUILTIN` plus the entry-point group ``rta_sdk.monitors``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum
from importlib import metadata
from typing import Any, Protocol, runtime_checkable

from .._clock import SYSTEM_CLOCK, Clock
from .._errors import PLUGIN_FAULTS, ConfigError, ModelLoadError, ObservationError
from .._types import Assessment, Verdict, coerce_assessment


@runtime_checkable
class Monitor(Protocol):
    """Assesses one sample. ``now_s`` is the arbiter's time [s]."""

    def assess(self, sample: Any, now_s: float) -> Assessment: ...

    def reset(self) -> None: ...


class FaultClass(str, Enum):
    NONE = "none"
    INTERMITTENT = "intermittent"  # went away by itself, or not yet persistent
    PERMANENT = "permanent"  # persisted beyond permanent_after_s


@dataclass(frozen=True, slots=True)
class BankResult:
    assessments: dict[str, Assessment]
    fault_class: dict[str, FaultClass]


@dataclass(slots=True)
class _Last:
    assessment: Assessment
    t_s: float


class MonitorBank:
    """Runs named monitors on their samples and classifies faults by persistence.

    Every monitor in the bank is expected: :meth:`assess` returns a verdict for each of them
    at every call. A monitor given a sample is run (a raise, a garbage return or a call
    longer than ``budget_ms`` is UNKNOWN); one without a sample keeps its last verdict for
    ``max_age_s`` (per monitor in ``max_ages_s``) and is UNKNOWN after that, or before its
    first sample. A CRITICAL verdict lasting ``permanent_after_s`` is a permanent fault.
    """

    __slots__ = (
        "_budget_ns",
        "_clock",
        "_fault_since",
        "_last",
        "_max_age",
        "_monitors",
        "components",
        "permanent_after_s",
    )

    def __init__(
        self,
        monitors: Mapping[str, Monitor],
        permanent_after_s: float = 5.0,
        *,
        max_age_s: float = 0.5,
        max_ages_s: Mapping[str, float] | None = None,
        components: Mapping[str, str] | None = None,
        budget_ms: float | None = None,
        clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        self._monitors = {str(k): m for k, m in monitors.items()}
        self.permanent_after_s = permanent_after_s
        ages = dict(max_ages_s or {})
        self._max_age = {n: float(ages.get(n, max_age_s)) for n in self._monitors}
        # the failure feature a permanent fault of each monitor sets (config overrides the
        # monitor's own Assessment.component)
        self.components: dict[str, str] = dict(components or {})
        self._budget_ns = None if budget_ms is None else int(budget_ms * 1e6)
        self._clock = clock
        self._fault_since: dict[str, float] = {}
        self._last: dict[str, _Last] = {}

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._monitors)

    @property
    def budget_ms(self) -> float | None:
        """The time one monitor call may take; None: unbounded (until given to an Arbiter)."""
        return None if self._budget_ns is None else self._budget_ns / 1e6

    def default_budget(self, budget_ms: float) -> None:
        """Give the bank ``budget_ms`` unless it has a budget of its own. An :class:`Arbiter`
        calls this with ``limits.plugin_call_ms``, so that no monitor call is unbounded."""
        if self._budget_ns is None:
            self._budget_ns = int(budget_ms * 1e6)

    def reset(self) -> None:
        self._fault_since.clear()
        self._last.clear()
        for m in self._monitors.values():
            try:
                m.reset()
            except PLUGIN_FAULTS:  # a broken plug-in must not stop a reset of the others
                continue

    def _run(self, name: str, mon: Monitor, sample: Any, now_s: float) -> Assessment:
        t0 = self._clock.now_ns()
        try:
            raw = mon.assess(sample, now_s)
        except PLUGIN_FAULTS as exc:  # policy: a failing monitor is UNKNOWN, never a crash
            return Assessment(Verdict.UNKNOWN, 0.0, f"monitor raised {type(exc).__name__}: {exc}")
        took = self._clock.now_ns() - t0
        try:
            a = coerce_assessment(f"monitor {name}", raw)
        except ObservationError as exc:
            return Assessment(Verdict.UNKNOWN, 0.0, f"invalid assessment ({exc})")
        if self._budget_ns is not None and took > self._budget_ns:
            return Assessment(
                Verdict.UNKNOWN,
                0.0,
                f"monitor took {took / 1e6:.1f} ms (budget {self._budget_ns / 1e6:g} ms)",
                a.component,
            )
        return a

    def assess(self, samples: Mapping[str, Any] | None, now_s: float) -> BankResult:
        out: dict[str, Assessment] = {}
        classes: dict[str, FaultClass] = {}
        samples = samples if samples is not None else {}
        for name, mon in self._monitors.items():
            if name in samples:
                a = self._run(name, mon, samples[name], now_s)
                self._last[name] = _Last(a, now_s)
            else:
                last = self._last.get(name)
                if last is None:
                    a = Assessment(Verdict.UNKNOWN, 0.0, "no sample yet")
                elif now_s - last.t_s > self._max_age[name]:
                    age_ms = 1e3 * (now_s - last.t_s)
                    a = Assessment(Verdict.UNKNOWN, 0.0, f"no sample for {age_ms:.0f} ms")
                else:
                    a = last.assessment
            out[name] = a
            if a.verdict is Verdict.CRITICAL:
                since = self._fault_since.setdefault(name, now_s)
                classes[name] = (
                    FaultClass.PERMANENT
                    if now_s - since >= self.permanent_after_s
                    else FaultClass.INTERMITTENT
                )
            else:
                self._fault_since.pop(name, None)
                classes[name] = FaultClass.NONE
        return BankResult(out, classes)


BUILTIN: dict[str, str] = {
    "freshness": "rta_sdk._monitors.freshness:FreshnessMonitor",
    "occlusion": "rta_sdk._monitors.image:OcclusionMonitor",
    "blur": "rta_sdk._monitors.image:BlurMonitor",
    "ood": "rta_sdk._monitors.features:ood_monitor",
    "ood-vae": "rta_sdk._monitors.ood:OodDetector",
    "kalman-speed": "rta_sdk._monitors.kalman:SpeedEstimator",
}


def load_monitor_factory(name: str) -> Callable[..., Monitor]:
    """Find a monitor class by name: built-in table first, then entry points."""
    import importlib

    target = BUILTIN.get(name)
    if target is None:
        for ep in metadata.entry_points(group="rta_sdk.monitors"):
            if ep.name == name:
                obj = ep.load()
                return obj  # type: ignore[no-any-return]
        eps = [ep.name for ep in metadata.entry_points(group="rta_sdk.monitors")]
        raise ConfigError(
            f"monitors: unknown monitor {name!r}; allowed names: {sorted(BUILTIN) + sorted(eps)}"
        )
    mod, _, attr = target.partition(":")
    return getattr(importlib.import_module(mod), attr)  # type: ignore[no-any-return]


def build_monitor(kind: str, options: Mapping[str, Any], where: str = "monitors") -> Monitor:
    """A monitor by kind: ``factory.from_options(**options)`` when the class has it (the
    built-ins), else ``factory(**options)``. Problems raise ConfigError naming ``where``."""
    try:
        factory = load_monitor_factory(kind)
    except ConfigError as exc:
        raise ConfigError(f"{where}.kind: {exc}") from None
    make = getattr(factory, "from_options", factory)
    try:
        mon = make(**dict(options))
    except (ConfigError, ModelLoadError):
        raise  # a model that cannot load is the caller's to fail closed on
    except Exception as exc:
        raise ConfigError(
            f"{where}: cannot build monitor {kind!r} ({type(exc).__name__}: {exc})"
        ) from exc
    if not isinstance(mon, Monitor):
        raise ConfigError(f"{where}: {kind!r} made {type(mon).__name__}, not a Monitor")
    return mon


__all__ = [
    "BUILTIN",
    "BankResult",
    "FaultClass",
    "Monitor",
    "MonitorBank",
    "build_monitor",
    "load_monitor_factory",
]
