"""The closed-loop testbed as a Gymnasium environment, and its controllers for the wrapper.

:class:`TestbedEnv` is one testbed episode (:class:`~.testbed.Episode`: a route, the
weather, the camera with its faults, the image monitors, highway-env's traffic) with the
decision taken outside: ``step(action)`` drives the ego with ``{"accel": [m/s^2],
"lane_change": -1 | 0 | 1}``. Its observation is the camera frame (``image``; zeros and
``delivered = 0`` while the camera drops out) and the ego's speed; the arbiter's
observation of a step (labels, weather, monitor verdicts, input ages, the envelope's
kinematics) is :func:`testbed_adapter`'s, from the environment's state.

:func:`make_testbed_wrapper` puts :class:`rta_sdk.integrations.gym.DynamicSimplexWrapper`
around it with the testbed's learned ONNX policy and IDM as the controllers, in pair mode
and with the testbed's configuration: the same seed gives the same episode as
``rta sim run`` (``tests/test_gym_testbed.py``; docs/gym.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from rta_sdk import ControlAction, ManualClock, Observation
from rta_sdk.integrations.gym import DynamicSimplexWrapper, StepContext

from .camera import CameraConfig
from .drivers import Command
from .testbed import (
    DT_S,
    Episode,
    EpisodeResult,
    EpisodeSpec,
    Pending,
    SimModels,
    models_for,
)

MAX_ACCEL = 20.0  # |accel| [m/s^2] the action space admits (the controllers stay within)


def command_action(cmd: Command) -> dict[str, Any]:
    """A testbed command as the environment's action."""
    return {"accel": np.array([cmd.accel_mps2], dtype=np.float64),
            "lane_change": int(cmd.lane_change)}


def action_command(action: Mapping[str, Any]) -> Command:
    return Command(float(np.asarray(action["accel"]).reshape(-1)[0]),
                   int(action["lane_change"]))


class _EnvEpisode(Episode):
    """An episode whose decisions are taken outside (no arbiter of its own)."""

    def _make_arbiter(self) -> None:
        return None

    def _propose(self, world: Any, image: np.ndarray | None, t: float) -> int:
        return 0  # the wrapper asks the performant controller itself

    def _switches(self) -> tuple[int, int]:
        return 0, 0  # known to the wrapper: info["rta"]["episode"]


class TestbedEnv(gymnasium.Env[dict[str, Any], dict[str, Any]]):
    """One testbed episode per ``reset(seed=...)`` (module docstring).

    ``config``: the testbed configuration whose observation the arbiter gets (it decides
    whether the envelope's kinematics are reported: :data:`~.testbed.CONFIGS`); ``fault``,
    ``route``, ``monitors``, ``max_segment_s`` as in :class:`~.testbed.EpisodeSpec`.
    ``terminated``: a collision or the end of the route; ``truncated``: a segment's timeout.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012  (Env's)

    def __init__(self, config: str = "DS", fault: str = "none", route: str = "track1",
                 monitors: tuple[str, ...] = ("occlusion", "blur"),
                 max_segment_s: float = 120.0, models_dir: str | Path | None = None,
                 render_mode: str | None = None) -> None:
        self.spec_args = {"config": config, "fault": fault, "route": route,
                          "monitors": tuple(monitors), "max_segment_s": max_segment_s}
        EpisodeSpec(**self.spec_args)  # type: ignore[arg-type]  # checked now, not at reset
        self.models: SimModels = models_for(models_dir)
        self.render_mode = render_mode
        self.dt = DT_S
        px = CameraConfig().size_px
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 255, (px, px, 3), dtype=np.uint8),
            "delivered": spaces.Discrete(2),
            "speed_mps": spaces.Box(0.0, 100.0, (1,), dtype=np.float64),
        })
        self.action_space = spaces.Dict({
            "accel": spaces.Box(-MAX_ACCEL, MAX_ACCEL, (1,), dtype=np.float64),
            "lane_change": spaces.Discrete(3, start=-1),
        })
        self.episode: Episode | None = None
        self.pending: Pending | None = None
        self.result: EpisodeResult | None = None
        self._steps: Any = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is None:  # the testbed's episodes are named by their seed
            seed = int(self.np_random.integers(1 << 31))
        spec = EpisodeSpec(seed=int(seed), **self.spec_args)  # type: ignore[arg-type]
        self.episode = _EnvEpisode(spec, self.models)
        self.result = None
        self._steps = self.episode.steps()
        self.pending = next(self._steps)
        return self._obs(), {}

    def step(self, action: dict[str, Any]
             ) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if self.pending is None:
            raise RuntimeError("step() after the episode ended: call reset()")
        ego = self.pending.world.ego
        progress0 = float(self.pending.world.progress_m)
        try:
            self.pending = self._steps.send((None, action_command(action)))
        except StopIteration as done:
            self.pending, self.result = None, done.value
        res = self.result
        reward = 0.0 if res is None else (-1.0 if res.collision else 0.0)
        if self.pending is not None and self.pending.world.ego is ego:
            reward += (float(self.pending.world.progress_m) - progress0) / 100.0
        terminated = res is not None and not res.timeout
        truncated = res is not None and res.timeout
        info: dict[str, Any] = {}
        if res is not None:
            info["testbed"] = res.row()
        return self._obs(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        p = self.pending
        return None if p is None or p.image is None else p.image

    # -- what the adapter reads -------------------------------------------------------
    def arbiter_observation(self, lane_change: int = 0) -> Observation:
        """The arbiter's observation of the current step, with the performant
        controller's proposed lane change for the envelope (the testbed's own loop)."""
        p = self.pending
        ep = self.episode
        if p is None or ep is None:
            raise RuntimeError("no step pending: call reset()")
        return ep.observe_with(p, lane_change)

    def _obs(self) -> dict[str, Any]:
        px = CameraConfig().size_px
        p = self.pending
        if p is None or p.image is None:
            image, delivered = np.zeros((px, px, 3), dtype=np.uint8), 0
        else:
            image, delivered = p.image, 1
        speed = 0.0 if p is None else max(float(p.world.ego.speed), 0.0)
        return {"image": image, "delivered": delivered,
                "speed_mps": np.array([min(speed, 100.0)], dtype=np.float64)}


def _testbed(env: gymnasium.Env[Any, Any]) -> TestbedEnv:
    inner = env.unwrapped
    if not isinstance(inner, TestbedEnv):
        raise TypeError(f"expected a TestbedEnv, got {type(inner).__name__}")
    return inner


def testbed_adapter(ctx: StepContext) -> Observation:
    """The wrapper's adapter for :class:`TestbedEnv`: its arbiter observation, with the
    proposed lane change while no lane change is under way (as the testbed asks it)."""
    env = _testbed(ctx.env)
    lc = 0
    p = env.pending
    if ctx.proposed_action is not None and p is not None:
        ego = p.world.ego
        if ego.lane_index == ego.target_lane_index:
            lc = int(ctx.proposed_action["lane_change"])
    return env.arbiter_observation(lc)


class _TestbedController:
    """A controller of the testbed's, reading the pending step of the wrapped environment."""

    def __init__(self, env: gymnasium.Env[Any, Any]) -> None:
        self.env = env

    def _step(self) -> tuple[Pending, Episode]:
        env = _testbed(self.env)
        p, ep = env.pending, env.episode
        if p is None or ep is None:
            raise RuntimeError("no step pending: call reset()")
        return p, ep


class LearnedController(_TestbedController):
    """The testbed's learned ONNX policy as the wrapper's performant controller (it reads
    the frame and the scene from the environment, as the testbed's loop does)."""

    def __call__(self, obs: Any, info: Mapping[str, Any]) -> dict[str, Any]:
        p, ep = self._step()
        ep.policy.history.push(p.image)
        return command_action(ep.policy.command(p.world, p.t))

    def reset(self) -> None:
        env = _testbed(self.env)
        if env.episode is not None:
            env.episode.policy.reset()


class IdmController(_TestbedController):
    """The testbed's IDM and its rules as the wrapper's safety controller."""

    def __call__(self, obs: Any, info: Mapping[str, Any]) -> dict[str, Any]:
        p, ep = self._step()
        return command_action(ep.safety.command(p.world))

    def respond(self, action: Any, act: ControlAction, ctx: StepContext) -> dict[str, Any]:
        """The decision's control action on IDM's command, as the testbed applies it."""
        p, ep = self._step()
        cmd = Episode._apply_action(p.world, action_command(action), act, p.res,
                                    ep.safety.last_stop_m)
        return command_action(cmd)


def make_testbed_wrapper(config: str = "DS", fault: str = "none", route: str = "track1",
                         models_dir: str | Path | None = None, **env_kwargs: Any
                         ) -> DynamicSimplexWrapper:
    """The testbed's learned policy and IDM around :class:`TestbedEnv` with the testbed's
    arbiter configuration for ``config`` (module docstring). Reset it with the episode's
    seed: the planner's search is seeded with it, as in the testbed."""
    from rta_sdk._planning.ds_planner import DynamicSimplexPlanner


    env = TestbedEnv(config, fault, route, models_dir=models_dir, **env_kwargs)
    spec = EpisodeSpec(config=config, fault=fault, route=route)
    probe = _EnvEpisode(spec, env.models)  # the episode's own configuration and schema
    schema, cfg = probe.schema, probe.config
    fixed = cfg.strategy in ("performant-only", "safety-only")
    surrogate = None if fixed else env.models.surrogate
    clock = ManualClock()
    planner = None
    if cfg.strategy in ("dynamic-simplex", "d-nonmyopic", "nd-nonmyopic"):
        planner = DynamicSimplexPlanner(cfg, schema, env.models.surrogate,
                                        generative=env.models.generative, clock=clock)
    idm = IdmController(env)
    return DynamicSimplexWrapper(
        env, safety=idm, performant=LearnedController(env), adapter=testbed_adapter,
        config=cfg, schema=schema, surrogate=surrogate, planner=planner,
        on_control_action=idm.respond, clock=clock, dt_s=DT_S)


__all__ = ["IdmController", "LearnedController", "TestbedEnv", "make_testbed_wrapper",
           "testbed_adapter"]
