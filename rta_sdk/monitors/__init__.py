"""Runtime monitors: the :class:`Monitor` protocol, the :class:`MonitorBank` and plug-ins.

A monitor turns one sample (an image, a speed reading, ...) into an
:class:`~rta_sdk.types.Assessment`. The bank calls its monitors, treats a monitor that
raises or returns something that is not an ``Assessment`` as UNKNOWN (the arbiter fails
closed on UNKNOWN unless configured otherwise), tells permanent from intermittent faults by
how long they persist, and hands the arbiter the verdicts that become Phi and Psi.

Plug-ins: the built-in table :data:`BUILTIN` plus the entry-point group ``rta_sdk.monitors``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum
from importlib import metadata
from typing import Any, Protocol, runtime_checkable

from ..errors import ConfigError
from ..types import Assessment, Verdict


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


class MonitorBank:
    """Runs named monitors on their samples and classifies faults by persistence."""

    __slots__ = ("_fault_since", "_monitors", "permanent_after_s")

    def __init__(self, monitors: Mapping[str, Monitor], permanent_after_s: float = 5.0) -> None:
        self._monitors = dict(monitors)
        self.permanent_after_s = permanent_after_s
        self._fault_since: dict[str, float] = {}

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._monitors)

    def reset(self) -> None:
        self._fault_since.clear()
        for m in self._monitors.values():
            try:
                m.reset()
            except Exception:  # a broken plug-in must not stop a reset of the others
                continue

    def assess(self, samples: Mapping[str, Any], now_s: float) -> BankResult:
        out: dict[str, Assessment] = {}
        classes: dict[str, FaultClass] = {}
        for name, mon in self._monitors.items():
            if name not in samples:
                continue
            try:
                a = mon.assess(samples[name], now_s)
            except Exception as exc:  # policy: a failing monitor is UNKNOWN, never a crash
                a = Assessment(Verdict.UNKNOWN, 0.0, f"monitor raised {type(exc).__name__}: {exc}")
            if (
                not isinstance(a, Assessment)
                or not isinstance(a.verdict, Verdict)
                or not (isinstance(a.margin, (int, float)) and math.isfinite(a.margin))
            ):
                a = Assessment(Verdict.UNKNOWN, 0.0, "monitor returned an invalid assessment")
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
    "freshness": "rta_sdk.monitors.freshness:FreshnessMonitor",
    "occlusion": "rta_sdk.monitors.image:OcclusionMonitor",
    "blur": "rta_sdk.monitors.image:BlurMonitor",
    "ood": "rta_sdk.monitors.ood:OodDetector",
    "kalman-speed": "rta_sdk.monitors.kalman:SpeedEstimator",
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


__all__ = ["BUILTIN", "BankResult", "FaultClass", "Monitor", "MonitorBank", "load_monitor_factory"]
