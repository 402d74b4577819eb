"""Dynamic Simplex around any Gymnasium environment and agent (extra ``gym``).

:class:`DynamicSimplexWrapper` is a ``gymnasium.Wrapper`` that runs the SDK's arbiter
between an agent (the performant controller) and its environment, with a safety controller
that takes over while the arbiter says so (docs/gym.md)::

    from rta_sdk.integrations.gym import DynamicSimplexWrapper

    env = DynamicSimplexWrapper(gymnasium.make("CartPole-v1"), safety=lqr,
                                adapter=to_observation, config=cfg, dt_s=0.02)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(agent(obs))
    info["rta"]["controller"]   # who drove this step, and why: info["rta"]["reason"]

- :class:`DynamicSimplexWrapper`: the wrapper, in *shield* mode (the agent's action is
  the performant controller's) or *pair* mode (both controllers given; the wrapper drives);
- :class:`StepContext`: what the adapter sees at one step;
- :class:`EpisodeTotals`: switches, time under each controller and faults of an episode.
"""

from __future__ import annotations

from .wrapper import DynamicSimplexWrapper, EpisodeTotals, StepContext

__all__ = ["DynamicSimplexWrapper", "EpisodeTotals", "StepContext"]
