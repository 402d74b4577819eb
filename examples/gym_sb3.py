"""A Stable-Baselines3 agent as the performant controller (docs/gym.md).

PPO trained briefly on CartPole (``--steps``, default 10,000: about half a minute on one
core) is good most of the time and not always; the wrapper (examples/gym_cartpole.py's
fallback, zones and scores) keeps the pole up where it is not. Needs ``stable-baselines3``
(``pip install stable-baselines3``; torch comes with it, or from the ``train`` extra).

    python examples/gym_sb3.py [--steps 10000] [--episodes 20]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium
import numpy as np
from gym_cartpole import episode, wrap


def train(steps: int, seed: int = 0) -> Any:
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    model = PPO("MlpPolicy", gymnasium.make("CartPole-v1"), seed=seed, verbose=0, device="cpu")
    model.learn(total_timesteps=steps)
    return model


def main(steps: int = 10_000, episodes: int = 20) -> dict[str, Any]:
    t0 = time.perf_counter()
    model = train(steps)
    train_s = time.perf_counter() - t0

    def agent(obs: np.ndarray, info: Any = None) -> int:
        return int(model.predict(obs, deterministic=True)[0])

    bare = [episode(gymnasium.make("CartPole-v1"), agent, s) for s in range(episodes)]
    env = wrap(gymnasium.make("CartPole-v1"))
    wrapped = [episode(env, agent, s) for s in range(episodes)]
    env.close()
    out = {
        "train_s": train_s,
        "alone_fell": sum(b["fell"] for b in bare),
        "alone_mean_steps": float(np.mean([b["steps"] for b in bare])),
        "wrapped_fell": sum(w["fell"] for w in wrapped),
        "wrapped_mean_steps": float(np.mean([w["steps"] for w in wrapped])),
        "agent_share": float(np.mean([w["steps_by_controller"].get("agent", 0) / w["steps"]
                                      for w in wrapped])),
    }
    print(f"PPO, {steps} steps of training in {train_s:.0f} s")
    print(f"alone: fell in {out['alone_fell']}/{episodes} episodes "
          f"(mean {out['alone_mean_steps']:.0f} of 500 steps)")
    print(f"with Dynamic Simplex: fell in {out['wrapped_fell']}/{episodes} "
          f"(mean {out['wrapped_mean_steps']:.0f} steps); PPO drove "
          f"{100 * out['agent_share']:.0f} % of the time")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--episodes", type=int, default=20)
    a = ap.parse_args()
    main(a.steps, a.episodes)
