"""The Gymnasium wrapper: the arbiter between an agent and its environment (docs/gym.md).

One step of the wrapper is the adapter loop every adapter of the SDK runs
(:class:`rta_sdk.adapters.AdapterLoop`)::

    observation = adapter(StepContext)      # the env's last observation and info -> Observation
    decision = arbiter.step(observation)    # a composition that raises fails closed
    action = agent's (shield) / performant's or safety's (pair), with the control action
    env.step(action)                        # info["rta"]: the decision and episode totals

Two modes:

- *shield* (``performant=None``): ``step(action)`` takes the agent's action; while the
  arbiter puts the safety controller in charge the wrapper substitutes its action
  (``info["rta"]["substituted"]``, and ``substitution_penalty`` off the reward if asked);
- *pair* (``performant=`` given): the wrapper asks the controllers itself and ignores the
  action passed to ``step``; the performant controller is asked before the decision while it
  is in charge (its action is the adapter's ``proposed_action``, for the kinematic envelope),
  after it while it drives or warms up in shadow, and reset when it stops (``reset()`` on it,
  where it has one: a frame history, a recurrent state are then stale).

The arbiter never raises out of :meth:`DynamicSimplexWrapper.step`: an adapter that raises
or returns what is not an observation fails closed to the safety controller's action, and
so does a performant controller (pair mode) that raises or returns an action outside the
action space (recorded by the arbiter as an ``internal-fault``). The safety controller is
the last resort: an exception from it is the caller's and propagates.

Time: step ``k`` of an episode is at ``t_s = k * dt_s``. ``clock="sim"`` (default) runs the
arbiter on that time (a :class:`~rta_sdk.ManualClock`): the same seed gives the same
episode, and the planner is bounded by ``planning.max_iterations``, not by milliseconds
(the plug-in time limits then bound nothing); ``clock="host"`` runs it on the host's
monotonic clock, as in a vehicle; a :class:`~rta_sdk.ManualClock` given is driven as
``"sim"`` is (parts built on it, a planner for one, share the episode's time).
"""

from __future__ import annotations

import inspect
import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, SupportsFloat

import numpy as np

from rta_sdk import (
    Arbiter,
    ConfigError,
    ControlAction,
    Decision,
    ManualClock,
    Observation,
    Reason,
    RtaConfig,
    SwitchKind,
    config_from_mapping,
    load_config,
)
from rta_sdk.adapters import SYSTEM_CLOCK, AdapterLoop, Clock, RecordWriter, require_extra
from rta_sdk.plugins import MonitorBank, Planner, SafetyCheck, Surrogate

require_extra("gymnasium", "gym")
import gymnasium  # noqa: E402  (after the extra's check: a missing extra names itself)

Action = Any
Controller = Callable[[Any, Mapping[str, Any]], Action]  # (observation, info) -> action


@dataclass(frozen=True, slots=True)
class StepContext:
    """What the observation adapter sees at one step: the environment's latest observation
    and info (from ``reset`` or the last ``step``), the step's time ``t_s`` [s] and index,
    the performant controller's action at this step where it is known before the decision
    (shield mode: the agent's; pair mode: while it is in charge; else None), and the
    environment (``env.unwrapped`` for simulator state an observation does not carry)."""

    t_s: float
    step: int
    observation: Any
    info: Mapping[str, Any]
    proposed_action: Action | None
    env: gymnasium.Env[Any, Any]


ObservationAdapter = Callable[[StepContext], "Observation | Mapping[str, Any]"]
SamplesAdapter = Callable[[StepContext], "Mapping[str, Any] | None"]
ControlActionHandler = Callable[[Action, ControlAction, StepContext], Action]


@dataclass(frozen=True, slots=True)
class EpisodeTotals:
    """An episode's figures so far: steps, switches each way, steps and time [s] under each
    controller, decisions that failed closed (by reason), the agent's actions substituted
    (shield mode) and the performant controller's faults (pair mode)."""

    steps: int = 0
    forward_switches: int = 0
    reverse_switches: int = 0
    steps_by_controller: Mapping[str, int] = field(default_factory=dict)
    time_by_controller_s: Mapping[str, float] = field(default_factory=dict)
    faults: Mapping[str, int] = field(default_factory=dict)
    substitutions: int = 0
    performant_faults: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "forward_switches": self.forward_switches,
            "reverse_switches": self.reverse_switches,
            "steps_by_controller": dict(self.steps_by_controller),
            "time_by_controller_s": dict(self.time_by_controller_s),
            "faults": dict(self.faults),
            "substitutions": self.substitutions,
            "performant_faults": self.performant_faults,
        }


class _Tally:
    """The mutable counters behind :class:`EpisodeTotals` (internal)."""

    __slots__ = ("by_controller", "faults", "forward", "performant_faults", "reverse",
                 "steps", "substitutions")

    def __init__(self) -> None:
        self.steps = self.forward = self.reverse = self.substitutions = 0
        self.performant_faults = 0
        self.by_controller: Counter[str] = Counter()
        self.faults: Counter[str] = Counter()

    def note(self, d: Decision) -> None:
        self.steps += 1
        self.by_controller[d.controller] += 1
        if d.switched and d.switch_kind is not None:
            if d.switch_kind is SwitchKind.FORWARD:
                self.forward += 1
            else:
                self.reverse += 1
        if d.fault:
            self.faults[d.reason.value] += 1

    def totals(self, dt_s: float) -> EpisodeTotals:
        return EpisodeTotals(
            self.steps, self.forward, self.reverse, dict(self.by_controller),
            {c: round(n * dt_s, 9) for c, n in self.by_controller.items()},
            dict(self.faults), self.substitutions, self.performant_faults,
        )


class _Loop(AdapterLoop):
    """The SDK's adapter loop with the wrapper's step context (internal)."""

    def __init__(self, arbiter: Arbiter, adapter: ObservationAdapter,
                 samples: SamplesAdapter | None) -> None:
        super().__init__(arbiter)
        self.adapter = adapter
        self.samples_of = samples
        self.ctx: StepContext | None = None

    def compose(self, t_s: float) -> Observation | Mapping[str, Any] | str:
        assert self.ctx is not None
        obs = self.adapter(self.ctx)
        if not isinstance(obs, (Observation, Mapping)):
            return f"adapter returned {type(obs).__name__}, not an Observation or a mapping"
        return obs

    def samples(self) -> Mapping[str, Any] | None:
        if self.samples_of is None or self.ctx is None:
            return None
        return self.samples_of(self.ctx)

    def publish(self, decision: Decision) -> None:
        return None  # the wrapper acts on the decision itself


def _config(config: RtaConfig | Mapping[str, Any] | str | Path | None,
            schema: Any) -> RtaConfig:
    if config is None or isinstance(config, (str, Path)):
        return load_config(config, schema)
    if isinstance(config, RtaConfig):
        return config
    if isinstance(config, Mapping):
        return config_from_mapping(config, schema)
    raise ConfigError(f"config: expected an RtaConfig, a mapping or a TOML path, got "
                      f"{type(config).__name__}")


def _dt(env: gymnasium.Env[Any, Any], dt_s: float | None) -> float:
    if dt_s is None:
        dt_s = getattr(env.unwrapped, "dt", None)
        if dt_s is None:
            raise ConfigError("dt_s: the environment has no `dt`; give the control period "
                              "[s] of one env.step (e.g. dt_s=0.02 for CartPole)")
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float)) or not (
            math.isfinite(dt_s) and 0 < dt_s <= 3600):
        raise ConfigError(f"dt_s: {dt_s!r}; expected a number of seconds in (0, 3600]")
    return float(dt_s)


class DynamicSimplexWrapper(gymnasium.Wrapper[Any, Any, Any, Any],
                            gymnasium.utils.RecordConstructorArgs):
    """Dynamic Simplex between an agent and a Gymnasium environment.

    ``safety``: the safety controller, ``(observation, info) -> action``; ``adapter``:
    :class:`StepContext` -> :class:`~rta_sdk.Observation` (or a mapping of its fields);
    ``config``: an :class:`~rta_sdk.RtaConfig`, a mapping, a TOML path or None (the
    defaults), with two controllers (performant first, safety last); ``performant``: the
    performant controller for *pair* mode (None: *shield* mode, the agent's action).
    ``schema``, ``surrogate``, ``planner``, ``checks``, ``monitors`` and ``records`` go to
    the :class:`~rta_sdk.Arbiter` (``records``: a path or a RecordWriter); ``samples``: the
    monitor bank's samples of a step; ``on_control_action``: applies a decision's
    :class:`~rta_sdk.ControlAction` (speed cap, braking, holding the lane) to the safety
    controller's action; ``dt_s``: the period of one ``env.step`` [s] (default: the
    environment's ``dt``); ``substitution_penalty``: taken off the reward of a step whose
    action was substituted (shield mode); ``check_actions``: check the performant
    controller's actions against the action space in pair mode (an action outside it fails
    closed; Gymnasium's check costs about 30 us on a Dict space).
    """

    def __init__(
        self,
        env: gymnasium.Env[Any, Any],
        *,
        safety: Controller,
        adapter: ObservationAdapter,
        config: RtaConfig | Mapping[str, Any] | str | Path | None = None,
        performant: Controller | None = None,
        schema: Any = None,
        surrogate: Surrogate | None = None,
        planner: Planner | None = None,
        checks: tuple[SafetyCheck, ...] | list[SafetyCheck] = (),
        monitors: MonitorBank | None = None,
        samples: SamplesAdapter | None = None,
        records: RecordWriter | str | Path | None = None,
        on_control_action: ControlActionHandler | None = None,
        clock: Literal["sim", "host"] | Clock = "sim",
        dt_s: float | None = None,
        substitution_penalty: float = 0.0,
        check_actions: bool = True,
    ) -> None:
        # recorded for Gymnasium, which rebuilds a registered environment's wrappers from
        # its spec (env.spec.make()); not deep-copied as RecordConstructorArgs would (the
        # parts hold ONNX sessions): a rebuilt wrapper shares them (docs/gym.md, limits)
        self._saved_kwargs = {
            "safety": safety, "adapter": adapter, "config": config, "performant": performant,
            "schema": schema, "surrogate": surrogate, "planner": planner, "checks": checks,
            "monitors": monitors, "samples": samples, "records": records,
            "on_control_action": on_control_action, "clock": clock, "dt_s": dt_s,
            "substitution_penalty": substitution_penalty, "check_actions": check_actions}
        gymnasium.Wrapper.__init__(self, env)
        if not callable(safety):
            raise ConfigError("safety: expected a callable (observation, info) -> action")
        if not callable(adapter):
            raise ConfigError("adapter: expected a callable StepContext -> Observation")
        if performant is not None and not callable(performant):
            raise ConfigError("performant: expected a callable (observation, info) -> action")
        cfg = _config(config, schema)
        if len(cfg.controllers) != 2:
            raise ConfigError(f"controllers: the wrapper drives two controllers (performant "
                              f"first, safety last), the config has {len(cfg.controllers)}")
        if not (isinstance(substitution_penalty, (int, float))
                and math.isfinite(substitution_penalty)):
            raise ConfigError(f"substitution_penalty: {substitution_penalty!r}; a finite number")
        self.dt_s = _dt(env, dt_s)
        self.sim_clock: ManualClock | None = None
        if clock == "sim" or isinstance(clock, ManualClock):
            # a ManualClock given: the wrapper drives it (parts built on it share the time)
            self.sim_clock = clock if isinstance(clock, ManualClock) else ManualClock()
            arbiter_clock: Clock = self.sim_clock
        elif clock == "host":
            arbiter_clock = SYSTEM_CLOCK
        elif hasattr(clock, "now_ns"):
            arbiter_clock = clock
        else:
            raise ConfigError(f"clock: {clock!r}; allowed: 'sim', 'host' or a Clock")
        writer = RecordWriter(records) if isinstance(records, (str, Path)) else records
        self.arbiter = Arbiter(cfg, schema=schema, surrogate=surrogate, planner=planner,
                               checks=tuple(checks), monitors=monitors, clock=arbiter_clock,
                               records=writer)
        self._own_writer = writer if writer is not records else None
        self.performant_id = cfg.controllers[0].id
        self.safety_id = cfg.controllers[-1].id
        self.safety = safety
        self.performant = performant
        self.on_control_action = on_control_action
        self.substitution_penalty = float(substitution_penalty)
        self.check_actions = bool(check_actions)
        self._loop = _Loop(self.arbiter, adapter, samples)
        self._tally = _Tally()
        self._k = 0
        self._clock0_ns = 0
        self._last_obs: Any = None
        self._last_info: Mapping[str, Any] = {}
        self._in_charge = ""
        self._performant_running = False
        self.decision: Decision | None = None

    @property
    def mode(self) -> str:
        """``"shield"`` (the agent's action is the performant one) or ``"pair"``."""
        return "shield" if self.performant is None else "pair"

    @property
    def episode(self) -> EpisodeTotals:
        """This episode's totals so far."""
        return self._tally.totals(self.dt_s)

    # -- gymnasium ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Any, dict[str, Any]]:
        """Reset the controllers that have a ``reset()``, the environment, and the arbiter
        (a new run, :meth:`rta_sdk.Arbiter.reset`; its planner's search seeded with
        ``seed``, None: ``planning.seed``)."""
        for ctl in (self.safety, self.performant):
            _reset(ctl, seed)  # first: an environment may feed them while it starts
        obs, info = self.env.reset(seed=seed, options=options)
        self.arbiter.reset(seed)
        self._tally = _Tally()
        self._k = 0
        if self.sim_clock is not None:  # monotonic across episodes; one step apart
            self._clock0_ns = self.sim_clock.now_ns() + round(self.dt_s * 1e9)
        self._last_obs, self._last_info = obs, info
        # the ladder starts on the performant rung: reset it when it first does not run
        self._in_charge, self._performant_running = "", True
        self.decision = None
        info = dict(info)
        info["rta"] = {  # the keys of a step's, so that vector environments see one layout
            "t_s": None, "controller": self.arbiter.active, "reason": None, "events": [],
            "switched": False, "switch_kind": None, "shadow": None, "fault": False,
            "detail": "", "substituted": False, "episode": self.episode.as_dict()}
        return obs, info

    def step(self, action: Action) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """One decision and one environment step (docs/gym.md). Never raises because of the
        arbiter, the adapter or the performant controller."""
        t = self._k * self.dt_s
        if self.sim_clock is not None:
            self.sim_clock.set_ns(self._clock0_ns + round(t * 1e9))
        pair = self.performant is not None
        proposal: Action | None = action if not pair else None
        problem = ""
        if pair and self._in_charge == self.performant_id:
            proposal, problem = self._ask_performant()
        ctx = StepContext(t, self._k, self._last_obs, self._last_info, proposal, self.env)
        self._loop.ctx = ctx
        d = self._loop.step_once(t)
        if (pair and not problem and proposal is None
                and self.performant_id in (d.controller, d.shadow)):
            proposal, problem = self._ask_performant()  # to drive, or to warm up in shadow
        if problem:  # pair mode: the performant controller failed; the safety one drives
            self._tally.performant_faults += 1
            d = self.arbiter.fail_closed(Reason.INTERNAL_FAULT, problem, t_s=t)
        self._track_performant(d)
        act, substituted = self._action(d, action, proposal, ctx)
        self.decision = d
        self._tally.note(d)
        self._tally.substitutions += int(substituted and not pair)
        self._in_charge = d.controller
        obs, reward, terminated, truncated, info = self.env.step(act)
        self._k += 1
        self._last_obs, self._last_info = obs, info
        if substituted and not pair and self.substitution_penalty:
            reward = float(reward) - self.substitution_penalty
        info = dict(info)
        info["rta"] = self._info(d, substituted)
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Close the arbiter (flushing its records) and the environment."""
        self.arbiter.close()
        if self._own_writer is not None:
            self._own_writer.close()
        super().close()

    def summary(self) -> dict[str, Any]:
        """The arbiter's lifetime summary with this episode's totals."""
        return {**self.arbiter.summary(), "episode": self.episode.as_dict()}

    # -- the stages of a step ----------------------------------------------------------
    def _ask_performant(self) -> tuple[Action | None, str]:
        """The performant controller's action, or why there is none (pair mode)."""
        assert self.performant is not None
        try:
            act = self.performant(self._last_obs, self._last_info)
        except Exception as exc:
            return None, f"performant controller raised {type(exc).__name__}: {exc}"[:300]
        if not self.check_actions:
            return act, ""
        conformed, why = _conform(self.action_space, act)
        if why:
            return None, f"performant controller's action {act!r:.80}: {why}"
        return conformed, ""

    def _track_performant(self, d: Decision) -> None:
        """Pair mode: a performant controller that stops driving and is not warming up in
        shadow is reset (its history is stale by the next time it is asked)."""
        if self.performant is None:
            return
        running = d.controller == self.performant_id or d.shadow == self.performant_id
        if self._performant_running and not running:
            _reset(self.performant)
        self._performant_running = running

    def _action(self, d: Decision, action: Action, proposal: Action | None, ctx: StepContext
                ) -> tuple[Action, bool]:
        """The action the environment gets, and whether it is not the performant one."""
        if d.controller == self.performant_id and not d.fault:
            return (action if self.performant is None else proposal), False
        act = self.safety(self._last_obs, self._last_info)
        if d.control_action is not None and self.on_control_action is not None:
            act = self.on_control_action(act, d.control_action, ctx)
        return act, True

    def _info(self, d: Decision, substituted: bool) -> dict[str, Any]:
        return {
            "t_s": d.t_s,
            "controller": d.controller,
            "reason": d.reason.value,
            "events": [e.value for e in d.events],
            "switched": d.switched,
            "switch_kind": None if d.switch_kind is None else d.switch_kind.value,
            "shadow": d.shadow,
            "fault": d.fault,
            "detail": d.detail,
            "substituted": substituted,
            "episode": self.episode.as_dict(),
        }


def _reset(controller: object, seed: int | None = None) -> None:
    """``controller.reset(seed=seed)`` where its reset takes a seed (the episode's, so that a
    stochastic controller repeats with it), else ``reset()``; nothing without a reset."""
    reset = getattr(controller, "reset", None)
    if not callable(reset):
        return
    try:
        takes_seed = "seed" in inspect.signature(reset).parameters
    except (TypeError, ValueError):
        takes_seed = False
    if takes_seed:
        reset(seed=seed)
    else:
        reset()


def _conform(space: gymnasium.spaces.Space[Any], action: Any) -> tuple[Any, str]:
    """``action`` as the environment gets it, and why it is not in ``space`` ("" if it is).
    A Box takes what converts to its dtype and shape (float64 arrays, Python floats and
    lists for a float32 Box; Gymnasium's own check refuses them), converted."""
    try:
        if space.contains(action):
            return action, ""
        if isinstance(space, gymnasium.spaces.Box):
            a = np.asarray(action, dtype=space.dtype)
            if a.size != int(np.prod(space.shape)):
                return None, f"shape {np.shape(action)}, the action space's is {space.shape}"
            a = a.reshape(space.shape)
            if space.contains(a):
                return a, ""
            return None, (f"outside the bounds [{space.low.min():g}, {space.high.max():g}] "
                          "or not finite")
        return None, f"not in {space}"
    except Exception as exc:
        return None, f"not comparable with {space} ({type(exc).__name__})"
