"""The Gymnasium wrapper (rta_sdk.integrations.gym): Gymnasium's own checker, reset and
seeding, vector environments, shield substitution, pair mode, hostile adapters and
controllers failing closed, records, and the CartPole example's claims.
"""

from __future__ import annotations

import json
import math
import runpy
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from rta_sdk import ConfigError, Observation  # noqa: E402
from rta_sdk.integrations.gym import DynamicSimplexWrapper, StepContext  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
import gym_cartpole as cp  # noqa: E402


class RecordActions(gymnasium.Wrapper):  # type: ignore[type-arg]
    """Below the wrapper: the actions the environment really got."""

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self.actions: list[Any] = []

    def step(self, action: Any) -> Any:
        self.actions.append(action)
        return self.env.step(action)


def cartpole(**kwargs: Any) -> DynamicSimplexWrapper:
    return cp.wrap(gymnasium.make("CartPole-v1"), **kwargs)


def run(env: Any, agent: Any, seed: int, steps: int = 10_000) -> list[dict[str, Any]]:
    obs, info = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(agent(obs, info))
        out.append({"obs": np.asarray(obs).tolist(), "reward": float(reward), **info["rta"]})
        if terminated or truncated:
            break
    return out


# -- Gymnasium's rules ----------------------------------------------------------------
def test_passes_gymnasiums_env_checker_in_both_modes() -> None:
    check_env(cartpole(), skip_render_check=True)
    check_env(cartpole(performant=cp.random_agent(0)), skip_render_check=True)


def test_same_seed_same_episode_and_reset_starts_the_arbiter_afresh() -> None:
    env = cartpole()
    a = run(env, cp.random_agent(3), seed=3)
    assert a[-1]["episode"]["forward_switches"] >= 1  # the episode did switch
    b = run(env, cp.random_agent(3), seed=3)  # after a whole episode: the same again
    assert a == b
    fresh = run(cartpole(), cp.random_agent(3), seed=3)
    assert fresh == a
    # the first decision of an episode is the arbiter's start, the totals start at zero
    assert a[0]["events"] == ["start"]
    assert not any("start" in r["events"] for r in a[1:])
    assert a[0]["episode"]["steps"] == 1


def test_reset_in_mid_episode_forgets_the_ladder_and_totals() -> None:
    env = cartpole()
    obs, info = env.reset(seed=1)
    assert info["rta"]["controller"] == "agent"
    agent = cp.random_agent(1)
    seen_fallback = False
    for _ in range(400):
        obs, _, _, _, info = env.step(agent(obs, info))
        if info["rta"]["controller"] == "fallback":
            seen_fallback = True
            break
    assert seen_fallback
    obs, info = env.reset(seed=2)
    assert info["rta"]["controller"] == "agent"
    assert info["rta"]["episode"]["steps"] == 0
    assert env.arbiter.active == "agent"


def test_one_arbiter_per_sub_environment_in_a_vector_env() -> None:
    venv = gymnasium.vector.SyncVectorEnv([lambda: cartpole() for _ in range(3)])
    obs, info = venv.reset(seed=[10, 11, 12])
    arbiters = {id(e.arbiter) for e in venv.envs}
    assert len(arbiters) == 3
    rng = np.random.default_rng(0)
    switched = np.zeros(3, dtype=bool)
    for _ in range(300):
        obs, _, _, _, info = venv.step(rng.integers(0, 2, size=3))
        assert obs.shape == (3, 4)
        assert set(info["rta"]["controller"]) <= {"agent", "fallback"}
        switched |= np.asarray(info["rta"]["switched"], dtype=bool)
    assert switched.all()
    # each sub-environment's totals are its own
    steps = [e.episode.steps for e in venv.envs]
    assert all(0 < s <= 300 for s in steps)
    venv.close()


@pytest.mark.slow
def test_works_in_an_async_vector_env() -> None:
    venv = gymnasium.vector.AsyncVectorEnv([lambda: cartpole() for _ in range(2)])
    venv.reset(seed=[0, 1])
    for _ in range(50):
        _, _, _, _, info = venv.step(np.array([0, 1]))
    assert "rta" in info and len(info["rta"]["controller"]) == 2
    venv.close()


# -- shield and pair modes --------------------------------------------------------------
def test_shield_substitutes_the_fallbacks_action_exactly_while_it_is_in_charge() -> None:
    inner = RecordActions(gymnasium.make("CartPole-v1"))
    env = cp.wrap(inner, substitution_penalty=0.25)
    agent_actions: list[int] = []
    obs, info = env.reset(seed=5)
    agent = cp.random_agent(5)
    rows = []
    for _ in range(500):
        a = agent(obs, info)
        agent_actions.append(a)
        before = np.array(obs)
        obs, reward, term, trunc, info = env.step(a)
        rows.append((before, info["rta"], reward))
        if term or trunc:
            break
    assert len(inner.actions) == len(rows)
    n_sub = 0
    for (before, rta, reward), got, want in zip(rows, inner.actions, agent_actions):
        if rta["controller"] == "agent":
            assert got == want and not rta["substituted"] and reward == 1.0
        else:
            n_sub += 1
            assert rta["substituted"]
            assert got == cp.fallback(before, {})
            assert reward == pytest.approx(0.75)
    assert n_sub > 0 and n_sub == env.episode.substitutions
    assert env.episode.steps_by_controller["fallback"] == n_sub


class CountingAgent:
    """A performant controller that counts its calls and resets."""

    def __init__(self) -> None:
        self.calls = 0
        self.resets = 0
        self.rng = np.random.default_rng(0)

    def __call__(self, obs: Any, info: Any) -> int:
        self.calls += 1
        return int(self.rng.integers(2))

    def reset(self) -> None:
        self.resets += 1


def test_pair_mode_asks_the_performant_while_it_drives_or_warms_up_and_resets_it() -> None:
    agent = CountingAgent()
    env = cartpole(performant=agent)
    env.reset(seed=7)
    resets0 = agent.resets
    running_steps = 0
    was_in_charge = False
    for _ in range(500):
        calls0 = agent.calls
        _, _, term, trunc, info = env.step(None)  # the action is the wrapper's
        rta = info["rta"]
        runs = rta["controller"] == "agent" or rta["shadow"] == "agent"
        # asked once: before the decision while in charge (for the envelope), else after
        # it where it drives or warms up in shadow
        assert agent.calls - calls0 == int(runs or was_in_charge), rta
        was_in_charge = rta["controller"] == "agent"
        running_steps += runs
        if term or trunc:
            break
    assert running_steps > 0
    assert agent.resets > resets0  # it stopped driving at least once and was reset
    assert env.episode.forward_switches >= agent.resets - resets0


def test_control_action_reaches_the_safety_controllers_action() -> None:
    seen: list[Any] = []

    def respond(action: Any, act: Any, ctx: StepContext) -> int:
        seen.append((act, ctx.step))
        return 1 - int(action)  # visible in the action the environment gets

    inner = RecordActions(gymnasium.make("CartPole-v1"))
    env = cp.wrap(inner, on_control_action=respond)
    rows = run(env, cp.random_agent(2), seed=2, steps=300)
    steps_with_action = {s for _, s in seen}
    assert seen and all(type(a).__name__ == "ControlAction" for a, _ in seen)
    for k in steps_with_action:
        assert rows[k]["controller"] == "fallback"
    assert len(inner.actions) == len(rows)


# -- failing closed -----------------------------------------------------------------------
HOSTILE_ADAPTERS = {
    "raises": lambda ctx: (_ for _ in ()).throw(RuntimeError("adapter bug")),
    "returns None": lambda ctx: None,
    "returns a string": lambda ctx: "not an observation",
    "NaN speed": lambda ctx: Observation(ctx.t_s, math.nan, {"zone": 0}),
    "unknown feature": lambda ctx: {"t_s": ctx.t_s, "speed_mps": 0.0, "features": {"x": 1}},
    "feature out of range": lambda ctx: Observation(ctx.t_s, 0.0, {"zone": 7}),
    "time backwards": lambda ctx: Observation(10.0 - ctx.t_s, 0.0, {"zone": 0}),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_ADAPTERS))
def test_a_hostile_adapter_fails_closed_to_the_fallbacks_action(name: str) -> None:
    inner = RecordActions(gymnasium.make("CartPole-v1"))
    env = DynamicSimplexWrapper(inner, safety=cp.fallback, adapter=HOSTILE_ADAPTERS[name],
                                config=cp.CONFIG, schema=cp.SCHEMA,
                                surrogate=cp.ZoneScores(), dt_s=cp.DT_S)
    obs, info = env.reset(seed=0)
    if name == "time backwards":  # the first time is accepted; every later one is earlier
        obs, _, _, _, info = env.step(0)
    for _ in range(5):
        before = np.array(obs)
        obs, _, _, _, info = env.step(0)  # the agent always pushes left
        rta = info["rta"]
        assert rta["fault"] and rta["controller"] == "fallback", rta
        assert rta["substituted"] and inner.actions[-1] == cp.fallback(before, {})
    assert sum(env.episode.faults.values()) == 5
    assert sum(env.arbiter.fault_counts.values()) >= 5


def test_an_adapter_that_calls_sys_exit_does_not_end_the_loop() -> None:
    def exits(ctx: StepContext) -> Observation:
        raise SystemExit(3)

    env = DynamicSimplexWrapper(gymnasium.make("CartPole-v1"), safety=cp.fallback,
                                adapter=exits, config=cp.CONFIG,
                                schema=cp.SCHEMA, surrogate=cp.ZoneScores(), dt_s=cp.DT_S)
    env.reset(seed=0)
    try:
        _, _, _, _, info = env.step(0)
    except SystemExit:  # pragma: no cover - the finding, if it ever comes back
        pytest.fail("SystemExit from the adapter escaped step()")
    assert info["rta"]["fault"]


@pytest.mark.parametrize("kind", ["raises", "outside the action space", "None"])
def test_a_failing_performant_controller_fails_closed_in_pair_mode(kind: str) -> None:
    def bad(obs: Any, info: Any) -> Any:
        if kind == "raises":
            raise ValueError("policy bug")
        return 5 if kind == "outside the action space" else None

    inner = RecordActions(gymnasium.make("CartPole-v1"))
    env = cp.wrap(inner, performant=bad)
    obs, info = env.reset(seed=0)
    faults = 0
    for _ in range(300):
        before = np.array(obs)
        obs, _, term, trunc, info = env.step(None)
        rta = info["rta"]
        assert rta["controller"] == "fallback"  # the agent never drives a step
        assert inner.actions[-1] == cp.fallback(before, {})
        if rta["fault"]:
            faults += 1
            assert rta["reason"] == "internal-fault" and "performant controller" in rta["detail"]
        if term or trunc:
            break
    # asked each time the ladder handed back (the ordinary reverse path), failed each time
    assert faults >= 2 and env.episode.performant_faults == faults
    assert env.episode.faults == {"internal-fault": faults}


def test_configuration_mistakes_name_the_parameter() -> None:
    make = gymnasium.make
    with pytest.raises(ConfigError, match="dt_s"):
        DynamicSimplexWrapper(make("CartPole-v1"), safety=cp.fallback, adapter=cp.adapter,
                              config=cp.CONFIG, schema=cp.SCHEMA, surrogate=cp.ZoneScores())
    with pytest.raises(ConfigError, match="dt_s"):
        cp.wrap(make("CartPole-v1"), dt_s=None) if False else DynamicSimplexWrapper(
            make("CartPole-v1"), safety=cp.fallback, adapter=cp.adapter, config=cp.CONFIG,
            schema=cp.SCHEMA, surrogate=cp.ZoneScores(), dt_s=-1.0)
    three = {**cp.CONFIG, "controllers": [*cp.CONFIG["controllers"][:1],
                                          {"id": "mid", "role": "safety"},
                                          *cp.CONFIG["controllers"][1:]]}
    with pytest.raises(ConfigError, match="controllers"):
        DynamicSimplexWrapper(make("CartPole-v1"), safety=cp.fallback, adapter=cp.adapter,
                              config=three, schema=cp.SCHEMA, dt_s=0.02)
    with pytest.raises(ConfigError, match="clock"):
        cp.wrap(make("CartPole-v1"), clock="wall")
    with pytest.raises(ConfigError, match="safety"):
        DynamicSimplexWrapper(make("CartPole-v1"), safety=None,  # type: ignore[arg-type]
                              adapter=cp.adapter, dt_s=0.02)
    with pytest.raises(ConfigError, match="strategy"):
        DynamicSimplexWrapper(make("CartPole-v1"), safety=cp.fallback, adapter=cp.adapter,
                              config={"strategy": "magic"}, dt_s=0.02)


def test_records_are_written_and_closed_with_the_environment(tmp_path: Path) -> None:
    path = tmp_path / "records.jsonl"
    env = cartpole(records=path)
    rows = run(env, cp.random_agent(4), seed=4)
    env.close()
    recs = [json.loads(line) for line in path.read_text().splitlines()]
    switches = sum(r["switched"] for r in rows)
    assert switches >= 1
    assert sum(1 for r in recs if r.get("switched")) == switches
    assert env.arbiter.closed


def test_host_clock_mode_runs() -> None:
    env = cartpole(clock="host")
    rows = run(env, cp.random_agent(0), seed=0, steps=200)
    assert rows and {r["controller"] for r in rows} <= {"agent", "fallback"}


# -- the CartPole example's claims ------------------------------------------------------------
def test_the_fallback_alone_balances_the_pole_on_seeds_0_to_199() -> None:
    env = gymnasium.make("CartPole-v1")
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        for _ in range(500):
            obs, _, term, trunc, _ = env.step(cp.fallback(obs, {}))
            assert not term, f"seed {seed}: the fallback let the pole fall"
            if trunc:
                break


def test_a_random_agent_falls_alone_and_never_with_the_wrapper_on_seeds_0_to_199() -> None:
    env = cartpole()
    fell_alone = 0
    bare = gymnasium.make("CartPole-v1")
    for seed in range(200):
        alone = cp.episode(bare, cp.random_agent(seed), seed)
        fell_alone += alone["fell"]
        wrapped = cp.episode(env, cp.random_agent(seed), seed)
        assert not wrapped["fell"], f"seed {seed}: {wrapped}"
        assert wrapped["steps"] == 500
    assert fell_alone == 200


def test_the_cartpole_example_runs_as_documented(capsys: pytest.CaptureFixture[str]) -> None:
    ns = runpy.run_path(str(ROOT / "examples" / "gym_cartpole.py"))
    out = ns["main"](episodes=5)
    assert out["agent_alone_fell"] == 5 and out["wrapped_fell"] == 0
    assert "with Dynamic Simplex: fell in 0/5" in capsys.readouterr().out


@pytest.mark.slow
def test_the_stable_baselines3_example_keeps_a_briefly_trained_ppo_agent_up() -> None:
    pytest.importorskip("stable_baselines3")
    import gym_sb3

    out = gym_sb3.main(steps=10_000, episodes=20)
    assert out["alone_fell"] >= 1  # 10,000 steps of PPO is not enough alone
    assert out["wrapped_fell"] == 0
    assert out["agent_share"] > 0.5  # and it still drives most of the time


# -- found by a new user's review (Pendulum, a float32 Box) ---------------------------------
def pendulum(performant: Any) -> DynamicSimplexWrapper:
    from rta_sdk import Feature, FeatureKind, FeatureSchema, Scores

    schema = FeatureSchema([Feature("zone", FeatureKind.STRUCTURAL, 0, 1, integer=True)])

    class Calm:
        n_controllers, digest = 2, "calm"

        def score(self, f: Any) -> tuple[Any, ...]:
            return Scores(1.0, 0.0), Scores(0.5, 0.0)

    return DynamicSimplexWrapper(
        gymnasium.make("Pendulum-v1"), performant=performant,
        safety=lambda obs, info: np.array([-np.clip(obs[2], -2.0, 2.0)], dtype=np.float32),
        adapter=lambda ctx: Observation(ctx.t_s, 0.0, {"zone": 0}), schema=schema,
        surrogate=Calm(), config={**cp.CONFIG, "strategy": "greedy-simplex"}, dt_s=0.05)


@pytest.mark.parametrize("action", [np.array([1.0]), 1.0, [1.0], np.float64(1.0)])
def test_pair_mode_accepts_what_converts_into_a_box(action: Any) -> None:
    env = pendulum(lambda obs, info: action)
    env.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = env.step(None)
    assert env.episode.performant_faults == 0
    assert env.episode.steps_by_controller.get("agent", 0) == 20, info["rta"]


@pytest.mark.parametrize(("action", "why"), [(np.array([1.0, 2.0]), "shape"),
                                             (np.array([9.0]), "bounds"),
                                             (np.array([np.nan]), "bounds"),
                                             ("left", "not comparable")])
def test_an_action_outside_a_box_is_refused_with_the_reason(action: Any, why: str) -> None:
    env = pendulum(lambda obs, info: action)
    env.reset(seed=0)
    _, _, _, _, info = env.step(None)
    assert info["rta"]["fault"] and why in info["rta"]["detail"], info["rta"]["detail"]


class SeededAgent:
    """A stochastic performant controller whose reset takes the episode's seed."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng()

    def __call__(self, obs: Any, info: Any) -> int:
        return int(self.rng.integers(2))

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:  # Gymnasium's convention: None keeps the generator
            self.rng = np.random.default_rng(seed)


def test_a_controller_whose_reset_takes_a_seed_gets_the_episodes() -> None:
    check_env(cartpole(performant=SeededAgent()), skip_render_check=True)
    env = cartpole(performant=SeededAgent())
    a = run(env, lambda o, i: None, seed=9)
    assert run(env, lambda o, i: None, seed=9) == a


def test_reset_and_step_infos_have_the_same_keys() -> None:
    env = cartpole()
    _, info0 = env.reset(seed=0)
    _, _, _, _, info1 = env.step(0)
    assert set(info0["rta"]) == set(info1["rta"])


def test_the_summary_counts_switches_over_the_lifetime_and_the_run() -> None:
    env = cartpole()
    a = run(env, cp.random_agent(3), seed=3)
    b = run(env, cp.random_agent(4), seed=4)
    s = env.summary()
    both = sum(r["switched"] for r in a) + sum(r["switched"] for r in b)
    assert s["switches"] == s["forward_switches"] + s["reverse_switches"] == both
    assert s["run_switches"] == sum(r["switched"] for r in b)
