"""The closed loop: a route, the camera with its faults, the monitors, the arbiter, the cars.

One control step (10 Hz):

1. the weather walk and the fault process advance; the camera renders the frame (or drops
   it) with the faults on its lens;
2. the project's monitors (occlusion, blur, and the OOD detector when enabled) assess the
   delivered frame; their verdicts, and the camera's input age (freshness), go into the
   observation with the segment's labels, the weather and the camera's failure flag (set
   once the monitor bank has classified a fault as permanent);
3. ``Arbiter.step`` decides who drives; the learned policy consumes frames when it drives or
   warms up in shadow mode, and loses its history otherwise;
4. the controller in charge commands the ego (with the control action of a switch: the
   speed cap and deceleration of a forward switch, the handover speed of a reverse one);
   highway-env moves everyone.

Episodes are seedable and reproducible: the traffic of each segment, the weather, the faults
and the camera noise draw from separate streams of the seed, so every configuration meets
the same conditions for a seed (common random numbers) until its own driving changes them.
:func:`run_episode` returns one :class:`EpisodeResult` row.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Generator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rta_sdk import (
    Arbiter,
    Assessment,
    ControlAction,
    Decision,
    Observation,
    Reason,
    SwitchKind,
    Verdict,
)
from rta_sdk._clock import SYSTEM_CLOCK, ManualClock
from rta_sdk._config import RouteSegment, RtaConfig, config_from_mapping
from rta_sdk._monitors import FaultClass, MonitorBank
from rta_sdk._monitors.image import BlurMonitor, OcclusionMonitor
from rta_sdk._strategies import PAPER_CONFIGURATIONS

from .camera import Camera
from .drivers import SAFETY, Command, RuleDriver, stopping_for_junction
from .faults import FaultSchedule
from .kinematics import scene_kinematics
from .policy import LearnedPolicy
from .routes import Route, SegmentSpec, route_named
from .scenarios import SegmentWorld, family
from .schema import CAMERA_FAILED, ROAD_INTERSECTION, ROAD_ROUNDABOUT, highway_schema
from .weather import Weather, WeatherProcess, random_weather

DT_S = 0.1
PERFORMANT, SAFE = "learned", "idm"
# the paper's configurations as the testbed runs them by default: with the kinematic safety
# envelope in the forward switch (docs/sim.md); NAME-paper is the paper's configuration
# without it, kept beside it in every study
PAPER_VARIANT = "-paper"
CONFIGS = {"learned": "performant-only", "idm": "safety-only", **PAPER_CONFIGURATIONS,
           **{f"{name}{PAPER_VARIANT}": strategy for name, strategy in
              PAPER_CONFIGURATIONS.items()}}
PAPER_CONFIGS = ("learned", "idm", "SA", "GS", "DS")
ENVELOPE_CHECKS = ["rss", "ttc"]


def uses_envelope(config: str) -> bool:
    """Does the testbed configuration ``config`` run with the kinematic envelope?"""
    return config in PAPER_CONFIGURATIONS
IMAGE_MONITORS = ("occlusion", "blur", "ood")
BLUR_THRESHOLD = 200.0  # Laplacian variance; docs/sim.md: sharp frames >= 370, blurred <= 125
CAMERA_MAX_AGE_MS = 250.0  # two frames late is stale
# the columns of a row measured on the host's clock: the rest is a function of the arguments
HOST_COLUMNS = ("wall_s", "steps_per_s", "planner_ms_mean", "planner_ms_p99")


def testbed_config_mapping(strategy: str, route: Sequence[RouteSegment] = (), seed: int = 0,
                           checks: Sequence[str] = (), /, **overrides: Any) -> dict[str, Any]:
    """The arbiter's configuration on the testbed (docs/sim.md), as a mapping; ``checks``:
    the kinematic checks of the forward switch (none: the paper's configuration);
    ``overrides``: top-level tables merged over the defaults (``envelope`` too)."""
    data: dict[str, Any] = {
        "strategy": strategy,
        "controllers": [
            {"id": PERFORMANT, "role": "performant", "max_speed_mps": 30.0},
            {"id": SAFE, "role": "safety", "max_speed_mps": 22.0},
        ],
        "reward": {"a1": 1.0, "a2": 1.0, "a3": 0.5, "max_switches": 10},
        "events": {"weather_step": 5.0, "traffic_level_edges": [3.5, 6.5]},
        "switching": {
            "domain_rules": True,
            # no reverse switch in a roundabout or an intersection segment, none above 20 m/s
            "forbid": [{"feature": "road_type", "values": [float(ROAD_ROUNDABOUT),
                                                           float(ROAD_INTERSECTION)]}],
            "handover_speed_mps": 20.0,
            "warmup_s": 0.5,
            "handover_timeout_s": 20.0,
            "forward_decel_mps2": 2.0,
        },
        # planning bounded by iterations, not the host's time: decisions are reproducible
        # (300 iterations take well under a second; 60 s is the largest budget a config accepts)
        "planning": {"budget_ms": 60_000.0, "slice_ms": 60_000.0, "max_iterations": 300,
                     "default_segment_m": 300.0, "seed": seed},
        "monitors": {"inputs": [{"name": "camera", "max_age_ms": CAMERA_MAX_AGE_MS,
                                 "safety_relevant": True}]},
        "surrogate": {"model_set": "highway"},
        "envelope": {"checks": list(checks)},
    }
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return data


def episode_config_mapping(spec: EpisodeSpec) -> dict[str, Any]:
    """The arbiter's configuration of an episode (in process and over the wire alike)."""
    return testbed_config_mapping(
        CONFIGS[spec.config], (), spec.seed,
        ENVELOPE_CHECKS if uses_envelope(spec.config) else (), **dict(spec.overrides))


@dataclass(frozen=True, slots=True)
class EpisodeSpec:
    """What one episode runs: a configuration on a route with a fault mode and a seed."""

    config: str = "DS"
    fault: str = "none"
    seed: int = 0
    route: str | Route = "track1"  # a built-in track, random-SEED, a .json file, a Route
    monitors: tuple[str, ...] = ("occlusion", "blur")
    max_segment_s: float = 120.0
    start_weather: tuple[float, float, float] | None = None
    overrides: tuple[tuple[str, Any], ...] = ()  # config overrides, e.g. (("reward", {...}),)
    permanent_at_s: float | None = None  # permanent mode: the onset (None: random)


@dataclass(slots=True)
class EpisodeResult:
    config: str
    route: str
    fault: str
    seed: int
    completed: bool = False
    collision: bool = False
    collided_with: str = ""
    last_controller: str = ""  # in charge at the last step (for a crash: at the collision)
    crash_segment: str = ""  # the family of the segment a crash happened in
    timeout: bool = False
    travel_time_s: float = 0.0
    distance_m: float = 0.0
    route_length_m: float = 0.0
    route_completion: float = 0.0
    mean_speed_mps: float = 0.0
    infraction_score: float = 0.0
    forward_switches: int = 0
    reverse_switches: int = 0
    performant_share: float = 0.0
    time_learned_s: float = 0.0
    time_idm_s: float = 0.0
    cold_handovers: int = 0
    envelope_switches: int = 0  # forward switches the kinematic envelope caused
    envelope_steps: int = 0  # steps on which an envelope check was CRITICAL
    brake_steps: int = 0  # steps the proper response braked the ego
    # the first forward switch (the first step that drives otherwise than the learned policy
    # alone would): when [s] (-1: none) and why
    first_forward_s: float = -1.0
    first_forward_reason: str = ""
    planner_decisions: int = 0
    planner_ms_mean: float = 0.0
    planner_ms_p99: float = 0.0
    planner_iterations_mean: float = 0.0
    faults: int = 0
    detection_delays_frames: list[int] = field(default_factory=list)
    missed_faults: int = 0
    false_alarm_frames: int = 0
    nominal_frames: int = 0
    steps: int = 0
    wall_s: float = 0.0
    steps_per_s: float = 0.0
    segment_speeds_mps: list[float] = field(default_factory=list)
    segment_families: list[str] = field(default_factory=list)

    def row(self) -> dict[str, Any]:
        d = asdict(self)
        d["detection_delays_frames"] = ";".join(str(x) for x in self.detection_delays_frames)
        d["segment_speeds_mps"] = ";".join(f"{x:.3f}" for x in self.segment_speeds_mps)
        d["segment_families"] = ";".join(self.segment_families)
        return d


@dataclass(frozen=True, slots=True)
class Pending:
    """A step sensed and waiting for its decision: what the control stage works on."""

    k: int  # the segment's index
    seg: SegmentSpec
    world: SegmentWorld
    weather: Weather
    image: np.ndarray | None  # None: the camera dropped the frame
    run: _Run
    res: EpisodeResult
    t: float


@dataclass(slots=True)
class Frame:
    """What a step leaves for an observer (the demo's animation, tests)."""

    t_s: float
    segment: int
    world: SegmentWorld
    image: np.ndarray | None
    decision: Decision
    verdicts: dict[str, Assessment]
    weather: Weather
    faults: tuple[str, ...]


class SimModels:
    """The model files an episode needs, loaded once per process (the surrogate and the
    generative models only when a configuration needs them)."""

    __slots__ = ("_generative", "_surrogate", "models_dir", "policy")

    def __init__(self, models_dir: str | Path | None = None) -> None:
        self.models_dir = models_dir
        self.policy = LearnedPolicy(models_dir)
        self._surrogate: Any = None
        self._generative: Any = None

    @property
    def surrogate(self) -> Any:
        # what the arbiter's own surrogate assembly should do once it passes the schema on
        # (OnnxSurrogate.load with the config's model set and the arbiter's schema)
        if self._surrogate is None:
            from rta_sdk._surrogate.onnx import OnnxSurrogate

            self._surrogate = OnnxSurrogate.load(
                self.models_dir,
                model_set="highway",
                schema=highway_schema(),
                controllers=[PERFORMANT, SAFE],
                roles=["performant", "safety"],
            )
        return self._surrogate

    @property
    def generative(self) -> Any:
        if self._generative is None:
            from rta_sdk._planning.generative import load_generative

            self._generative = load_generative(self.models_dir, "highway")
        return self._generative

    def ood_detector(self) -> Any:
        from rta_sdk._monitors.ood import OodDetector

        return OodDetector(self.models_dir, component=CAMERA_FAILED, model_set="highway")


_MODELS: dict[str, SimModels] = {}


def models_for(models_dir: str | Path | None = None) -> SimModels:
    key = str(models_dir)
    if key not in _MODELS:
        _MODELS[key] = SimModels(models_dir)
    return _MODELS[key]


def segment_lengths(route: Route) -> list[float]:
    """The length the ego drives on each segment [m] (the planner's route ahead)."""
    return [family(spec.family).segment_length(spec) for spec in route.segments]


def route_config(route: Route) -> list[RouteSegment]:
    out = []
    for spec, length in zip(route.segments, segment_lengths(route)):
        labels = dict(family(spec.family).labels(spec))
        labels["traffic_density"] = float(spec.density)
        out.append(RouteSegment(length, labels))
    return out


HOST_BUDGET_BELOW_MS = 60_000.0  # planning.budget_ms below this: the search is on host time


class _TimedPlanner:
    """The planner as the arbiter sees it, with the host time of its ``think`` calls summed
    per decision (``reset`` starts one): the planner's cost in the loop, whichever clock the
    search itself runs on."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.decision_ms = 0.0

    def reset(self, root: Any, candidates: Any) -> None:
        self.decision_ms = 0.0
        self.inner.reset(root, candidates)

    def think(self, budget_ms: float) -> Any:
        t0 = time.perf_counter()
        try:
            return self.inner.think(budget_ms)
        finally:
            self.decision_ms += (time.perf_counter() - t0) * 1e3

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


@dataclass(slots=True)
class _Run:
    """What one run of an episode carries from step to step."""

    wall0: float
    t: float = 0.0
    last_frame_t: float = -math.inf
    verdicts: dict[str, Assessment] = field(default_factory=dict)
    classes: dict[str, FaultClass] = field(default_factory=dict)
    learned_steps: int = 0
    onsets: dict[int, float] = field(default_factory=dict)  # id(fault) -> onset, until detected
    detected: set[int] = field(default_factory=set)
    seen_faults: set[int] = field(default_factory=set)


class Episode:
    """One closed-loop drive; :meth:`run` returns its result row."""

    def __init__(self, spec: EpisodeSpec, models: SimModels | None = None,
                 record_frames: bool = False) -> None:
        if spec.config not in CONFIGS:
            raise ValueError(f"config {spec.config!r}; allowed: {list(CONFIGS)}")
        bad = [m for m in spec.monitors if m not in IMAGE_MONITORS]
        if bad:
            raise ValueError(f"monitors {bad}; allowed: {list(IMAGE_MONITORS)}")
        self.spec = spec
        self.models = models or models_for(None)
        self.route = spec.route if isinstance(spec.route, Route) else route_named(spec.route)
        self.schema = highway_schema()
        self.record_frames = record_frames
        segs = route_config(self.route)
        data = episode_config_mapping(spec)
        cfg = config_from_mapping(data, self.schema)
        import dataclasses

        self.config: RtaConfig = dataclasses.replace(cfg, route=segs)
        self.clock = ManualClock()
        self.timed_planner: _TimedPlanner | None = None
        self.arbiter = self._make_arbiter()
        mons: dict[str, Any] = {}
        if "occlusion" in spec.monitors:
            mons["occlusion"] = OcclusionMonitor(component=CAMERA_FAILED)
        if "blur" in spec.monitors:
            mons["blur"] = BlurMonitor(BLUR_THRESHOLD, component=CAMERA_FAILED,
                                       warning_factor=1.25)
        if "ood" in spec.monitors:
            mons["ood"] = self.models.ood_detector()
        self.bank = MonitorBank(mons, permanent_after_s=5.0)
        self.camera = Camera()
        seed = spec.seed
        w0 = Weather(*spec.start_weather) if spec.start_weather else random_weather(
            np.random.default_rng([seed, 5]))
        self.weather = WeatherProcess(w0, (seed, 2))
        self.faults = FaultSchedule(spec.fault, np.random.default_rng([seed, 3]),
                                    permanent_at_s=spec.permanent_at_s)
        self.cam_rng = np.random.default_rng([seed, 4])
        self.safety = RuleDriver(SAFETY, DT_S)
        self.policy = self.models.policy
        self.frames: list[Frame] = []
        # the image monitors' alarms (CRITICAL spells) and the time spent without one, by
        # conditions: what the planner's monitor-change model is fitted to
        self.alarms: list[tuple[float, float, int, tuple[float, float, float]]] = []
        self.quiet_s: dict[tuple[int, float, float, float], float] = {}
        self._alarm_on: tuple[float, int, Weather] | None = None
        self._planner_ms: list[float] = []
        self._planner_iters: list[int] = []
        self._last_advice: Any = None
        self._in_charge = ""  # who drove the last step (the policy proposes while it does)
        self._proposal: Command | None = None

    def _make_arbiter(self) -> Arbiter | None:
        """The in-process arbiter (None where the decisions come from elsewhere)."""
        fixed = self.config.strategy in ("performant-only", "safety-only")
        surrogate = None if fixed else self.models.surrogate
        planner = None
        if self.config.strategy in ("dynamic-simplex", "d-nonmyopic", "nd-nonmyopic"):
            from rta_sdk._planning.ds_planner import DynamicSimplexPlanner

            # The testbed's default budget is an iteration count, searched on simulation
            # time: the decisions are a function of the episode's arguments (searched on the
            # host's clock, re-runs of an episode on a loaded host did not always make the
            # same decisions: results/closed-loop). A budget below the default is host time (the
            # planner study's 1-20 ms): then the search runs on the host's clock.
            host = self.config.planning.budget_ms < HOST_BUDGET_BELOW_MS
            self.timed_planner = _TimedPlanner(DynamicSimplexPlanner(
                self.config, self.schema, self.models.surrogate,
                generative=self.models.generative, clock=SYSTEM_CLOCK if host else self.clock))
            planner = self.timed_planner
        return Arbiter(self.config, schema=self.schema, surrogate=surrogate,
                       planner=planner, clock=self.clock)

    # -- the loop ---------------------------------------------------------------------
    def run(self, on_step: Callable[[Frame], None] | None = None) -> EpisodeResult:
        """The episode: each segment's world is built where the last one ended and driven
        step by step (:meth:`_drive_segment`: :meth:`_sense`, :meth:`_observe`, the
        arbiter and the controller in charge, the world's step); :meth:`_finish` turns what
        happened into the result."""
        steps = self.steps(on_step)
        try:
            p = next(steps)
            while True:
                obs = self._observe(p.k, p.seg, p.world, p.weather, p.image, p.run)
                p = steps.send(self._control(obs, p.world, p.image, p.t, p.res))
        except StopIteration as done:
            result: EpisodeResult = done.value
            return result

    def steps(self, on_step: Callable[[Frame], None] | None = None
              ) -> Generator[Pending, tuple[Decision | None, Command], EpisodeResult]:
        """The episode as a generator, for a loop that is driven from outside (the
        Gymnasium environment, :mod:`.gym_env`): it yields each step's :class:`Pending`
        (sensed, not yet decided) and takes the step's decision (None where it is made
        elsewhere) and command; it returns the result. :meth:`run` drives it with the
        episode's own arbiter."""
        spec = self.spec
        res = EpisodeResult(spec.config, self.route.name, spec.fault, spec.seed)
        res.route_length_m = float(sum(s.length_m for s in self.config.route))
        self.faults.plan(res.route_length_m / 15.0)
        self.policy.reset()
        self.safety.reset()
        run = _Run(wall0=time.perf_counter())
        self._planner_ms, self._planner_iters, self._last_advice = [], [], None
        self._in_charge, self._proposal = "", None
        speed = None
        for k, seg in enumerate(self.route.segments):
            world = family(seg.family).build(
                seg, np.random.default_rng([spec.seed, k, 1]), speed
            )
            res.segment_families.append(seg.family)
            seg_t0 = run.t
            if k == 0:
                self._prime(world)
            yield from self._drive_segment(k, seg, world, run, res, on_step)
            res.distance_m += world.progress_m
            dur = max(run.t - seg_t0, 1e-9)
            res.segment_speeds_mps.append(world.progress_m / dur)
            speed = float(world.ego.speed)
            if res.collision:
                res.collided_with = _collided_with(world)
                res.crash_segment = seg.family
                break
            if res.timeout:
                break
        self._finish(run, res)
        return res

    def _drive_segment(self, k: int, seg: SegmentSpec, world: SegmentWorld, run: _Run,
                       res: EpisodeResult, on_step: Callable[[Frame], None] | None
                       ) -> Generator[Pending, tuple[Decision | None, Command], None]:
        while not world.done:
            if world.time_s > self.spec.max_segment_s:
                res.timeout = True
                return
            t = run.t
            w = self.weather.at(t)
            self.faults.step(t, DT_S, int(world.labels["road_type"]), w)
            active = self.faults.active(t)
            image = self._sense(world, w, active, run, res)
            d, cmd = yield Pending(k, seg, world, w, image, run, res, t)
            if d is not None:
                if d.controller == PERFORMANT:
                    run.learned_steps += 1
                res.last_controller = d.controller
            world.ego.apply(cmd.accel_mps2, cmd.lane_change)
            world.step(DT_S)
            run.t = t = t + DT_S
            res.steps += 1
            if d is not None and (on_step is not None or self.record_frames):
                fr = Frame(t, k, world, image, d, dict(run.verdicts), w,
                           tuple(f.kind for f in active))
                if on_step is not None:
                    on_step(fr)
                if self.record_frames:
                    self.frames.append(fr)
            if world.ego.crashed:
                res.collision = True
                return

    def _sense(self, world: SegmentWorld, w: Weather, active: Sequence[Any], run: _Run,
               res: EpisodeResult) -> np.ndarray | None:
        """The camera frame (None while the camera drops out) and the monitor bank's verdicts
        on it; the faults' onsets and detections, and false alarms on nominal frames."""
        t = run.t
        for f in active:
            if id(f) not in run.seen_faults and f.kind != "dropout":
                run.seen_faults.add(id(f))
                run.onsets[id(f)] = t
                res.faults += 1
        if self.faults.dropped(t):
            return None
        image = self.camera.frame(
            world.road, world.ego, w, self.weather.sun_ahead(world.ego.heading),
            self.cam_rng, lens=lambda im, _t=t: self.faults.lens(im, _t, DT_S))
        run.last_frame_t = t
        if self.bank.names:
            out = self.bank.assess({n: image for n in self.bank.names}, t)
            run.verdicts, run.classes = out.assessments, out.fault_class
        critical = any(a.verdict is Verdict.CRITICAL for a in run.verdicts.values())
        self._log_alarm(t, critical, int(world.labels["road_type"]), w)
        degraded = [f for f in active if f.kind != "dropout"]
        if degraded:
            for f in degraded:
                if critical and id(f) in run.onsets and id(f) not in run.detected:
                    run.detected.add(id(f))
                    res.detection_delays_frames.append(
                        round((t - run.onsets.pop(id(f))) / DT_S))
        else:
            res.nominal_frames += 1
            res.false_alarm_frames += int(critical)
        return image

    def observe_with(self, p: Pending, lane_change: int) -> Observation:
        """The arbiter's observation of a pending step, with the performant controller's
        proposed lane change given (a loop driven from outside: :mod:`.gym_env`)."""
        return self._observe(p.k, p.seg, p.world, p.weather, p.image, p.run, lane_change)

    def _observe(self, k: int, seg: SegmentSpec, world: SegmentWorld, w: Weather,
                 image: np.ndarray | None, run: _Run, lane_change: int | None = None
                 ) -> Observation:
        """The arbiter's observation of this step (the clock set to its time); the
        envelope sees the policy's proposed lane change (:meth:`_propose`, or
        ``lane_change`` where given)."""
        t = run.t
        failed = any(c is FaultClass.PERMANENT for c in run.classes.values())
        feats = dict(world.labels)
        feats["traffic_density"] = float(seg.density)
        feats.update(w.as_features())
        feats[CAMERA_FAILED] = 1.0 if failed else 0.0
        self.clock.set_ns(round(t * 1e9))
        if self.config.envelope.checks:
            lc = self._propose(world, image, t) if lane_change is None else lane_change
            ego, objects = scene_kinematics(world, lc)
        else:
            ego, objects = None, None
        age_ms = (t - run.last_frame_t) * 1000.0 if math.isfinite(run.last_frame_t) else 1e9
        return Observation(
            round(t, 6),
            max(float(world.ego.speed), 0.0),
            feats,
            dict(run.verdicts),
            {"camera": age_ms},
            segment=k,
            segment_remaining_m=world.remaining_m,
            ego=ego,
            objects=objects,
        )

    def _finish(self, run: _Run, res: EpisodeResult) -> None:
        t = run.t
        self._log_alarm(t, False, -1, self.weather.current, final=True)
        res.missed_faults = len(run.onsets)
        res.completed = not (res.collision or res.timeout)
        res.travel_time_s = round(t, 2)
        res.route_completion = min(res.distance_m / max(res.route_length_m, 1e-9), 1.0)
        res.mean_speed_mps = res.distance_m / max(t, 1e-9)
        col_v = 0.0 if res.collision and res.collided_with == "vehicle" else 1.0
        col_o = 0.0 if res.collision and res.collided_with == "object" else 1.0
        res.infraction_score = 0.5 * res.route_completion + 0.25 * col_v + 0.25 * col_o
        res.forward_switches, res.reverse_switches = self._switches()
        learned = run.learned_steps
        res.performant_share = learned / max(res.steps, 1)
        res.time_learned_s = round(learned * DT_S, 2)
        res.time_idm_s = round((res.steps - learned) * DT_S, 2)
        planner_ms = self._planner_ms
        res.planner_decisions = len(planner_ms)
        if planner_ms:
            res.planner_ms_mean = float(np.mean(planner_ms))
            res.planner_ms_p99 = float(np.percentile(planner_ms, 99))
            res.planner_iterations_mean = float(np.mean(self._planner_iters))
        res.wall_s = time.perf_counter() - run.wall0
        res.steps_per_s = res.steps / max(res.wall_s, 1e-9)

    def _log_alarm(self, t: float, critical: bool, rt: int, w: Weather, final: bool = False
                   ) -> None:
        on = self._alarm_on
        if on is not None and (not critical or final):
            t0, rt0, w0 = on
            self.alarms.append((t0, t - t0, rt0, w0.values()))
            self._alarm_on = None
        elif on is None and critical and not final:
            self._alarm_on = (t, rt, w)
        if not critical and not final:
            key = (rt, *w.values())
            self.quiet_s[key] = self.quiet_s.get(key, 0.0) + DT_S

    # -- the parts a deployment over the wire replaces (serve.WireEpisode) ----------------
    def _control(self, obs: Observation, world: SegmentWorld, image: np.ndarray | None,
                 t: float, res: EpisodeResult) -> tuple[Decision, Command]:
        """One decision and the command of the controller in charge."""
        d = self._arbiter().step(obs)
        note_decision(res, d)
        if d.planner is not None and d.planner.done and d.planner is not self._last_advice:
            self._last_advice = d.planner
            tp = self.timed_planner
            self._planner_ms.append(tp.decision_ms if tp is not None else d.planner.elapsed_ms)
            self._planner_iters.append(d.planner.iterations)
        return d, self._drive(world, d, image, t, res)

    def _prime_command(self, world: SegmentWorld, image: np.ndarray) -> Command:
        """A step before t = 0: the policy sees the frame, the safety controller drives."""
        self.policy.history.push(image)
        return self.safety.command(world)

    def _switches(self) -> tuple[int, int]:
        a = self._arbiter()
        return a.forward_switches, a.reverse_switches

    def _arbiter(self) -> Arbiter:
        if self.arbiter is None:
            raise RuntimeError("this episode has no in-process arbiter")
        return self.arbiter

    def _prime(self, world: SegmentWorld) -> None:
        """The car was already driving: four frames (0.4 s) on the safety controller before
        t = 0, so that the policy starts with its history full, as at any other moment."""
        w = self.weather.at(0.0)
        for _ in range(4):
            img = self.camera.frame(world.road, world.ego, w,
                                    self.weather.sun_ahead(world.ego.heading), self.cam_rng)
            c = self._prime_command(world, img)
            if c.abort_lane_change:
                world.ego.target_lane_index = world.ego.lane_index
            world.ego.apply(c.accel_mps2, c.lane_change)
            world.step(DT_S)
        world.time_s = 0.0

    def _propose(self, world: SegmentWorld, image: np.ndarray | None, t: float) -> int:
        """The learned policy's lane change at this step, asked before the decision while
        it is in charge: the envelope checks the lane the ego is about to change to, not only
        one it has begun to (highway-env's cars turn into the next lane within 0.1 s). The
        command is kept and driven if the policy stays in charge."""
        self._proposal = None
        ego = world.ego
        if self._in_charge != PERFORMANT or ego.lane_index != ego.target_lane_index:
            return 0
        self.policy.history.push(image)
        self._proposal = self.policy.command(world, t)
        return self._proposal.lane_change

    def _drive(self, world: SegmentWorld, d: Decision, image: np.ndarray | None, t: float,
               res: EpisodeResult) -> Command:
        self._in_charge = d.controller
        runs_policy = d.controller == PERFORMANT or d.shadow == PERFORMANT
        if runs_policy:
            if d.controller == PERFORMANT and d.switched and not self.policy.history.ready:
                res.cold_handovers += 1
            if self._proposal is not None:  # asked before the decision (_propose)
                pcmd = self._proposal
            else:
                self.policy.history.push(image)
                pcmd = self.policy.command(world, t)
        else:
            self.policy.reset()
        if d.controller == PERFORMANT:
            return pcmd
        cmd = self.safety.command(world)
        return self._apply_action(world, cmd, d.control_action, res, self.safety.last_stop_m)

    @staticmethod
    def _apply_action(world: SegmentWorld, cmd: Command, act: ControlAction | None,
                      res: EpisodeResult | None = None, stop_m: float = math.inf) -> Command:
        """The safety controller's command with the decision's control action: slow to the
        speed cap at the requested deceleration; brake at least ``brake_mps2`` (the
        envelope's proper response, down to a standstill) unless the controller is already
        stopping for a junction within ``stop_m`` [m] at a deceleration it can brake (its
        own stop is the response: a hard stop short of its stop line leaves the car
        standing in the way); give up a lane change."""
        if act is None:
            return cmd
        a, lc = cmd.accel_mps2, cmd.lane_change
        speed = float(world.ego.speed)
        if act.speed_cap_mps is not None and speed > float(act.speed_cap_mps):
            a = min(a, -float(act.decel_request_mps2 or 1.0))
        if (act.brake_mps2 is not None and speed > 0.0
                and not stopping_for_junction(speed, stop_m)):
            a = min(a, max(-float(act.brake_mps2), -speed / DT_S))
            if res is not None:
                res.brake_steps += 1
        if act.hold_lane:
            lc = 0
            ego = world.ego
            if ego.target_lane_index[:2] == ego.lane_index[:2]:  # a lane change, not the road
                ego.target_lane_index = ego.lane_index
        return Command(a, lc)


def note_decision(res: EpisodeResult, d: Decision) -> None:
    """The envelope's counts and the first forward switch, from one decision."""
    if d.reason is Reason.CHECK_FAILED:
        res.envelope_steps += 1
        if d.switched:
            res.envelope_switches += 1
    if d.switched and d.switch_kind is SwitchKind.FORWARD and res.first_forward_s < 0:
        res.first_forward_s = round(d.t_s, 2)
        res.first_forward_reason = d.reason.value


def _collided_with(world: SegmentWorld) -> str:
    ego = world.ego
    for o in world.road.objects:
        if getattr(o, "hit", False) or np.linalg.norm(o.position - ego.position) < 6.0:
            return "object"
    return "vehicle"


def run_episode(config: str = "DS", seed: int = 0, fault: str = "none",
                route: str = "track1", models_dir: str | Path | None = None,
                **kwargs: Any) -> dict[str, Any]:
    """Run one episode and return its result row (a flat dict, CSV-ready).

    ``config``: one of :data:`CONFIGS`; ``fault``: none, permanent, intermittent, blur or
    dropout; ``route``: a built-in track, ``random-SEED`` or a route file. Same arguments,
    same row (apart from the host-clock fields, :data:`HOST_COLUMNS`).
    """
    spec = EpisodeSpec(config=config, fault=fault, seed=seed, route=route, **kwargs)
    return Episode(spec, models_for(models_dir)).run().row()
