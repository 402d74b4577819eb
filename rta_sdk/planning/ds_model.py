"""The Dynamic Simplex SMDP (SPEC section 3, Algorithm 1), generalised to K controllers.

A transition from state s under action a (the controller to drive):
  v   = surrogate performance of a * v_max(a)                      sampled speed [m/s]
  t_e = remaining distance in the current scene / v                 next scene [s]
  t_o ~ monitor-state change (generative model)                     [s]
  t_f ~ next permanent failure, kept only if it beats min(t_e, t_o, t_q)
  branch order of Algorithm 1: failure; else monitor if t_o < t_e and t_o < t_q;
  else scene if t_e < t_q; else scene and weather if t_e == t_q; else weather (t_q).
Traffic density is resampled on every transition; t_q counts down to the next weather query
and resets to tau_q after it. The horizon is the end of the ``horizon`` scenes ahead; the
reward is R(s, a) of SPEC section 2, with the switching cost on reverse switches only.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np

from ..config import RewardConfig
from ..reward import reward
from ..types import Scores
from .generative import GenerativeModels
from .mcts import Transition

EV_START, EV_FAILURE, EV_MONITOR, EV_SCENE, EV_SCENE_WEATHER, EV_WEATHER = range(6)


@dataclass(frozen=True, slots=True)
class Segment:
    structural: tuple[float, ...]
    length_m: float


@dataclass(frozen=True, slots=True)
class PlanState:
    scene: int  # index into the route ahead (0: the scene the root is in)
    remaining_m: float
    temporal: tuple[float, ...]
    traffic: float
    controller: int
    failures: tuple[int, ...]
    alarm: bool
    switches: int
    t_q: float
    elapsed_s: float = 0.0
    event: int = EV_START


class ScoreFn:
    """Memoised surrogate lookups on the discretised planning state (a lazily filled table).

    Key: scene, weather rounded to the weather grid, failures (with the alarm folded into
    the alarmed component), traffic rounded to an integer.
    """

    __slots__ = ("_cache", "_grid", "_names", "_surrogate", "calls")

    def __init__(self, surrogate: object, feature_names: FeatureNames, grid: float = 5.0) -> None:
        self._surrogate = surrogate
        self._names = feature_names
        self._grid = grid
        self._cache: dict[Hashable, tuple[Scores, ...]] = {}
        self.calls = 0

    def __call__(
        self, seg: Segment, temporal: tuple[float, ...], traffic: float, failures: tuple[int, ...]
    ) -> tuple[Scores, ...]:
        g = self._grid
        wq = tuple(round(v / g) * g for v in temporal)
        key = (seg.structural, wq, round(traffic), failures)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        n = self._names
        feats: dict[str, float] = dict(zip(n.structural, seg.structural))
        feats.update(zip(n.temporal, wq))
        if n.traffic:
            feats[n.traffic] = float(round(traffic))
        feats.update(zip(n.failure, (float(f) for f in failures)))
        self.calls += 1
        out = tuple(self._surrogate.score(feats))  # type: ignore[attr-defined]
        if len(self._cache) > 500_000:
            self._cache.clear()
        self._cache[key] = out
        return out


@dataclass(frozen=True, slots=True)
class FeatureNames:
    structural: tuple[str, ...]
    temporal: tuple[str, ...]
    traffic: str | None
    failure: tuple[str, ...]


class DynamicSimplexSMDP:
    """Event-driven SMDP of the paper over a known route ahead."""

    def __init__(
        self,
        route: Sequence[Segment],
        scores: ScoreFn,
        generative: GenerativeModels,
        weights: RewardConfig,
        max_speed_mps: Sequence[float],
        *,
        tau_q_s: float = 20.0,
        horizon: int = 3,
        alarm_component: int = 0,
    ) -> None:
        self.route = tuple(route)
        self.scores = scores
        self.gen = generative
        self.weights = weights
        self.vmax = tuple(max_speed_mps)
        self.k = len(self.vmax)
        self._actions = tuple(range(self.k))
        self.tau_q = tau_q_s
        self.horizon = min(horizon, len(self.route))
        self.alarm_component = alarm_component

    def actions(self, state: PlanState) -> Sequence[int]:
        return self._actions

    def key(self, s: PlanState) -> Hashable:
        return (s.event, s.scene, s.temporal, s.failures, s.alarm, s.controller, min(s.switches, 3))

    def effective_failures(self, s: PlanState) -> tuple[int, ...]:
        if not s.alarm or not s.failures:
            return s.failures
        f = list(s.failures)
        f[self.alarm_component] = 1
        return tuple(f)

    def step(self, s: PlanState, a: int, rng: np.random.Generator) -> Transition[PlanState]:
        seg = self.route[s.scene]
        sc = self.scores(seg, s.temporal, s.traffic, self.effective_failures(s))[a]
        rev = a < s.controller
        r = reward(sc, self.weights, reverse=rev, switches=s.switches)
        switches = s.switches + (1 if a != s.controller else 0)
        v = max(sc.performance * self.vmax[a], 0.1)
        t_e = s.remaining_m / v
        t_q = s.t_q
        t_o = self.gen.monitor_change_time(s.alarm, s.temporal, seg.structural, rng)
        n_working = len(s.failures) - sum(s.failures)
        t_f = self.gen.failure_time(n_working, rng)
        gen = self.gen
        scene, remaining, temporal, failures, alarm = (
            s.scene,
            s.remaining_m,
            s.temporal,
            s.failures,
            s.alarm,
        )
        if t_f < min(t_e, t_o, t_q):
            dt, ev = t_f, EV_FAILURE
            working = [i for i, f in enumerate(failures) if not f]
            j = working[int(rng.integers(len(working)))]
            failures = (*failures[:j], 1, *failures[j + 1 :])
            remaining -= v * dt
            t_q -= dt
        elif t_o < t_e and t_o < t_q:
            dt, ev = t_o, EV_MONITOR
            alarm = not alarm
            remaining -= v * dt
            t_q -= dt
        elif t_e < t_q:
            dt, ev = t_e, EV_SCENE
            scene += 1
            t_q -= dt
        elif t_e == t_q:
            dt, ev = t_e, EV_SCENE_WEATHER
            scene += 1
            temporal = gen.weather_step(temporal, rng)
            t_q = self.tau_q
        else:
            dt, ev = t_q, EV_WEATHER
            temporal = gen.weather_step(temporal, rng)
            remaining -= v * dt
            t_q = self.tau_q
        terminal = scene >= self.horizon
        if scene != s.scene and not terminal:
            remaining = self.route[scene].length_m
        nxt = PlanState(
            scene=scene,
            remaining_m=max(remaining, 0.0),
            temporal=temporal,
            traffic=gen.traffic_step(s.traffic, rng),
            controller=a,
            failures=failures,
            alarm=alarm,
            switches=switches,
            t_q=t_q,
            elapsed_s=s.elapsed_s + dt,
            event=ev,
        )
        return Transition(nxt, r, dt, terminal)


def finite_or(value: float, default: float) -> float:
    return value if math.isfinite(value) else default
