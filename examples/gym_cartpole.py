"""Dynamic Simplex around an agent outside driving: Gymnasium's CartPole (docs/gym.md).

The performant controller is an agent that knows nothing of the pole (here: random
actions, the worst learner there is; pass any ``(observation, info) -> action``); the safety
controller is a linear state feedback that keeps the pole up. The arbiter takes the cart
from the agent when the state nears the edge of where the fallback is known to recover
(``zone`` 1: the angle 0.1 s ahead beyond 0.05 rad, or the cart beyond 1.5 m), and hands it
back once the state is well inside again (``zone`` 0), after a short warm-up in shadow.

How "known to recover" was found (measured, not proved): the fallback alone balanced the
pole for all 500 steps of seeds 0-199, and took over from a random agent at every zone
crossing of seeds 0-199 without the pole falling once (``tests/test_gym.py``).

    python examples/gym_cartpole.py             # 20 episodes: the agent alone, then wrapped
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np

from rta_sdk import Feature, FeatureKind, FeatureSchema, Observation, Scores
from rta_sdk.integrations.gym import DynamicSimplexWrapper, StepContext

DT_S = 0.02  # CartPole's control period (env.unwrapped.tau)
GAINS = np.array([0.05, 0.2, 1.0, 0.3])  # on (x, x_dot, angle, angle_dot)

SCHEMA = FeatureSchema([
    Feature("zone", FeatureKind.STRUCTURAL, 0, 2, integer=True,
            description="0: well inside the fallback's recoverable set, 1: near its edge, "
                        "2: outside"),
])

CONFIG: dict[str, Any] = {
    "strategy": "greedy-simplex",  # myopic both ways: no generative models to fit
    "controllers": [{"id": "agent", "role": "performant"},
                    {"id": "fallback", "role": "safety"}],
    "switching": {"forbid": [], "warmup_s": 0.1, "handover_speed_mps": 10.0},
    "events": {"redecide_s": 1.0},
}


def zone(obs: np.ndarray) -> int:
    """Where the state is: the angle looked 0.1 s ahead (``angle + 0.1 * angle_dot``) and
    the cart's position."""
    x, _, angle, angle_dot = (float(v) for v in obs)
    ahead = abs(angle + 0.1 * angle_dot)
    if ahead < 0.05 and abs(x) < 1.5:
        return 0
    if ahead < 0.10 and abs(x) < 2.0:
        return 1
    return 2


def fallback(obs: np.ndarray, info: Mapping[str, Any]) -> int:
    """The safety controller: push towards where the pole falls, damped by the cart."""
    return int(float(np.dot(GAINS, obs)) > 0.0)


class ZoneScores:
    """The surrogate: the agent is fast but unsafe near the edge; the fallback is safe.
    (A model fitted by ``rta train`` takes this place for a real agent: docs/gym.md.)"""

    n_controllers = 2
    digest = "cartpole-zones-v1"
    _AGENT = (Scores(1.0, 0.0), Scores(1.0, 0.6), Scores(1.0, 1.0))
    _FALLBACK = Scores(0.6, 0.0)

    def score(self, features: Mapping[str, float]) -> tuple[Scores, ...]:
        return self._AGENT[int(features["zone"])], self._FALLBACK


def adapter(ctx: StepContext) -> Observation:
    """The environment's observation as the arbiter's."""
    obs = ctx.observation
    return Observation(ctx.t_s, abs(float(obs[1])), {"zone": zone(obs)})


def wrap(env: gymnasium.Env[Any, Any], **kwargs: Any) -> DynamicSimplexWrapper:
    return DynamicSimplexWrapper(env, safety=fallback, adapter=adapter, config=CONFIG,
                                 schema=SCHEMA, surrogate=ZoneScores(), dt_s=DT_S, **kwargs)


def random_agent(seed: int) -> Any:
    rng = np.random.default_rng(seed)
    return lambda obs, info=None: int(rng.integers(2))


def episode(env: gymnasium.Env[Any, Any], agent: Any, seed: int) -> dict[str, Any]:
    obs, info = env.reset(seed=seed)
    steps, done = 0, False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent(obs, info))
        steps += 1
        done = terminated or truncated
    out: dict[str, Any] = {"steps": steps, "fell": bool(terminated)}
    if "rta" in info:
        out.update(info["rta"]["episode"])
    return out


def main(episodes: int = 20) -> dict[str, Any]:
    bare = [episode(gymnasium.make("CartPole-v1"), random_agent(s), s) for s in range(episodes)]
    env = wrap(gymnasium.make("CartPole-v1"))
    wrapped = [episode(env, random_agent(s), s) for s in range(episodes)]
    env.close()
    agent_share = np.mean([w["steps_by_controller"].get("agent", 0) / w["steps"]
                           for w in wrapped])
    out = {
        "agent_alone_fell": sum(b["fell"] for b in bare),
        "agent_alone_mean_steps": float(np.mean([b["steps"] for b in bare])),
        "wrapped_fell": sum(w["fell"] for w in wrapped),
        "wrapped_mean_steps": float(np.mean([w["steps"] for w in wrapped])),
        "agent_share": float(agent_share),
        "switches_per_episode": float(np.mean([w["forward_switches"] + w["reverse_switches"]
                                               for w in wrapped])),
    }
    print(f"agent alone: fell in {out['agent_alone_fell']}/{episodes} episodes "
          f"(mean {out['agent_alone_mean_steps']:.0f} steps)")
    print(f"with Dynamic Simplex: fell in {out['wrapped_fell']}/{episodes} "
          f"(mean {out['wrapped_mean_steps']:.0f} steps); the agent drove "
          f"{100 * agent_share:.0f} % of the time, {out['switches_per_episode']:.1f} "
          f"switches per episode")
    return out


if __name__ == "__main__":
    main()
