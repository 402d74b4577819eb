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

Speed by design, not by cutting the model: states are named tuples; surrogate scores come
from a table over the discretised state (weather on the generative model's 5-unit grid,
integer traffic), filled lazily from the surrogate; random numbers are drawn from the
search's generator in blocks and turned into samples by inverse CDFs; and the random
rollout runs as one tight loop (:meth:`DynamicSimplexSMDP.rollout`) over the same
transition function the tree uses.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..config import RewardConfig
from ..reward import switching_cost
from .generative import GenerativeModels, ParametricGenerativeModels
from .mcts import Transition

EV_START, EV_FAILURE, EV_MONITOR, EV_SCENE, EV_SCENE_WEATHER, EV_WEATHER = range(6)
EVENT_NAMES = ("start", "failure", "monitor", "scene", "scene+weather", "weather")
TRAFFIC_LEVELS: tuple[float, ...] = tuple(float(i) for i in range(11))


@dataclass(frozen=True, slots=True)
class Segment:
    structural: tuple[float, ...]
    length_m: float


class PlanState(NamedTuple):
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


def _new_state(values: tuple[object, ...]) -> PlanState:
    # tuple.__new__ skips the generated keyword __new__ of the named tuple (hot path)
    return tuple.__new__(PlanState, values)


@dataclass(frozen=True, slots=True)
class FeatureNames:
    structural: tuple[str, ...]
    temporal: tuple[str, ...]
    traffic: str | None
    failure: tuple[str, ...]


class ScoreFn:
    """Per-controller (performance, collision) from a lazily filled table over the
    discretised planning state: scene, weather snapped to the grid, integer traffic,
    failures (with the alarm folded into the alarmed component)."""

    __slots__ = ("_batch", "_cache", "_grid", "_levels", "_names", "_order", "_surrogate", "calls")

    BLOCK = 160  # rows per batched fill (27 weather cells x 5 traffic levels fit)

    def __init__(
        self,
        surrogate: object,
        feature_names: FeatureNames,
        grid: float = 5.0,
        traffic_levels: Sequence[float] = TRAFFIC_LEVELS,
    ) -> None:
        self._surrogate = surrogate
        self._names = feature_names
        self._grid = grid
        self._cache: dict[Hashable, tuple[tuple[float, float], ...]] = {}
        self.calls = 0
        self._levels = tuple(traffic_levels)
        # a surrogate with batched predict() fills a block of neighbours per miss: the
        # weather grid point and its +-1 step neighbours, traffic levels within +-2
        self._batch = getattr(surrogate, "predict", None)
        schema = getattr(surrogate, "schema", None)
        self._order: tuple[str, ...] = tuple(schema.names) if schema is not None else ()
        if not self._order:
            self._batch = None

    def _fill_block(
        self, seg: Segment, temporal: tuple[float, ...], traffic: float, failures: tuple[int, ...]
    ) -> None:
        import itertools

        g = self._grid
        n = self._names
        base: dict[str, float] = dict(zip(n.structural, seg.structural))
        base.update(zip(n.failure, (float(f) for f in failures)))
        moves = [(-g, 0.0, g) if i < 3 else (0.0,) for i in range(len(temporal))]
        keys = []
        rows = []
        # traffic moves one level per transition: the levels within two of the current one
        near = [lv for lv in self._levels if abs(lv - traffic) <= 2.0]
        for dw in itertools.product(*moves):
            w = tuple(v + d for v, d in zip(temporal, dw))
            if any(v < 0.0 or v > 100.0 for v in w[:3]):
                continue
            for lv in near:
                k = (seg.structural, w, lv, failures)
                if k in self._cache:
                    continue
                feats = dict(base)
                feats.update(zip(n.temporal, w))
                if n.traffic:
                    feats[n.traffic] = lv
                keys.append(k)
                rows.append([feats[name] for name in self._order])
        if not rows:
            return
        self.calls += 1
        # one fixed batch shape: onnxruntime re-plans its memory for every new input shape,
        # which made the first call at each new size take milliseconds
        count = len(rows)
        block = self.BLOCK
        while block < count:
            block *= 2
        rows.extend([rows[-1]] * (block - count))
        perf, col, _ = self._batch(np.asarray(rows, dtype=np.float64))  # type: ignore[misc]
        for i, k in enumerate(keys):
            self._cache[k] = tuple(
                (float(perf[i, j]), float(col[i, j])) for j in range(perf.shape[1])
            )

    @property
    def table(self) -> dict[Hashable, tuple[tuple[float, float], ...]]:
        return self._cache

    @property
    def names(self) -> FeatureNames:
        return self._names

    def snap(self, temporal: Sequence[float]) -> tuple[float, ...]:
        g = self._grid
        return tuple(float(round(v / g) * g) for v in temporal)

    def lookup(
        self, seg: Segment, temporal: tuple[float, ...], traffic: float, failures: tuple[int, ...]
    ) -> tuple[tuple[float, float], ...]:
        key = (seg.structural, temporal, traffic, failures)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        if self._batch is not None:
            self._fill_block(seg, temporal, traffic, failures)
            hit = self._cache.get(key)
            if hit is not None:
                return hit
        n = self._names
        feats: dict[str, float] = dict(zip(n.structural, seg.structural))
        feats.update(zip(n.temporal, self.snap(temporal)))
        if n.traffic:
            feats[n.traffic] = float(round(traffic))
        feats.update(zip(n.failure, (float(f) for f in failures)))
        self.calls += 1
        scores = self._surrogate.score(feats)  # type: ignore[attr-defined]
        out = tuple((float(s.performance), float(s.collision)) for s in scores)
        self._cache[key] = out
        return out


class _Uniforms:
    """Uniform(0, 1) numbers drawn from a Generator in blocks (deterministic per seed).

    ``take(n)`` returns the buffer and an index with at least ``n`` numbers left.
    """

    __slots__ = ("_rng", "buf", "i")

    BLOCK = 8192

    def __init__(self) -> None:
        self._rng: np.random.Generator | None = None
        self.buf: list[float] = []
        self.i = 0

    @property
    def rng(self) -> np.random.Generator:
        if self._rng is None:
            raise RuntimeError("no generator bound")
        return self._rng

    def bind(self, rng: np.random.Generator) -> None:
        if rng is not self._rng:
            self._rng = rng
            self.buf = []
            self.i = 0

    def take(self, n: int) -> tuple[list[float], int]:
        i = self.i
        if i + n > len(self.buf):
            if self._rng is None:
                raise RuntimeError("no generator bound")
            self.buf = self._rng.random(self.BLOCK).tolist()
            i = 0
        self.i = i + n
        return self.buf, i


class DynamicSimplexSMDP:
    """Event-driven SMDP of the paper over a known route ahead (parametric generative models)."""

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
        self._u = _Uniforms()
        # the parametric defaults sample by inverse CDF from block-drawn uniforms; any other
        # GenerativeModels implementation is called through its protocol methods
        self._fast = isinstance(generative, ParametricGenerativeModels)
        self._rates: dict[tuple[tuple[float, ...], tuple[float, ...]], float] = {}
        self._cache = scores.table
        g = (
            generative
            if isinstance(generative, ParametricGenerativeModels)
            else (ParametricGenerativeModels())
        )
        self._inv_shape = 1.0 / g.weibull_shape
        n_t = len(scores.names.temporal)
        self._w_lo = tuple(g.weather_low[i] if i < len(g.weather_low) else 0.0 for i in range(n_t))
        self._w_hi = tuple(
            g.weather_high[i] if i < len(g.weather_high) else 100.0 for i in range(n_t)
        )
        self._w_mv = tuple(
            (g.weather_moves[i] if i < len(g.weather_moves) else 1) * g.weather_step_size
            for i in range(n_t)
        )
        self._pg = g
        self._moving = tuple(i for i in range(n_t) if self._w_mv[i])
        self._draws = 4 + n_t  # uniforms one transition may use
        self._n_fail = len(scores.names.failure)
        self._wb_scale = [0.0] + [
            g.weibull_scale_s * n ** (-self._inv_shape) for n in range(1, self._n_fail + 1)
        ]

    def actions(self, state: PlanState) -> Sequence[int]:
        return self._actions

    def key(self, s: PlanState) -> Hashable:
        return (s.event, s.scene, s.temporal, s.failures, s.alarm, s.controller, min(s.switches, 3))

    # -- the transition ---------------------------------------------------------------
    def _weather(self, temporal: tuple[float, ...], buf: list[float], i: int) -> tuple[float, ...]:
        """One neighbourhood move per weather query (uses buf[i : i + len(temporal)])."""
        if not self._fast:
            return self.gen.weather_step(temporal, self._u.rng)
        out = list(temporal)
        lo, hi, mv = self._w_lo, self._w_hi, self._w_mv
        for j in self._moving:
            v = out[j] + (int(buf[i + j] * 3.0) - 1) * mv[j]
            out[j] = lo[j] if v < lo[j] else (hi[j] if v > hi[j] else v)
        return tuple(out)

    def _rate(self, temporal: tuple[float, ...], structural: tuple[float, ...]) -> float:
        key = (temporal, structural)
        r = self._rates.get(key)
        if r is None:
            r = self._rates[key] = self._pg.alarm_rate(temporal, structural)
        return r

    def _advance(self, s: PlanState, a: int) -> tuple[PlanState, float, float, bool]:
        buf, i = self._u.take(self._draws)
        gen = self.gen
        seg = self.route[s.scene]
        fails = s.failures
        if s.alarm and fails:
            j = self.alarm_component
            fails_eff = (*fails[:j], 1, *fails[j + 1 :])
        else:
            fails_eff = fails
        hit = self._cache.get((seg.structural, s.temporal, s.traffic, fails_eff))
        if hit is None:
            hit = self.scores.lookup(seg, s.temporal, s.traffic, fails_eff)
        perf, col = hit[a]
        w = self.weights
        r = w.a1 * perf - w.a2 * col
        if a < s.controller:
            r -= w.a3 * switching_cost(s.switches, w.max_switches)
        switches = s.switches + (a != s.controller)
        v = perf * self.vmax[a]
        if v < 0.1:
            v = 0.1
        t_e = s.remaining_m / v
        t_q = s.t_q
        n_working = self._n_fail - sum(fails)
        if self._fast:
            pg = self._pg
            # monitor-state change: alarm duration, or inter-arrival at a weather-driven rate
            if s.alarm:
                t_o = -math.log(1.0 - buf[i]) * pg.alarm_mean_duration_s
            else:
                rate = self._rate(s.temporal, seg.structural)
                t_o = -math.log(1.0 - buf[i]) / rate if rate > 0 else math.inf
            if n_working:
                # min of n iid Weibull(k, lam) is Weibull(k, lam * n**(-1/k))
                t_f = self._wb_scale[n_working] * (-math.log(1.0 - buf[i + 1])) ** self._inv_shape
            else:
                t_f = math.inf
        else:
            rng = self._u.rng
            t_o = gen.monitor_change_time(s.alarm, s.temporal, seg.structural, rng)
            t_f = gen.failure_time(n_working, rng)
        scene, remaining, temporal, alarm = s.scene, s.remaining_m, s.temporal, s.alarm
        if t_f < t_e and t_f < t_o and t_f < t_q:
            dt, ev = t_f, EV_FAILURE
            working = [n for n, f in enumerate(fails) if not f]
            j = working[int(buf[i + 2] * len(working))]
            fails = (*fails[:j], 1, *fails[j + 1 :])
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
            temporal = self._weather(temporal, buf, i + 4)
            t_q = self.tau_q
        else:  # the weather query comes first
            dt, ev = t_q, EV_WEATHER
            temporal = self._weather(temporal, buf, i + 4)
            remaining -= v * dt
            t_q = self.tau_q
        terminal = scene >= self.horizon
        if scene != s.scene:
            remaining = 0.0 if terminal else self.route[scene].length_m
        elif remaining < 0.0:
            remaining = 0.0
        if self._fast:
            pg = self._pg
            traffic = s.traffic + (int(buf[i + 3] * 3.0) - 1)
            if traffic < pg.traffic_low:
                traffic = pg.traffic_low
            elif traffic > pg.traffic_high:
                traffic = pg.traffic_high
        else:
            traffic = gen.traffic_step(s.traffic, self._u.rng)
        nxt = _new_state(
            (
                scene,
                remaining,
                temporal,
                traffic,
                a,
                fails,
                alarm,
                switches,
                t_q,
                s.elapsed_s + dt,
                ev,
            )
        )
        return nxt, r, dt, terminal

    def step(self, s: PlanState, a: int, rng: np.random.Generator) -> Transition[PlanState]:
        self._u.bind(rng)
        nxt, r, dt, terminal = self._advance(s, a)
        return Transition(nxt, r, dt, terminal)

    def rollout(
        self,
        s: PlanState,
        depth: int,
        max_depth: int,
        gamma: float,
        tau_s: float | None,
        rng: np.random.Generator,
    ) -> float:
        """Discounted return of the random default policy from ``s`` (one tight loop)."""
        self._u.bind(rng)
        take = self._u.take
        k = self.k
        total, disc = 0.0, 1.0
        adv = self._advance
        while depth < max_depth:
            buf, i = take(1)
            s, r, dt, terminal = adv(s, int(buf[i] * k))
            total += disc * r
            disc *= gamma if tau_s is None else gamma ** (dt / tau_s)
            depth += 1
            if terminal:
                break
        return total
