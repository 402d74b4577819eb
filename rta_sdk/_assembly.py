"""Building an arbiter's parts from a config: surrogate, planner, monitor bank, records.

A part that cannot be built because a model is missing, tampered with or malformed is not an
error here: it is left out, the reason is kept in :attr:`Parts.model_error` and logged, and
the arbiter fails closed wherever it would have needed the part (policy: no model, no
performant driving). A configuration mistake (an unknown monitor kind, bad options) raises
:class:`~rta_sdk._errors.ConfigError`: it is the integrator's to fix before the system runs.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ._clock import Clock
from ._config import RtaConfig
from ._errors import ConfigError
from ._monitors import Monitor, MonitorBank, build_monitor
from ._planning import Planner
from ._records import RecordWriter
from ._schema import FeatureSchema
from ._strategies import STRATEGY_TABLE
from ._surrogate import Surrogate
from ._types import Assessment, Verdict

log = logging.getLogger("rta_sdk")


@dataclass(frozen=True, slots=True)
class Parts:
    surrogate: Surrogate | None
    planner: Planner | None
    bank: MonitorBank | None
    records: RecordWriter | None
    owns_records: bool
    model_error: str | None


class UnavailableMonitor:
    """Stands in for a monitor whose model could not be loaded: always UNKNOWN."""

    __slots__ = ("reason",)

    def __init__(self, reason: str) -> None:
        self.reason = reason

    def assess(self, sample: Any, now_s: float) -> Assessment:
        return Assessment(Verdict.UNKNOWN, 0.0, f"monitor unavailable: {self.reason}")

    def reset(self) -> None:
        return None


def build_surrogate(config: RtaConfig, schema: FeatureSchema | None = None) -> Surrogate:
    """The surrogate the config names (``surrogate.kind``), for ``schema``'s features."""
    k = len(config.controllers)
    if config.surrogate.kind == "table":
        from ._surrogate.table import TableSurrogate

        return TableSurrogate.example(k)
    from ._surrogate.onnx import OnnxSurrogate

    return OnnxSurrogate.load(
        config.surrogate.models_dir or None,
        model_set=config.surrogate.model_set,
        schema=schema,
        controllers=[c.id for c in config.controllers],
        roles=[c.role for c in config.controllers],
        performance_scale=config.surrogate.performance_scale,
        evaluator=config.surrogate.evaluator,
    )


def _describe(exc: BaseException) -> str:
    try:
        return f"{type(exc).__name__}: {exc}"
    except Exception:  # an exception whose __str__ raises
        return type(exc).__name__


def _surrogate(
    config: RtaConfig, schema: FeatureSchema, given: Surrogate | None
) -> tuple[Surrogate | None, str | None]:
    sur = given
    if sur is None:
        try:
            sur = build_surrogate(config, schema)
        except Exception as exc:
            return None, _describe(exc)
    try:
        n = sur.n_controllers
        ok = isinstance(n, int) and n == len(config.controllers)
    except Exception as exc:
        return None, f"surrogate.n_controllers raised {_describe(exc)}"
    if not ok:
        return None, (
            f"surrogate scores {n!r} controllers, the ladder has {len(config.controllers)}"
        )
    return sur, None


def _planner(
    config: RtaConfig, schema: FeatureSchema, surrogate: Surrogate, clock: Clock
) -> Planner:
    from ._planning.ds_planner import DynamicSimplexPlanner
    from ._planning.generative import ParametricGenerativeModels, load_generative

    s = config.surrogate
    gen = (
        load_generative(s.models_dir or None, s.model_set)
        if s.kind == "onnx"
        else ParametricGenerativeModels()
    )
    return DynamicSimplexPlanner(config, schema, surrogate, generative=gen, clock=clock)


def build_bank(config: RtaConfig, clock: Clock) -> MonitorBank | None:
    """The in-process monitors of ``[[monitors.bank]]``, or None when there are none."""
    m = config.monitors
    if not m.bank:
        return None
    monitors: dict[str, Monitor] = {}
    ages: dict[str, float] = {}
    components: dict[str, str] = {}
    for i, b in enumerate(m.bank):
        where = f"monitors.bank[{i}]"
        options: Mapping[str, Any] = dict(b.options)
        try:
            mon = build_monitor(b.kind, {"component": b.component or None, **options}, where)
        except ConfigError:
            raise
        except Exception as exc:  # a model that cannot load: fail closed, not a crash
            log.warning("%s (%s): %s; its verdict is UNKNOWN", where, b.name, _describe(exc))
            mon = UnavailableMonitor(_describe(exc))
        monitors[b.name] = mon
        if b.max_age_ms is not None:
            ages[b.name] = b.max_age_ms / 1e3
        if b.component:
            components[b.name] = b.component
    return MonitorBank(
        monitors,
        m.permanent_after_s,
        max_age_s=m.sample_max_age_ms / 1e3,
        max_ages_s=ages,
        components=components,
        budget_ms=config.limits.plugin_call_ms,
        clock=clock,
    )


def assemble(
    config: RtaConfig,
    schema: FeatureSchema,
    *,
    surrogate: Surrogate | None,
    planner: Planner | None,
    monitors: MonitorBank | None,
    records: RecordWriter | None,
    clock: Clock,
) -> Parts:
    """Every part the config asks for; given parts are used as they are."""
    strategy = STRATEGY_TABLE[config.strategy]
    errors: list[str] = []
    sur: Surrogate | None = None
    if strategy.fixed is None or surrogate is not None:
        sur, err = _surrogate(config, schema, surrogate)
        if err:
            errors.append(err)
    plan = planner
    if plan is None and strategy.reverse == "planner" and sur is not None:
        try:
            plan = _planner(config, schema, sur, clock)
        except Exception as exc:  # no planner: reverse decisions fail closed
            errors.append(f"planner: {_describe(exc)}")
    if monitors is not None:
        # a bank built by hand without a budget gets the rule every plug-in call has
        monitors.default_budget(config.limits.plugin_call_ms)
    bank = monitors if monitors is not None else build_bank(config, clock)
    writer, own = records, False
    if writer is None and config.records.path:
        writer = RecordWriter(
            config.records.path,
            flush=config.records.flush,
            flush_interval_ms=config.records.flush_interval_ms,
            clock=clock,
            mode="a" if config.records.mode == "append" else "w",
        )
        own = True
    error = "; ".join(errors) or None
    if error:
        log.warning("arbiter degraded, scored decisions fail closed: %s", error)
    return Parts(sur, plan, bank, writer, own, error)
