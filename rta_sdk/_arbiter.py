"""The arbiter: at every step, which controller's commands drive the system.

One :meth:`Arbiter.step` is a pipeline of named stages (docs/architecture.md):

1. ``_validate``        the observation, both input paths, and its time;
2. ``_observe``         monitor verdicts, input freshness, the state (Phi, Psi) and events;
3. ``_fixed``           the single-controller baselines;
4. ``_forced_forward``  stale inputs, alarms and safety checks force the safety controller;
5. ``_startup_hold``    no selection in the first ``switching.startup_hold_s``;
6. ``_envelope_return`` after a forward switch the kinematic envelope caused: the way back
                        once it has been clear for ``envelope.return_hold_s``;
7. ``_at_event``        at events: surrogate scores, the myopic forward selector, the reverse
                        decision (myopic, or a new planner root);
8. ``_handover``        the switching routine (domain rules, speed, warm-up, timeout);

each returning a decision or passing on. Then, and only then, a slice of planning
(``_plan_slice``), the bookkeeping and the decision record (``_finish``).

``step`` never raises, by construction: every stage and every plug-in call runs inside one
guard, every fault fails closed to the safety controller (the last rung of the ladder) with
a reason code and is counted in exactly one place (:attr:`Arbiter.fault_counts`).
"""

from __future__ import annotations

import logging
import math
import numbers
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from types import TracebackType
from typing import Any

import numpy as np

from ._assembly import assemble
from ._checks import SafetyCheck, envelope_checks
from ._clock import SYSTEM_CLOCK, Clock
from ._config import LimitsConfig, RtaConfig, load_config, validate_config
from ._errors import PLUGIN_FAULTS, ObservationError
from ._events import EventDetector
from ._kinematics import Scene
from ._monitors import FaultClass, MonitorBank
from ._monitors.freshness import FreshnessMonitor
from ._planning import Planner
from ._records import RecordWriter, build_record
from ._reward import reward
from ._schema import FeatureSchema, av_schema
from ._strategies import STRATEGY_TABLE, StrategySpec
from ._surrogate import Surrogate
from ._switching import DomainRules, SwitchingRoutine
from ._types import (
    FAULT_REASONS,
    Assessment,
    ControlAction,
    ControllerSpec,
    Decision,
    EventKind,
    Observation,
    PlannerAdvice,
    Reason,
    Role,
    Scores,
    State,
    SwitchKind,
    Verdict,
    coerce_assessment,
    merge_actions,
)

log = logging.getLogger("rta_sdk")

FRESHNESS = "freshness"  # the input-freshness verdict's name in the monitor state
PLANNER_OVERRUN_FACTOR = 10.0  # a slice taking this many times its budget is a planner fault


def _optional_method(plugin: object, name: str) -> Callable[..., object] | None:
    """A plug-in's optional method, or None (also when looking it up raises)."""
    try:
        fn = getattr(plugin, name, None)
    except PLUGIN_FAULTS as exc:
        log.warning("%s.%s could not be looked up: %s", type(plugin).__name__, name, exc)
        return None
    return fn if callable(fn) else None


@dataclass(slots=True)
class _Step:
    """What one step learns as it goes (internal)."""

    t0_ns: int
    source: str = "step"
    obs: Observation | None = None
    verdicts: dict[str, Assessment] = field(default_factory=dict)
    classes: dict[str, str] = field(default_factory=dict)
    fresh: Assessment | None = None
    state: State | None = None
    events: tuple[EventKind, ...] = ()
    checks: dict[str, Assessment] = field(default_factory=dict)  # the safety checks' verdicts
    decided_ns: int = 0
    record: bool = False  # a record is due even without event, switch or fault
    t_s: float | None = None  # the decision's time where there is no observation (fail_closed)


@dataclass(slots=True)
class _EnvelopeReturn:
    """The way back after a forward switch the envelope caused: to ``target`` once every
    envelope check has been clear since ``clear_since`` for ``envelope.return_hold_s``."""

    target: int
    clear_since: float | None = None


class _TimeLine:
    """The arbiter's time: non-decreasing, no absurd jumps, recoverable.

    A ``t_s`` before the last accepted one, or more than ``max_jump_s`` after it, is
    rejected. After ``reanchor_after`` consecutive rejected times that increase among
    themselves, the time line is re-anchored at the latest (a clock reset, or one absurd
    timestamp accepted earlier, cannot lock the arbiter out for good).
    """

    __slots__ = ("_cand_last", "_cand_n", "_lim", "last")

    def __init__(self, limits: LimitsConfig) -> None:
        self._lim = limits
        self.last: float | None = None
        self._cand_last: float | None = None
        self._cand_n = 0

    def accept(self, t: float) -> tuple[Reason | None, str]:
        last = self.last
        if last is None or last <= t <= last + self._lim.max_time_jump_s:
            self.last = t
            self._cand_n, self._cand_last = 0, None
            return None, ""
        if self._cand_last is not None and t > self._cand_last:
            self._cand_n += 1
        else:
            self._cand_n = 1
        self._cand_last = t
        if self._cand_n >= self._lim.reanchor_after_steps:
            self.last = t
            self._cand_n, self._cand_last = 0, None
            return Reason.TIME_REANCHORED, f"time line re-anchored at t_s {t:.6f} (was {last:.6f})"
        if t < last:
            return Reason.TIME_BACKWARDS, f"t_s {t:.6f} < last {last:.6f}"
        return Reason.TIME_JUMP, (
            f"t_s {t:.6f} is {t - last:.3f} s after the last {last:.6f} "
            f"(limits.max_time_jump_s {self._lim.max_time_jump_s:g})"
        )


def _lost_records(writer: object) -> int:
    """A writer's count of lost records (``RecordWriter.failed``), 0 when it keeps none."""
    n = getattr(writer, "failed", 0)
    return n if isinstance(n, int) and not isinstance(n, bool) else 0


def _describe(exc: BaseException) -> str:
    try:
        return f"{type(exc).__name__}: {exc}"[:500]
    except PLUGIN_FAULTS:  # an exception whose __str__ raises
        return type(exc).__name__


class Arbiter:
    """Runtime-assurance arbiter over an ordered ladder of controllers.

    ``config`` (default: :func:`~rta_sdk._config.load_config`'s defaults) says what to build;
    ``surrogate``, ``planner``, ``monitors`` and ``records`` replace the parts it would
    build, ``checks`` are safety-verification protocols run at every step, ``clock`` is the
    monotonic time source of budgets and latencies.
    """

    def __init__(
        self,
        config: RtaConfig | None = None,
        *,
        schema: FeatureSchema | None = None,
        surrogate: Surrogate | None = None,
        planner: Planner | None = None,
        checks: Iterable[SafetyCheck] = (),
        monitors: MonitorBank | None = None,
        clock: Clock = SYSTEM_CLOCK,
        records: RecordWriter | None = None,
    ) -> None:
        self.schema = schema or av_schema()
        # a config built in code passes the checks a loaded one does (ConfigError, key paths)
        self.config = cfg = (
            validate_config(config, self.schema) if config is not None else load_config()
        )
        self.strategy: StrategySpec = STRATEGY_TABLE[cfg.strategy]
        self.controllers = tuple(
            ControllerSpec(c.id, Role(c.role), c.max_speed_mps) for c in cfg.controllers
        )
        self.safety = len(self.controllers) - 1
        self._ids = tuple(c.id for c in self.controllers)
        self._clock = clock
        parts = assemble(
            cfg,
            self.schema,
            surrogate=surrogate,
            planner=planner,
            monitors=monitors,
            records=records,
            clock=clock,
        )
        self._surrogate = parts.surrogate
        self._planner = parts.planner
        self._planner_prefetch = _optional_method(self._planner, "prefetch")
        self._prefetch_root: State | None = None  # the state the next prefetch warms for
        self._prefetch_done = False
        self._bank = parts.bank
        self._records = parts.records
        self._own_records = parts.owns_records
        self.model_error = parts.model_error
        self._envelope = envelope_checks(cfg.envelope)
        self._envelope_names = frozenset(c.name for c in self._envelope)
        self._checks = self._envelope + tuple(checks)
        self._env_return: _EnvelopeReturn | None = None
        self._freshness = FreshnessMonitor(cfg.monitors.inputs) if cfg.monitors.inputs else None
        self._events = EventDetector(cfg.events)
        rules = DomainRules(
            cfg.switching.forbid, enabled=self.strategy.domain_rules and cfg.switching.domain_rules
        )
        self._fixed_index: int | None = {"safety": self.safety, "performant": 0}.get(
            self.strategy.fixed or ""
        )
        initial = self._fixed_index
        if initial is None:
            init_id = cfg.switching.initial_controller
            initial = self._ids.index(init_id) if init_id else 0
        self._initial = initial
        self._rules = rules
        self._switching = SwitchingRoutine(cfg.switching, initial, rules)
        self._time = _TimeLine(cfg.limits)
        self._budget_ns = int(cfg.limits.plugin_call_ms * 1e6)
        self._expected = tuple(cfg.monitors.expected) + (
            self._bank.names if self._bank is not None else ()
        )
        self._config_digest = cfg.digest()
        self.fault_counts: Counter[str] = Counter()
        self.reason_counts: Counter[str] = Counter()
        self.forward_switches = 0
        self.reverse_switches = 0
        self.steps = 0
        self._start_t: float | None = None
        self._last_event_t = 0.0  # t_s of the last decision event
        self._known_monitors: tuple[str, ...] = ()
        self._known_set: frozenset[str] = frozenset()
        self._planning = False
        self._last_scores: tuple[Scores, ...] = ()
        self._last_advice: PlannerAdvice | None = None
        self._closed = False
        self._warned: set[str] = set()

    # -- public -------------------------------------------------------------------------
    @property
    def active(self) -> str:
        """The controller in charge."""
        return self._ids[self._switching.active]

    @property
    def shadow(self) -> str | None:
        """The controller warming up for a reverse handover, if one is pending."""
        h = self._switching.handover
        return None if h is None else self._ids[h.target]

    @property
    def surrogate(self) -> Surrogate | None:
        return self._surrogate

    @property
    def planner(self) -> Planner | None:
        return self._planner

    @property
    def switch_count(self) -> int:
        """omega: executed switches so far."""
        return self._switching.switches

    @property
    def planning(self) -> bool:
        return self._planning

    @property
    def closed(self) -> bool:
        return self._closed

    def step(
        self, observation: Observation | Mapping[str, Any], samples: Mapping[str, Any] | None = None
    ) -> Decision:
        """Decide for one observation. Never raises; faults fail closed with a reason.

        ``samples`` feeds the in-process monitor bank (name -> sample, e.g. a camera frame).
        """
        ctx = _Step(self._now_ns())
        decision = self._guarded(ctx, lambda: self._decide(ctx, observation, samples))
        ctx.decided_ns = self._now_ns()
        if self._planning and not decision.fault:
            before = decision
            decision = self._guarded(ctx, lambda: self._plan_slice(ctx, before))
        elif self._prefetch_due(ctx, decision):
            before = decision
            decision = self._guarded(
                ctx, lambda: self._prefetch(ctx, before, self.config.planning.prefetch_ms)
            )
        self._finish(ctx, decision)
        return decision

    def fail_closed(self, reason: Reason, detail: str, t_s: float | None = None) -> Decision:
        """A decision for a step the adapter cannot give an observation for (none received
        yet, a part of it missing or too old, ...): the safety controller in charge, recorded
        (``source = "adapter"``) and counted in :attr:`fault_counts` like any other fault.
        Never raises. ``reason``: a fault reason (``stale-input`` for what has not arrived);
        ``t_s``: the step's time on the arbiter's time line (default: its last).

        After the first accepted observation the switching routine moves to the safety
        controller as for any fault, so the way back is the usual reverse path; before it,
        the ladder has not started and starts from its initial controller."""
        ctx = _Step(self._now_ns(), source="adapter")
        ctx.decided_ns = ctx.t0_ns
        if isinstance(t_s, (int, float)) and not isinstance(t_s, bool) and math.isfinite(t_s):
            ctx.t_s = float(t_s)
        if not isinstance(reason, Reason) or reason not in FAULT_REASONS:
            detail = f"{detail} (reported as {reason!r:.40}, not a fault reason)"
            reason = Reason.INTERNAL_FAULT
        detail = str(detail)[:500]
        if self._start_t is None:
            ctx.record = True
            decision = self._decision(self._t(ctx), reason, (), detail=detail)
            decision = replace(decision, controller=self._ids[self.safety])
        else:
            decision = self._guarded(ctx, lambda: self._force(ctx, reason, detail))
        self._finish(ctx, decision)
        return decision

    def think(self, budget_ms: float) -> PlannerAdvice | None:
        """Give the planner idle time between steps (optional; step() also plans a slice).

        Never raises. A reverse request it starts is recorded (``source = "think"``) and
        shows in the next step's decision; a planner fault puts the safety controller in
        charge from the next step on. Returns the planner's advice, or None when there is
        nothing to plan (or ``budget_ms`` is not a positive number).
        """
        if self._planner is None:
            return None
        if isinstance(budget_ms, bool) or not isinstance(budget_ms, (int, float)):
            self._warn_once("think-budget", "think(%r): budget_ms must be a number", budget_ms)
            return None
        if not (math.isfinite(budget_ms) and budget_ms > 0):
            self._warn_once("think-budget", "think(%r): budget_ms must be > 0", budget_ms)
            return None
        if not self._planning:
            # idle and nothing to plan: warm the score table for the next decision
            if self._prefetch_root is not None and not self._prefetch_done:
                ctx = _Step(self._now_ns(), source="think")
                ctx.decided_ns = ctx.t0_ns
                ctx.state = self._prefetch_root
                base = self._decision(self._now_s(), Reason.KEEP)
                decision = self._guarded(ctx, lambda: self._prefetch(ctx, base, budget_ms))
                if decision.fault:
                    self._finish(ctx, decision, count_step=False)
            return None
        ctx = _Step(self._now_ns(), source="think")
        ctx.decided_ns = ctx.t0_ns
        base = self._decision(self._now_s(), Reason.PLANNING)
        decision = self._guarded(ctx, lambda: self._plan_slice(ctx, base, float(budget_ms)))
        if decision.fault or decision.reason is not Reason.PLANNING:
            self._finish(ctx, decision, count_step=False)
        return self._last_advice

    def reset(self, seed: int | None = None) -> None:
        """Start a new run (an episode, a new drive): the ladder back on its initial
        controller, the time line, decision events, the handover, the envelope's way back,
        the planner's advice and the monitor bank's state forgotten, and the planner's search
        seeded afresh where it has a ``restart(seed)`` (the SDK's does; ``seed``: the run's
        search seed, None: ``planning.seed``). What stays: the parts
        (models, planner, checks), the decision records (one file across runs) and the
        lifetime counters (:meth:`summary`; a caller wanting per-run figures takes the
        difference). Never raises: a monitor whose reset fails is skipped and counted."""
        cfg = self.config
        self._switching = SwitchingRoutine(cfg.switching, self._initial, self._rules)
        self._time = _TimeLine(cfg.limits)
        self._events.reset()
        if self._freshness is not None:
            self._freshness.reset()
        if self._bank is not None:
            try:
                self._bank.reset()
            except PLUGIN_FAULTS as exc:
                log.warning("monitor bank reset failed: %s", _describe(exc))
                self.fault_counts["monitor-reset-failed"] += 1
        restart = getattr(self._planner, "restart", None)
        if callable(restart):  # optional on a planner: its search seeded afresh
            try:
                restart(seed)
            except PLUGIN_FAULTS as exc:
                log.warning("planner restart failed: %s", _describe(exc))
                self.fault_counts["planner-restart-failed"] += 1
        self._env_return = None
        self._start_t = None
        self._last_event_t = 0.0
        self._prefetch_root = None
        self._prefetch_done = False
        self._planning = False
        self._last_scores = ()
        self._last_advice = None

    def close(self) -> None:
        """Flush and close the decision records. Idempotent; never raises."""
        if self._closed:
            return
        self._closed = True
        rec = self._records
        if rec is None:
            return
        try:
            lost = _lost_records(rec)
            if self._own_records:
                rec.close()
            else:
                rec.flush()
            self._count_lost(lost)
        except PLUGIN_FAULTS as exc:  # never mask the caller's own exception in __exit__
            log.warning("closing the decision records failed: %s", _describe(exc))
            self.fault_counts["record-write-failed"] += 1

    def __enter__(self) -> Arbiter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def summary(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "active": self.active,
            # lifetime, as the other counters; run_switches: omega since the last reset()
            "switches": self.forward_switches + self.reverse_switches,
            "run_switches": self.switch_count,
            "forward_switches": self.forward_switches,
            "reverse_switches": self.reverse_switches,
            "faults": dict(self.fault_counts),
            "reasons": dict(self.reason_counts),
            "model_error": self.model_error,
        }

    # -- the pipeline -------------------------------------------------------------------
    def _decide(
        self, ctx: _Step, raw: Observation | Mapping[str, Any], samples: Mapping[str, Any] | None
    ) -> Decision:
        return (
            self._validate(ctx, raw)
            or self._observe(ctx, samples)
            or self._fixed(ctx)
            or self._forced_forward(ctx)
            or self._startup_hold(ctx)
            or self._envelope_return(ctx)
            or self._at_event(ctx)
            or self._handover(ctx)
        )

    def _validate(self, ctx: _Step, raw: Observation | Mapping[str, Any]) -> Decision | None:
        """Stage 1: one validation for typed observations and mappings, then the time line."""
        try:
            obs = raw.checked() if isinstance(raw, Observation) else Observation.from_mapping(raw)
            feats = self.schema.checked(obs.features)
        except ObservationError as exc:
            return self._force(ctx, Reason.INVALID_OBSERVATION, str(exc))
        except PLUGIN_FAULTS as exc:  # a hostile object: a property or __eq__ that raises, ...
            return self._force(ctx, Reason.INVALID_OBSERVATION, _describe(exc))
        reason, detail = self._time.accept(obs.t_s)
        if reason is Reason.TIME_REANCHORED:
            self._events.reset()  # the next accepted step starts the events afresh
        if reason is not None:
            return self._force(ctx, reason, detail)
        ctx.obs = Observation(
            obs.t_s,
            obs.speed_mps,
            feats,
            obs.monitors,
            obs.input_ages_ms,
            obs.segment,
            obs.segment_remaining_m,
            obs.ego,
            obs.objects,
        )
        if self._start_t is None:
            self._start_t = obs.t_s
        return None

    def _observe(self, ctx: _Step, samples: Mapping[str, Any] | None) -> Decision | None:
        """Stage 2: verdicts (observation, bank, freshness, expected), state and events."""
        obs = ctx.obs
        assert obs is not None
        t = obs.t_s
        # stage 1 made every verdict a clean Assessment
        verdicts = {k: v for k, v in obs.monitors.items() if isinstance(v, Assessment)}
        if samples is not None and not isinstance(samples, Mapping):
            return self._force(
                ctx,
                Reason.INVALID_OBSERVATION,
                f"samples: expected a mapping, got {type(samples).__name__}",
            )
        if self._bank is not None:
            res = self._bank.assess(samples, t)
            verdicts.update(res.assessments)
            ctx.classes = {k: c.value for k, c in res.fault_class.items()}
        if self._freshness is not None:
            # input freshness is part of the monitor state Psi: inputs going stale or becoming
            # fresh again (a controller's commands coming back) is a MONITOR decision event
            ctx.fresh = self._freshness.assess(obs.input_ages_ms, t)
            verdicts[FRESHNESS] = ctx.fresh
        for name in self._expected:
            verdicts.setdefault(name, Assessment(Verdict.UNKNOWN, 0.0, "expected verdict missing"))
        names = self._known_monitors
        if not self._known_set.issuperset(verdicts):
            names = tuple(sorted(self._known_set.union(verdicts)))
        if len(names) > self.config.limits.max_monitor_names:
            return self._force(
                ctx,
                Reason.INVALID_OBSERVATION,
                f"observation.monitors: {len(names)} distinct monitor names, at most "
                f"{self.config.limits.max_monitor_names} (limits.max_monitor_names)",
            )
        if names is not self._known_monitors:
            self._known_monitors, self._known_set = names, frozenset(names)
        for n in names:  # seen before and now missing: no coverage is not coverage
            verdicts.setdefault(n, Assessment(Verdict.UNKNOWN, 0.0, "monitor verdict missing"))
        ctx.verdicts = verdicts
        ctx.state = self._state(obs, verdicts, ctx.classes)
        ctx.events = self._events.detect(ctx.state) or self._timer(t)
        if ctx.events:
            self._last_event_t = t
        return None

    def _timer(self, t: float) -> tuple[EventKind, ...]:
        """A TIMER event: a safer rung has driven ``events.redecide_s`` without any event."""
        after = self.config.events.redecide_s
        sw = self._switching
        if after is None or sw.active == 0 or sw.handover is not None or self._planning:
            return ()
        # the first accepted observation is always a START event, so this is set
        return (EventKind.TIMER,) if t - self._last_event_t >= after else ()

    def _fixed(self, ctx: _Step) -> Decision | None:
        """Stage 3: the single-controller baselines ignore every alarm by design."""
        idx = self._fixed_index
        if idx is None:
            return None
        sw = self._switching
        old = sw.active
        # back on the fixed controller after a fail-closed step (invalid input, ...)
        switched = sw.set_active(idx)
        kind = None if not switched else (SwitchKind.REVERSE if idx < old else SwitchKind.FORWARD)
        return self._decision(self._t(ctx), Reason.FIXED, ctx.events, switched=switched, kind=kind)

    def _forced_forward(self, ctx: _Step) -> Decision | None:
        """Stage 4: stale inputs, alarms and failed checks force the safety controller."""
        events, verdicts = ctx.events, ctx.verdicts
        if ctx.fresh is not None and ctx.fresh.verdict is Verdict.CRITICAL:
            return self._force(ctx, Reason.STALE_INPUT, ctx.fresh.detail, events)
        mcfg = self.config.monitors
        unknown: str | None = None
        for name in self._known_monitors:
            if name == FRESHNESS:
                continue  # stale safety-relevant inputs forced above; others only warn
            level = verdicts[name].verdict
            if level is Verdict.CRITICAL or (
                level is Verdict.WARNING and mcfg.warning_forces_switch
            ):
                return self._force(
                    ctx, Reason.CRITICAL_ALARM, f"monitor {name}: {level.name}", events
                )
            if level is Verdict.UNKNOWN and unknown is None:
                unknown = name
        if unknown is not None and mcfg.unknown_policy == "fail-closed":
            detail = verdicts[unknown].detail
            return self._force(
                ctx, Reason.MONITOR_UNKNOWN, f"monitor {unknown}: UNKNOWN ({detail})", events
            )
        return self._run_checks(ctx) if self._checks else None

    def _run_checks(self, ctx: _Step) -> Decision | None:
        """Every safety check, each within ``limits.plugin_call_ms``. A fault (raised,
        overran, UNKNOWN, garbage) fails closed with the first one's detail; CRITICAL
        verdicts force the forward switch with their proper responses merged."""
        state = ctx.state
        assert state is not None
        t, events = self._t(ctx), ctx.events
        fault: str | None = None
        failed: list[str] = []
        response: ControlAction | None = None
        for chk in self._checks:
            name = "check"
            try:
                name = str(chk.name)
                t0 = self._now_ns()
                res = coerce_assessment(f"check {name}", chk.check(state, t))
                took = self._now_ns() - t0
            except PLUGIN_FAULTS as exc:
                fault = fault or f"{name}: {_describe(exc)}"
                continue
            ctx.checks[name] = res
            if took > self._budget_ns:
                fault = fault or f"{name}: took {took / 1e6:.1f} ms"
            elif res.verdict is Verdict.UNKNOWN:
                fault = fault or (f"{name}: UNKNOWN ({res.detail})" if res.detail
                                  else f"{name}: UNKNOWN")
            elif res.verdict is Verdict.CRITICAL:
                failed.append(name)
                response = merge_actions(response, res.response)
        if fault is not None:
            return self._force(ctx, Reason.CHECK_FAULT, fault, events, response=response)
        if failed:
            detail = "; ".join(f"{n}: {ctx.checks[n].detail}" for n in failed)
            return self._force(ctx, Reason.CHECK_FAILED, detail, events, response=response,
                               envelope=self._envelope_names.issuperset(failed))
        return None

    def _startup_hold(self, ctx: _Step) -> Decision | None:
        """Stage 5: no controller selection in the first ``switching.startup_hold_s``."""
        t = self._t(ctx)
        if self._start_t is not None and t - self._start_t < self.config.switching.startup_hold_s:
            return self._decision(t, Reason.STARTUP_HOLD, ctx.events)
        return None

    def _envelope_return(self, ctx: _Step) -> Decision | None:
        """Stage 6: the way back after an envelope-caused forward switch (the envelope was
        clear in this step, or stage 4 would have decided): hold until it has been clear
        for ``envelope.return_hold_s``, then a handover at any speed (domain rules only
        with ``envelope.return_domain_rules``), warmed up as any other."""
        er = self._env_return
        if er is None:
            return None
        obs = ctx.obs
        assert obs is not None
        sw, t = self._switching, obs.t_s
        if sw.handover is not None:
            d = self._handover(ctx)
            if d.reason is Reason.HANDOVER_DONE:
                self._env_return = None
            elif d.reason is Reason.HANDOVER_TIMEOUT:
                er.clear_since = None
            return d
        if sw.active != self.safety:  # moved by something else: the rule has nothing to do
            self._env_return = None
            return None
        if er.clear_since is None:
            er.clear_since = t
            ctx.record = True
        env = self.config.envelope
        if t - er.clear_since < env.return_hold_s:
            return self._decision(t, Reason.ENVELOPE_HOLD, ctx.events)
        reason = sw.request_reverse(
            er.target, t, obs.features, any_speed=True, domain_rules=env.return_domain_rules
        )
        ctx.record = True
        return self._decision(t, reason, ctx.events)

    def _at_event(self, ctx: _Step) -> Decision | None:
        """Stage 7: at events, score; myopic forward selector; reverse decision."""
        if not ctx.events:
            return None
        scored = self._score(ctx)
        if isinstance(scored, Decision):
            return scored
        return self._select_forward(ctx, scored) or self._decide_reverse(ctx, scored)

    def _select_forward(self, ctx: _Step, scored: tuple[Scores, ...]) -> Decision | None:
        """The myopic forward selector: argmax of R over the current and safer rungs."""
        sw = self._switching
        if not self.strategy.forward or sw.active >= self.safety:
            return None
        w = self.config.reward
        # one-step rewards (paper, section 2.2); a forward switch never pays switching cost
        best = max(range(sw.active, self.safety + 1), key=lambda j: (reward(scored[j], w), -j))
        if best <= sw.active:
            return None
        self._planning = False
        executed = sw.forward(best)
        return self._decision(
            self._t(ctx),
            Reason.MYOPIC_FORWARD,
            ctx.events,
            switched=executed,
            kind=SwitchKind.FORWARD,
            action=sw.forward_action(self.controllers[best].max_speed_mps),
        )

    def _decide_reverse(self, ctx: _Step, scored: tuple[Scores, ...]) -> Decision | None:
        """While a safer rung drives: the myopic reverse switch, or a new planner root."""
        sw = self._switching
        if sw.active == 0 or self.strategy.reverse == "none":
            return None
        t, events = self._t(ctx), ctx.events
        if self.strategy.reverse == "myopic":
            w, omega = self.config.reward, sw.switches
            best = max(
                range(0, sw.active + 1),
                key=lambda j: (reward(scored[j], w, reverse=j < sw.active, switches=omega), j),
            )
            if best < sw.active:
                obs = ctx.obs
                assert obs is not None
                return self._decision(t, sw.request_reverse(best, t, obs.features), events)
            sw.abort()
            return self._decision(t, Reason.MYOPIC_KEEP, events)
        if self._planner is None:
            return self._force(ctx, Reason.PLANNER_FAULT, f"no planner: {self.model_error}", events)
        state = ctx.state
        assert state is not None
        try:
            t0 = self._now_ns()
            self._planner.reset(state, tuple(range(0, sw.active + 1)))
            took = self._now_ns() - t0
        except PLUGIN_FAULTS as exc:
            return self._force(ctx, Reason.PLANNER_FAULT, f"reset: {_describe(exc)}", events)
        if took > self._budget_ns:  # the same rule as every plug-in call
            return self._force(
                ctx, Reason.PLANNER_FAULT, f"reset() took {took / 1e6:.1f} ms", events
            )
        self._planning = True
        self._last_advice = None
        return self._decision(t, Reason.PLANNING, events)

    def _handover(self, ctx: _Step) -> Decision:
        """Stage 8: the switching routine; otherwise keep."""
        obs = ctx.obs
        assert obs is not None
        t, events, sw = obs.t_s, ctx.events, self._switching
        tick = sw.tick(t, obs.speed_mps, obs.features)
        if tick is not None:
            if tick.completed:
                return self._decision(
                    t, Reason.HANDOVER_DONE, events, switched=True, kind=SwitchKind.REVERSE
                )
            if tick.aborted:
                ctx.record = True
            return self._decision(t, tick.reason, events)
        if self._planning:
            return self._decision(t, Reason.PLANNING, events)
        return self._decision(t, Reason.KEEP if events else Reason.NO_EVENT, events)

    # -- plug-in calls --------------------------------------------------------------------
    def _score(self, ctx: _Step) -> tuple[Scores, ...] | Decision:
        """Surrogate scores for every rung, checked; any problem fails closed."""
        events = ctx.events
        if self._surrogate is None:
            return self._force(
                ctx, Reason.SURROGATE_FAULT, f"no surrogate: {self.model_error}", events
            )
        obs = ctx.obs
        assert obs is not None
        self._last_scores = ()
        try:
            t0 = self._now_ns()
            raw = self._surrogate.score(obs.features)
            took = self._now_ns() - t0
            scored = self._checked_scores(raw)
        except PLUGIN_FAULTS as exc:
            return self._force(ctx, Reason.SURROGATE_FAULT, _describe(exc), events)
        if scored is None:
            return self._force(ctx, Reason.SURROGATE_FAULT, "invalid scores", events)
        if took > self._budget_ns:
            return self._force(
                ctx, Reason.SURROGATE_FAULT, f"score() took {took / 1e6:.1f} ms", events
            )
        self._last_scores = scored
        if self.config.surrogate.out_of_domain == "fail-closed" and not all(
            s.in_domain for s in scored
        ):
            return self._force(
                ctx, Reason.OUT_OF_DOMAIN, "inputs outside the training support", events
            )
        return scored

    def _checked_scores(self, raw: object) -> tuple[Scores, ...] | None:
        """Clean copies of the surrogate's scores, or None when any is not valid.

        Valid: one :class:`Scores` per rung, performance and collision real numbers in
        [0, 1], ``in_domain`` a bool.
        """
        if not isinstance(raw, (tuple, list)) or len(raw) != len(self.controllers):
            return None
        out = []
        for s in raw:
            if not isinstance(s, Scores):
                return None
            p, c, d = s.performance, s.collision, s.in_domain
            if not (_unit(p) and _unit(c) and isinstance(d, (bool, np.bool_))):
                return None
            out.append(Scores(float(p), float(c), bool(d)))
        return tuple(out)

    def _prefetch_due(self, ctx: _Step, decision: Decision) -> bool:
        """Whether this step ends with a score-table prefetch: a planner that can, nothing
        being planned, a state, and a new decision event or a prefetch not finished."""
        if (
            self._planner_prefetch is None
            or decision.fault
            or ctx.state is None
            or self.strategy.reverse != "planner"
        ):
            return False
        if ctx.events or self._prefetch_root is None:
            self._prefetch_root = ctx.state
            self._prefetch_done = False
        return not self._prefetch_done and self.config.planning.prefetch_ms > 0

    def _prefetch(self, ctx: _Step, decision: Decision, budget_ms: float) -> Decision:
        """Warm the planner's score table around the last event's state (the first
        decision after a forward switch then needs no inference); a fault fails closed."""
        fetch = self._planner_prefetch
        root = self._prefetch_root
        assert fetch is not None and root is not None  # _prefetch_due / think checked
        try:
            t0 = self._now_ns()
            done = fetch(root, budget_ms)
            took_ms = (self._now_ns() - t0) / 1e6
        except PLUGIN_FAULTS as exc:
            return self._force(ctx, Reason.PLANNER_FAULT, f"prefetch: {_describe(exc)}")
        limit = max(PLANNER_OVERRUN_FACTOR * budget_ms, self.config.limits.plugin_call_ms)
        if took_ms > limit:
            return self._force(
                ctx, Reason.PLANNER_FAULT, f"prefetch({budget_ms:g} ms) took {took_ms:.1f} ms"
            )
        self._prefetch_done = done is True
        return decision

    def _plan_slice(
        self, ctx: _Step, decision: Decision, budget_ms: float | None = None
    ) -> Decision:
        """A slice of planning; a finished decision may start a handover in this step."""
        planner = self._planner
        assert planner is not None  # planning is only ever started with a planner
        budget = budget_ms if budget_ms is not None else self.config.planning.slice_ms
        try:
            t0 = self._now_ns()
            advice = planner.think(budget)
            took_ms = (self._now_ns() - t0) / 1e6
        except PLUGIN_FAULTS as exc:
            return self._force(ctx, Reason.PLANNER_FAULT, f"think: {_describe(exc)}")
        problem = _advice_problem(advice, self._switching.active)
        if problem:
            return self._force(ctx, Reason.PLANNER_FAULT, f"think: {problem}")
        limit = max(PLANNER_OVERRUN_FACTOR * budget, self.config.limits.plugin_call_ms)
        if took_ms > limit:
            return self._force(
                ctx, Reason.PLANNER_FAULT, f"think({budget:g} ms) took {took_ms:.1f} ms"
            )
        self._last_advice = advice
        if not advice.done:
            return replace(decision, planner=advice)
        self._planning = False
        ctx.record = True
        sw = self._switching
        target = advice.controller
        if target is None or target >= sw.active:
            sw.abort()
            return replace(decision, planner=advice, reason=Reason.PLANNER_KEEP)
        features = ctx.obs.features if ctx.obs is not None else {}
        reason = sw.request_reverse(target, decision.t_s, features)
        h = sw.handover
        return replace(
            decision,
            planner=advice,
            reason=reason,
            shadow=None if h is None else self._ids[h.target],
            control_action=sw.reverse_action() if h is not None else decision.control_action,
        )

    # -- decisions, state, bookkeeping ----------------------------------------------------
    def _decision(
        self,
        t: float,
        reason: Reason,
        events: tuple[EventKind, ...] = (),
        *,
        switched: bool = False,
        kind: SwitchKind | None = None,
        action: ControlAction | None = None,
        detail: str = "",
    ) -> Decision:
        sw = self._switching
        h = sw.handover
        return Decision(
            t_s=t,
            controller=self._ids[sw.active],
            switched=switched,
            reason=reason,
            events=events,
            switch_kind=kind,
            shadow=None if h is None else self._ids[h.target],
            control_action=action
            if action is not None
            else (sw.reverse_action() if h is not None else None),
            scores=self._last_scores,
            planner=self._last_advice,
            switches=sw.switches,
            fault=reason in FAULT_REASONS,
            detail=detail,
        )

    def _force(
        self,
        ctx: _Step,
        reason: Reason,
        detail: str,
        events: tuple[EventKind, ...] = (),
        *,
        response: ControlAction | None = None,
        envelope: bool = False,
    ) -> Decision:
        """Fail closed / forced forward switch: the safety controller (last rung) in charge.

        ``response``: a check's proper response, carried by this decision whether or not it
        switches (the safety controller keeps applying it while the check fails);
        ``envelope``: the envelope alone caused it (its return rule then applies).
        """
        self._planning = False
        ctx.record = True
        t = self._t(ctx)
        try:
            sw = self._switching
            before = sw.active
            executed = sw.forward(self.safety)
            self._note_envelope(envelope, executed, before)
            action = (
                sw.forward_action(self.controllers[self.safety].max_speed_mps)
                if executed
                else None
            )
            return self._decision(
                t,
                reason,
                events,
                switched=executed,
                kind=SwitchKind.FORWARD if executed else None,
                action=merge_actions(action, response),
                detail=detail,
            )
        except PLUGIN_FAULTS as exc:  # last resort: nothing but the ladder's last rung
            self._switching.active = self.safety
            self._switching.handover = None
            self._env_return = None
            return Decision(
                t,
                self._ids[self.safety],
                False,
                reason,
                events,
                fault=True,
                detail=f"{detail}; {_describe(exc)}",
            )

    def _note_envelope(self, envelope: bool, executed: bool, before: int) -> None:
        """Arm, re-arm or drop the envelope's return rule for a forced forward decision."""
        if not envelope or self.config.envelope.return_rule != "clear-hold":
            self._env_return = None  # another cause: the usual way back (the planner)
            return
        er = self._env_return
        if er is not None:
            er.clear_since = None  # violated again: the hold starts over
        elif executed and before < self.safety:
            self._env_return = _EnvelopeReturn(before)

    def _guarded(self, ctx: _Step, stage: Callable[[], Decision]) -> Decision:
        try:
            return stage()
        except PLUGIN_FAULTS as exc:  # policy: the hot path never raises
            return self._force(ctx, Reason.INTERNAL_FAULT, _describe(exc))

    def _state(
        self, obs: Observation, verdicts: Mapping[str, Assessment], classes: Mapping[str, str]
    ) -> State:
        f = obs.features
        sch = self.schema
        failures = [int(f[n]) for n in sch.failure]
        bank_components = self._bank.components if self._bank is not None else {}
        critical = Verdict.CRITICAL
        for name, a in verdicts.items():
            if a.verdict is not critical:
                continue
            if name in classes:
                # an in-process monitor's fault is a failure (Phi) once it is permanent;
                # until then it is an alarm in the monitor state (Psi) only
                if classes[name] != FaultClass.PERMANENT.value:
                    continue
                component = bank_components.get(name, a.component)
            else:
                component = a.component
            if component in sch.failure:
                failures[sch.failure.index(component)] = 1
        psi = tuple([verdicts[n].verdict.value for n in self._known_monitors])
        return State(
            obs.t_s,
            obs.speed_mps,
            tuple([f[n] for n in sch.structural]),
            tuple([f[n] for n in sch.temporal]),
            f[sch.traffic] if sch.traffic else 0.0,
            self._switching.active,
            tuple(failures),
            psi,
            self._switching.switches,
            obs.segment or 0,
            obs.segment_remaining_m,
            Scene(obs.t_s, obs.speed_mps, obs.ego, obs.objects) if self._checks else None,  # type: ignore[arg-type]
        )

    def _finish(self, ctx: _Step, decision: Decision, *, count_step: bool = True) -> None:
        """Bookkeeping (the one place faults are counted) and the decision record."""
        if count_step:
            self.steps += 1
        self.reason_counts[decision.reason.value] += 1
        if decision.fault:
            self.fault_counts[decision.reason.value] += 1
        if decision.switched:
            if decision.switch_kind is SwitchKind.FORWARD:
                self.forward_switches += 1
            else:
                self.reverse_switches += 1
        if self._records is None or not (
            decision.events
            or decision.switched
            or decision.fault
            or ctx.record
            or self.config.records.every_step
        ):
            return
        if self._closed:
            self.fault_counts["use-after-close"] += 1
            self._warn_once("closed", "step() after close(): decision records are not written")
            return
        try:
            rec = build_record(
                decision,
                step=self.steps,
                latency_us=(ctx.decided_ns - ctx.t0_ns) / 1e3,
                observation=ctx.obs,
                verdicts=ctx.verdicts,
                checks=ctx.checks,
                fault_classes=ctx.classes,
                controllers=self._ids,
                config_sha256=self._config_digest,
                model=self._model_digest(),
                source=ctx.source,
            )
            lost = _lost_records(self._records)
            self._records.write(rec)
            self._count_lost(lost)
        except PLUGIN_FAULTS as exc:  # a full disk must not stop the arbiter; the loss is counted
            self.fault_counts["record-write-failed"] += 1
            self._warn_once("records", "a decision record could not be written: %s", exc)

    def _count_lost(self, before: int) -> None:
        """Records a writer dropped without raising (a writer of our own keeps records while
        the disk is full and drops the oldest past its limit): counted as they are lost."""
        lost = _lost_records(self._records) - before
        if lost > 0:
            self.fault_counts["record-write-failed"] += lost
            self._warn_once("records", "%d decision records could not be written", lost)

    def _model_digest(self) -> str | None:
        try:
            d = getattr(self._surrogate, "digest", None)
            return d if isinstance(d, str) else None
        except PLUGIN_FAULTS:
            return None

    def _now_ns(self) -> int:
        """The injected clock, or the system's when it raises or returns garbage."""
        try:
            t = self._clock.now_ns()
            if isinstance(t, int) and not isinstance(t, bool):
                return t
        except PLUGIN_FAULTS:
            pass
        self.fault_counts["clock-fault"] += 1
        self._warn_once("clock", "the injected clock failed; using time.monotonic_ns()")
        return time.monotonic_ns()

    def _now_s(self) -> float:
        last = self._time.last
        return last if last is not None else self._now_ns() / 1e9

    def _t(self, ctx: _Step) -> float:
        if ctx.obs is not None:
            return ctx.obs.t_s
        return ctx.t_s if ctx.t_s is not None else self._now_s()

    def _warn_once(self, key: str, msg: str, *args: object) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning(msg, *args)


def _unit(x: object) -> bool:
    """A real number in [0, 1] (not a bool)."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and 0.0 <= float(x) <= 1.0


def _advice_problem(advice: object, active: int) -> str | None:
    """Why ``advice`` is not a usable PlannerAdvice for candidates 0..active, or None."""
    if not isinstance(advice, PlannerAdvice):
        return f"returned {type(advice).__name__}, not PlannerAdvice"
    c = advice.controller
    if c is not None and (isinstance(c, bool) or not isinstance(c, int) or not 0 <= c <= active):
        return f"advice.controller {c!r:.40} is not a candidate 0..{active}"
    if not isinstance(advice.done, bool):
        return f"advice.done {advice.done!r:.40} is not a bool"
    return None
