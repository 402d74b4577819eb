"""The testbed through the Gymnasium wrapper: the same episodes as the testbed's own loop
(examples/gym_highway.py; 20 seeds per fault mode in docs/gym.md), and Gymnasium's checker
on the testbed environment."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

pytest.importorskip("highway_env")

from gymnasium.utils.env_checker import check_env

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.parametrize(("fault", "first_seed", "seeds"), [("intermittent", 1, 2),
                                                             ("permanent", 4, 1)])
def test_the_wrapper_drives_the_same_episodes_as_the_testbed(fault: str, first_seed: int,
                                                             seeds: int) -> None:
    """DS through one wrapper, seed after seed (seed 2 after seed 1 came out different
    while a reset planner kept the first episode's monitor-clock origin)."""
    ns = runpy.run_path(str(ROOT / "examples" / "gym_highway.py"))
    rows = ns["main"](seeds=seeds, first_seed=first_seed, config="DS", fault=fault)
    for row in rows:
        assert row["identical"], row["differences"]
    assert any(row["switches"] >= 1 for row in rows)  # not only the learned policy's drive


def test_the_testbed_environment_passes_gymnasiums_checker() -> None:
    from rta_sdk.lab.sim.gym_env import TestbedEnv

    env = TestbedEnv("DS", route="random-1-highway")
    check_env(env, skip_render_check=True)
