"""The arbiter: at every step, which controller's commands drive the system.

Data path (docs/architecture.md): observation -> validation -> monitors and freshness ->
state (Phi, Psi) -> event detection -> forced forward switch, or at events the myopic
forward selector and the reverse decision (myopic or planner) -> switching routine ->
decision -> record. Then, and only then, a slice of planning.

``step`` never raises: every fault (bad observation, time going backwards, a surrogate,
monitor, check or planner failure, an internal error) fails closed to the safety controller
with a reason code, and is counted in :attr:`Arbiter.fault_counts`.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Iterable, Mapping
from types import TracebackType
from typing import Any

from .checks import SafetyCheck
from .clock import SYSTEM_CLOCK, Clock
from .config import RtaConfig, load_config
from .errors import ModelLoadError, ObservationError, RtaError
from .events import EventDetector
from .monitors import MonitorBank
from .monitors.freshness import FreshnessMonitor
from .planning import Planner
from .records import RECORD_VERSION, RecordWriter
from .reward import reward
from .schema import FeatureSchema, av_schema
from .strategies import STRATEGY_TABLE, StrategySpec
from .surrogate import Surrogate
from .switching import DomainRules, SwitchingRoutine
from .types import (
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
)

FRESHNESS = "freshness"  # the input-freshness verdict's name in the monitor state


def build_surrogate(config: RtaConfig) -> Surrogate:
    """The surrogate the config names (``surrogate.kind``)."""
    k = len(config.controllers)
    if config.surrogate.kind == "table":
        from .surrogate.table import TableSurrogate

        return TableSurrogate.example(k)
    from .surrogate.onnx import OnnxSurrogate

    return OnnxSurrogate.load(
        config.surrogate.models_dir or None,
        model_set=config.surrogate.model_set,
        controllers=[c.id for c in config.controllers],
        roles=[c.role for c in config.controllers],
        performance_scale=config.surrogate.performance_scale,
    )


class Arbiter:
    """Runtime-assurance arbiter over an ordered ladder of controllers."""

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
        self.config = config if config is not None else load_config()
        cfg = self.config
        self.schema = schema or av_schema()
        self.strategy: StrategySpec = STRATEGY_TABLE[cfg.strategy]
        self.controllers = tuple(
            ControllerSpec(c.id, Role(c.role), c.max_speed_mps) for c in cfg.controllers
        )
        self.safety = len(self.controllers) - 1
        self._clock = clock
        self.model_error: str | None = None
        self._surrogate: Surrogate | None = surrogate
        if surrogate is None and self.strategy.fixed is None:
            try:
                self._surrogate = build_surrogate(cfg)
            except (ModelLoadError, RtaError, OSError) as exc:
                # Policy: no model, no performant driving. Every scored decision fails closed.
                self.model_error = str(exc)
        if self._surrogate is not None and self._surrogate.n_controllers != len(self.controllers):
            self.model_error = (
                f"surrogate scores {self._surrogate.n_controllers} controllers, "
                f"the ladder has {len(self.controllers)}"
            )
            self._surrogate = None
        self._planner = planner
        if planner is None and self.strategy.reverse == "planner" and self._surrogate is not None:
            from .planning.ds_planner import DynamicSimplexPlanner
            from .planning.generative import ParametricGenerativeModels, load_generative

            try:
                gen = (
                    load_generative(cfg.surrogate.models_dir or None, cfg.surrogate.model_set)
                    if cfg.surrogate.kind == "onnx"
                    else ParametricGenerativeModels()
                )
                self._planner = DynamicSimplexPlanner(
                    cfg, self.schema, self._surrogate, generative=gen, clock=clock
                )
            except (ModelLoadError, RtaError, OSError) as exc:
                # no planner: reverse decisions fail closed (stay on the safety side)
                self.model_error = str(exc)
        self._checks = tuple(checks)
        self._bank = monitors
        self._freshness = FreshnessMonitor(cfg.monitors.inputs) if cfg.monitors.inputs else None
        self._events = EventDetector(cfg.events)
        rules = DomainRules(
            cfg.switching.forbid, enabled=self.strategy.domain_rules and cfg.switching.domain_rules
        )
        ids = [c.id for c in self.controllers]
        if self.strategy.fixed == "safety":
            initial = self.safety
        elif self.strategy.fixed == "performant":
            initial = 0
        elif cfg.switching.initial_controller:
            initial = ids.index(cfg.switching.initial_controller)
        else:
            initial = 0
        self._switching = SwitchingRoutine(cfg.switching, initial, rules)
        self._records = records
        self._own_records = False
        if records is None and cfg.records.path:
            self._records = RecordWriter(
                cfg.records.path,
                flush=cfg.records.flush,
                flush_interval_ms=cfg.records.flush_interval_ms,
                clock=clock,
            )
            self._own_records = True
        self._config_digest = cfg.digest()
        self.fault_counts: Counter[str] = Counter()
        self.reason_counts: Counter[str] = Counter()
        self.forward_switches = 0
        self.reverse_switches = 0
        self.steps = 0
        self._last_t: float | None = None
        self._start_t: float | None = None
        self._known_monitors: tuple[str, ...] = ()
        self._planning = False
        self._last_scores: tuple[Scores, ...] = ()
        self._last_advice: PlannerAdvice | None = None

    # -- public -------------------------------------------------------------------------
    @property
    def active(self) -> str:
        return self.controllers[self._switching.active].id

    @property
    def surrogate(self) -> Surrogate | None:
        return self._surrogate

    @property
    def switch_count(self) -> int:
        """omega: executed switches so far."""
        return self._switching.switches

    @property
    def planning(self) -> bool:
        return self._planning

    def step(
        self, observation: Observation | Mapping[str, Any], samples: Mapping[str, Any] | None = None
    ) -> Decision:
        """Decide for one observation. Never raises; faults fail closed with a reason."""
        t0 = self._clock.now_ns()
        ctx: dict[str, Any] = {}
        try:
            decision = self._step(observation, samples, ctx)
        except Exception as exc:  # policy: the hot path never raises
            decision = self._force(
                self._now_s(), Reason.INTERNAL_FAULT, f"{type(exc).__name__}: {exc}", (), ctx
            )
        latency_us = (self._clock.now_ns() - t0) / 1e3
        if self._planning and not decision.fault:
            decision = self._plan_slice(decision, ctx)
        self.steps += 1
        self.reason_counts[decision.reason.value] += 1
        if decision.fault:
            self.fault_counts[decision.reason.value] += 1
        if decision.switched:
            if decision.switch_kind is SwitchKind.FORWARD:
                self.forward_switches += 1
            else:
                self.reverse_switches += 1
        if self._records is not None and (
            decision.events
            or decision.switched
            or decision.fault
            or ctx.get("record")
            or self.config.records.every_step
        ):
            self._write_record(decision, ctx, latency_us)
        return decision

    def think(self, budget_ms: float) -> PlannerAdvice | None:
        """Give the planner idle time between steps (optional; step() also plans a slice)."""
        if not self._planning or self._planner is None:
            return None
        decision = Decision(self._now_s(), self.active, False, Reason.PLANNING)
        self._plan_slice(decision, {}, budget_ms)
        return self._last_advice

    def close(self) -> None:
        if self._records is not None:
            if self._own_records:
                self._records.close()
            else:
                self._records.flush()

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
            "switches": self.switch_count,
            "forward_switches": self.forward_switches,
            "reverse_switches": self.reverse_switches,
            "faults": dict(self.fault_counts),
            "reasons": dict(self.reason_counts),
            "model_error": self.model_error,
        }

    # -- internals ----------------------------------------------------------------------
    def _now_s(self) -> float:
        return self._last_t if self._last_t is not None else self._clock.now_ns() / 1e9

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
        active = self.controllers[sw.active].id
        return Decision(
            t_s=t,
            controller=active,
            switched=switched,
            reason=reason,
            events=events,
            switch_kind=kind,
            shadow=None if h is None else self.controllers[h.target].id,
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
        t: float,
        reason: Reason,
        detail: str,
        events: tuple[EventKind, ...],
        ctx: dict[str, Any],
    ) -> Decision:
        """Fail closed / forced forward switch: the safety controller in charge now."""
        self._planning = False
        executed = self._switching.forward(self.safety)
        action = self._switching.forward_action(self.controllers[self.safety].max_speed_mps)
        ctx["record"] = True
        return self._decision(
            t,
            reason,
            events,
            switched=executed,
            kind=SwitchKind.FORWARD if executed else None,
            action=action if executed else None,
            detail=detail,
        )

    def _state(self, obs: Observation, verdicts: Mapping[str, Assessment | Verdict]) -> State:
        f = obs.features
        sch = self.schema
        failures = [int(f[n]) for n in sch.failure]
        for a in verdicts.values():
            if (
                isinstance(a, Assessment)
                and a.component in sch.failure
                and a.verdict is Verdict.CRITICAL
            ):
                failures[sch.failure.index(a.component)] = 1
        psi = tuple(int(_level(verdicts.get(n))) for n in self._known_monitors)
        return State(
            t_s=obs.t_s,
            speed_mps=obs.speed_mps,
            structural=tuple(float(f[n]) for n in sch.structural),
            temporal=tuple(float(f[n]) for n in sch.temporal),
            traffic=float(f[sch.traffic]) if sch.traffic else 0.0,
            controller=self._switching.active,
            failures=tuple(failures),
            monitors=psi,
            switches=self._switching.switches,
            segment=obs.segment or 0,
            segment_remaining_m=obs.segment_remaining_m,
        )

    def _step(
        self,
        observation: Observation | Mapping[str, Any],
        samples: Mapping[str, Any] | None,
        ctx: dict[str, Any],
    ) -> Decision:
        try:
            obs = (
                observation.checked()
                if isinstance(observation, Observation)
                else Observation.from_mapping(observation)
            )
            if not (math.isfinite(obs.t_s) and math.isfinite(obs.speed_mps)) or obs.speed_mps < 0:
                raise ObservationError("observation: t_s and speed_mps must be finite, speed >= 0")
            problems = self.schema.problems(obs.features)
            if problems:
                raise ObservationError("observation.features: " + "; ".join(problems))
        except ObservationError as exc:
            return self._force(self._now_s(), Reason.INVALID_OBSERVATION, str(exc), (), ctx)
        if self._last_t is not None and obs.t_s < self._last_t:
            return self._force(
                self._last_t,
                Reason.TIME_BACKWARDS,
                f"t_s {obs.t_s:.6f} < last {self._last_t:.6f}",
                (),
                ctx,
            )
        t = obs.t_s
        self._last_t = t
        if self._start_t is None:
            self._start_t = t
        ctx["obs"] = obs

        verdicts: dict[str, Assessment | Verdict] = {
            k: v for k, v in obs.monitors.items() if not isinstance(v, str)
        }
        if self._bank is not None and samples:
            verdicts.update(self._bank.assess(samples, t).assessments)
        fresh: Assessment | None = None
        if self._freshness is not None:
            # input freshness is part of the monitor state Psi: inputs going stale or becoming
            # fresh again (a controller's commands coming back) is a MONITOR decision event
            fresh = self._freshness.assess(obs.input_ages_ms, t)
            verdicts[FRESHNESS] = fresh
        names = tuple(sorted(set(self._known_monitors) | set(verdicts)))
        self._known_monitors = names
        for n in names:
            verdicts.setdefault(n, Assessment(Verdict.UNKNOWN, 0.0, "monitor verdict missing"))
        ctx["verdicts"] = verdicts
        state = self._state(obs, verdicts)
        ctx["state"] = state
        events = self._events.detect(state)

        if self.strategy.fixed is not None:
            return self._decision(t, Reason.FIXED, events)

        # -- forced forward switch: staleness, alarms, checks ---------------------------
        if fresh is not None and fresh.verdict is Verdict.CRITICAL:
            return self._force(t, Reason.STALE_INPUT, fresh.detail, events, ctx)
        mcfg = self.config.monitors
        for name in names:
            if name == FRESHNESS:
                continue  # stale safety-relevant inputs forced above; others only warn
            level = _level(verdicts[name])
            if level is Verdict.CRITICAL or (
                level is Verdict.WARNING and mcfg.warning_forces_switch
            ):
                return self._force(
                    t, Reason.CRITICAL_ALARM, f"monitor {name}: {level.name}", events, ctx
                )
            if level is Verdict.UNKNOWN and mcfg.unknown_policy == "fail-closed":
                return self._force(
                    t, Reason.MONITOR_UNKNOWN, f"monitor {name}: UNKNOWN", events, ctx
                )
        for chk in self._checks:
            try:
                res = chk.check(state, t)
                ok = isinstance(res, Assessment) and isinstance(res.verdict, Verdict)
            except Exception as exc:
                return self._force(t, Reason.CHECK_FAULT, f"check raised {exc!r}", events, ctx)
            if not ok or res.verdict is Verdict.UNKNOWN:
                return self._force(t, Reason.CHECK_FAULT, "check returned no verdict", events, ctx)
            if res.verdict is Verdict.CRITICAL:
                return self._force(t, Reason.CHECK_FAILED, f"{chk.name}: {res.detail}", events, ctx)

        sw = self._switching
        if t - self._start_t < self.config.switching.startup_hold_s:
            return self._decision(t, Reason.STARTUP_HOLD, events)

        features = obs.features
        if events:
            scored = self._score(features, events)
            if isinstance(scored, Decision):
                return scored
            # one-step rewards (SPEC section 2); a forward switch never pays switching cost
            w = self.config.reward
            if self.strategy.forward and sw.active < self.safety:
                best = max(
                    range(sw.active, self.safety + 1),
                    key=lambda j: (reward(scored[j], w), -j),
                )
                if best > sw.active:
                    self._planning = False
                    executed = sw.forward(best)
                    return self._decision(
                        t,
                        Reason.MYOPIC_FORWARD,
                        events,
                        switched=executed,
                        kind=SwitchKind.FORWARD,
                        action=sw.forward_action(self.controllers[best].max_speed_mps),
                    )
            if sw.active > 0 and self.strategy.reverse == "myopic":
                omega = sw.switches
                best = max(
                    range(0, sw.active + 1),
                    key=lambda j: (
                        reward(scored[j], w, reverse=j < sw.active, switches=omega),
                        j,
                    ),
                )
                if best < sw.active:
                    reason = sw.request_reverse(best, t, features)
                    return self._decision(t, reason, events)
                sw.abort()
                return self._decision(t, Reason.MYOPIC_KEEP, events)
            if sw.active > 0 and self.strategy.reverse == "planner" and self._planner is not None:
                try:
                    self._planner.reset(state, tuple(range(0, sw.active + 1)))
                except Exception as exc:
                    self._planning = False
                    ctx["record"] = True
                    return self._decision(t, Reason.PLANNER_FAULT, events, detail=repr(exc))
                self._planning = True
                self._last_advice = None
                return self._decision(t, Reason.PLANNING, events)
            if sw.active > 0 and self.strategy.reverse == "planner":
                ctx["record"] = True
                return self._decision(t, Reason.PLANNER_FAULT, events, detail="no planner")

        tick = sw.tick(t, obs.speed_mps, features)
        if tick is not None:
            if tick.completed:
                return self._decision(
                    t, Reason.HANDOVER_DONE, events, switched=True, kind=SwitchKind.REVERSE
                )
            if tick.aborted:
                ctx["record"] = True
            return self._decision(t, tick.reason, events)
        if self._planning:
            return self._decision(t, Reason.PLANNING, events)
        return self._decision(t, Reason.KEEP if events else Reason.NO_EVENT, events)

    def _score(
        self, features: Mapping[str, float], ev: tuple[EventKind, ...]
    ) -> tuple[Scores, ...] | Decision:
        ctx: dict[str, Any] = {}
        t = self._now_s()
        if self._surrogate is None:
            return self._force(
                t, Reason.SURROGATE_FAULT, f"no surrogate: {self.model_error}", ev, ctx
            )
        try:
            scored = self._surrogate.score(features)
        except Exception as exc:
            self._last_scores = ()
            return self._force(t, Reason.SURROGATE_FAULT, f"{type(exc).__name__}: {exc}", ev, ctx)
        if len(scored) != len(self.controllers) or not all(
            isinstance(s, Scores)
            and math.isfinite(s.performance)
            and math.isfinite(s.collision)
            and 0.0 <= s.collision <= 1.0
            for s in scored
        ):
            self._last_scores = ()
            return self._force(
                t, Reason.SURROGATE_FAULT, "surrogate returned invalid scores", ev, ctx
            )
        self._last_scores = tuple(scored)
        if self.config.surrogate.out_of_domain == "fail-closed" and not all(
            s.in_domain for s in scored
        ):
            return self._force(
                t, Reason.OUT_OF_DOMAIN, "inputs outside the training support", ev, ctx
            )
        return self._last_scores

    def _plan_slice(
        self, decision: Decision, ctx: dict[str, Any], budget_ms: float | None = None
    ) -> Decision:
        planner = self._planner
        if planner is None:
            self._planning = False
            return decision
        try:
            advice = planner.think(
                budget_ms if budget_ms is not None else self.config.planning.slice_ms
            )
        except Exception as exc:
            self._planning = False
            self.fault_counts[Reason.PLANNER_FAULT.value] += 1
            ctx["record"] = True
            return _replace(decision, reason=Reason.PLANNER_FAULT, fault=True, detail=repr(exc))
        self._last_advice = advice
        if not advice.done:
            return _replace(decision, planner=advice)
        self._planning = False
        ctx["record"] = True
        sw = self._switching
        obs: Observation | None = ctx.get("obs")
        target = advice.controller
        if target is None or not 0 <= target <= sw.active:
            sw.abort()
            return _replace(decision, planner=advice, reason=Reason.PLANNER_KEEP)
        if target == sw.active:
            sw.abort()
            return _replace(decision, planner=advice, reason=Reason.PLANNER_KEEP)
        features = obs.features if obs is not None else {}
        reason = sw.request_reverse(target, decision.t_s, features)
        h = sw.handover
        return _replace(
            decision,
            planner=advice,
            reason=reason,
            shadow=None if h is None else self.controllers[h.target].id,
            control_action=sw.reverse_action() if h is not None else decision.control_action,
        )

    def _write_record(self, d: Decision, ctx: Mapping[str, Any], latency_us: float) -> None:
        obs: Observation | None = ctx.get("obs")
        verdicts: Mapping[str, Assessment | Verdict] = ctx.get("verdicts", {})
        rec: dict[str, Any] = {
            "v": RECORD_VERSION,
            "t_s": d.t_s,
            "step": self.steps,
            "events": [e.value for e in d.events],
            "controller": d.controller,
            "forward": d.controller,
            "shadow": d.shadow,
            "switched": d.switched,
            "switch_kind": d.switch_kind.value if d.switch_kind else None,
            "reason": d.reason.value,
            "fault": d.fault,
            "detail": d.detail,
            "switches": d.switches,
            "latency_us": round(latency_us, 2),
            "speed_mps": obs.speed_mps if obs else None,
            "features": dict(obs.features) if obs else None,
            "input_ages_ms": dict(obs.input_ages_ms) if obs else None,
            "monitors": {k: _level(v).name for k, v in verdicts.items()},
            "scores": [
                {
                    "controller": c.id,
                    "performance": s.performance,
                    "collision": s.collision,
                    "in_domain": s.in_domain,
                }
                for c, s in zip(self.controllers, d.scores)
            ],
            "planner": None
            if d.planner is None
            else {
                "controller": d.planner.controller,
                "done": d.planner.done,
                "iterations": d.planner.iterations,
                "elapsed_ms": round(d.planner.elapsed_ms, 3),
                "stopped": d.planner.stopped,
                "q": list(d.planner.q_values),
                "visits": list(d.planner.visits),
            },
            "control_action": None
            if d.control_action is None
            else {
                "speed_cap_mps": d.control_action.speed_cap_mps,
                "decel_request_mps2": d.control_action.decel_request_mps2,
            },
            "config_sha256": self._config_digest,
            "model": getattr(self._surrogate, "digest", None),
        }
        try:
            if self._records is not None:
                self._records.write(rec)
        except Exception:  # a full disk must not stop the arbiter; the loss is counted
            self.fault_counts["record-write-failed"] += 1


def _level(v: Assessment | Verdict | None) -> Verdict:
    if v is None:
        return Verdict.UNKNOWN
    return v.verdict if isinstance(v, Assessment) else v


def _replace(d: Decision, **changes: Any) -> Decision:
    return dataclasses.replace(d, **changes)
