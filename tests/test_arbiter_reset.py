"""Arbiter.reset: a new run on the same parts decides as a new arbiter would (the default
configuration, the shipped models, the planner re-seeded), and keeps the lifetime counters."""

from __future__ import annotations

import runpy
from pathlib import Path
from typing import Any

from rta_sdk import Arbiter, ManualClock, Observation, load_config

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = runpy.run_path(str(ROOT / "examples" / "embed_minimal.py"))


def new() -> Arbiter:
    """The default configuration and shipped models on a clock that does not move during a
    step: the planner is bounded by its iterations, so decisions are reproducible."""
    return Arbiter(load_config(), clock=ManualClock())


def drive(arbiter: Arbiter) -> list[tuple[Any, ...]]:
    out = []
    features = EXAMPLE["FEATURES"]
    for t, speed, occluded in EXAMPLE["vehicle_stream"]():
        d = arbiter.step(Observation(t, speed, dict(features),
                                     {"occlusion": "CRITICAL" if occluded else "OK"},
                                     segment=0, segment_remaining_m=max(1.0, 90.0 - 3 * t)))
        out.append((d.controller, d.reason, d.switched, d.shadow,
                    None if d.planner is None else (d.planner.controller, d.planner.q_values)))
    return out


def test_a_reset_arbiter_decides_as_a_new_one() -> None:
    arbiter = new()
    first = drive(arbiter)
    assert {c for c, *_ in first} == {"performant", "safety"}  # it switched both ways
    assert any(p is not None for *_, p in first)  # and the planner answered
    arbiter.reset()
    again = drive(arbiter)
    assert again == first
    assert again == drive(new())
    # lifetime counters: both runs
    assert arbiter.steps == 2 * len(first)
    assert arbiter.summary()["forward_switches"] == 2 * sum(
        1 for c, r, s, *_ in first if s and c == "safety")


def test_reset_with_a_seed_re_seeds_the_planners_search() -> None:
    arbiter = new()
    base = drive(arbiter)
    arbiter.reset(seed=0)  # planning.seed is 0: the same search
    assert drive(arbiter) == base
    arbiter.reset(seed=12345)
    other = drive(arbiter)
    assert other != base  # another seed, another search (Q values differ)
    arbiter.reset(seed=12345)
    assert drive(arbiter) == other  # reproducible for its seed


def test_reset_after_a_fault_starts_on_the_initial_controller() -> None:
    arbiter = new()
    d = arbiter.step({"t_s": 0.0, "speed_mps": float("nan"), "features": {}})
    assert d.fault and d.controller == "safety"
    arbiter.step({"t_s": 5.0, "speed_mps": 1.0, "features": {}})
    arbiter.reset()
    assert arbiter.active == "performant" and arbiter.shadow is None
    # the time line starts afresh: an earlier time than the last run's is accepted
    first = drive(arbiter)[0]
    assert first[0] == "performant"
