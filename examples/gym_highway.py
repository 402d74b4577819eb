"""Dynamic Simplex around the testbed's learned policy on highway-env, through Gymnasium.

The testbed (``rta sim``) runs as a Gymnasium environment (``rta_sdk.lab.sim.gym_env``)
and the SDK's wrapper drives it with the shipped learned ONNX policy and IDM, in pair
mode. For each seed the script runs the same episode twice, through the wrapper and
through the testbed's own loop, and compares them step by step: who drove each step, the
switches, the travel time, the distance, a collision (docs/gym.md). One wrapper runs all the
seeds in turn (its reset must start each episode as afresh as a new testbed episode does).

    python examples/gym_highway.py                  # seeds 0-19, DS, no faults, track1
    python examples/gym_highway.py --seeds 3 --fault intermittent
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from rta_sdk.lab.sim.gym_env import make_testbed_wrapper
from rta_sdk.lab.sim.testbed import Episode, EpisodeSpec, models_for

# the row's columns that the wrapper's loop owns (the environment does not see decisions)
# or that are measured on the host's clock
DECISION_COLUMNS = {
    "forward_switches", "reverse_switches", "performant_share", "time_learned_s",
    "time_idm_s", "cold_handovers", "envelope_switches", "envelope_steps",
    "first_forward_s", "first_forward_reason", "planner_decisions", "planner_ms_mean",
    "planner_ms_p99", "planner_iterations_mean", "last_controller", "wall_s", "steps_per_s",
}


def through_testbed(config: str, fault: str, route: str, seed: int) -> dict[str, Any]:
    ep = Episode(EpisodeSpec(config=config, fault=fault, seed=seed, route=route),
                 models_for(None), record_frames=True)
    row = ep.run().row()
    row["controllers"] = [f.decision.controller for f in ep.frames]
    return row


def through_wrapper(env: Any, seed: int) -> dict[str, Any]:
    env.reset(seed=seed)
    controllers, done = [], False
    info: dict[str, Any] = {}
    while not done:
        _, _, terminated, truncated, info = env.step(None)  # pair mode: the wrapper drives
        controllers.append(info["rta"]["controller"])
        done = terminated or truncated
    row = dict(info["testbed"])
    ep = info["rta"]["episode"]
    row.update(forward_switches=ep["forward_switches"], reverse_switches=ep["reverse_switches"],
               time_learned_s=round(ep["time_by_controller_s"].get("learned", 0.0), 2),
               controllers=controllers)
    return row


def differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    keys = (set(a) | set(b)) - DECISION_COLUMNS - {"controllers"}
    out = [f"{k}: {a.get(k)!r:.100} != {b.get(k)!r:.100}" for k in sorted(keys)
           if a.get(k) != b.get(k)]
    ca, cb = a["controllers"], b["controllers"]
    if ca != cb:
        first = next((i for i, (x, y) in enumerate(zip(ca, cb)) if x != y), min(len(ca), len(cb)))
        out.append(f"controllers: from step {first} on ({ca[first:first + 3]} != "
                   f"{cb[first:first + 3]}; {len(ca)} and {len(cb)} steps)")
    for k in ("forward_switches", "reverse_switches", "time_learned_s"):
        if a[k] != b[k]:
            out.append(f"{k}: {a[k]!r} != {b[k]!r}")
    return out


def main(seeds: int = 20, first_seed: int = 0, config: str = "DS", fault: str = "none",
         route: str = "track1") -> list[dict[str, Any]]:
    env = make_testbed_wrapper(config, fault=fault, route=route)
    out = []
    for seed in range(first_seed, first_seed + seeds):
        t0 = time.perf_counter()
        a = through_testbed(config, fault, route, seed)
        t1 = time.perf_counter()
        b = through_wrapper(env, seed)
        t2 = time.perf_counter()
        diff = differences(a, b)
        out.append({"seed": seed, "identical": not diff, "differences": diff,
                    "steps": a["steps"], "collision": a["collision"],
                    "switches": a["forward_switches"] + a["reverse_switches"],
                    "testbed_s": t1 - t0, "wrapper_s": t2 - t1})
        print(f"seed {seed}: {'identical' if not diff else 'DIFFERENT'} "
              f"({a['steps']} steps, {a['forward_switches']} forward / "
              f"{a['reverse_switches']} reverse switches, collision {a['collision']}; "
              f"testbed {t1 - t0:.1f} s, wrapper {t2 - t1:.1f} s)"
              + ("" if not diff else "\n  " + "\n  ".join(diff[:5])), flush=True)
    env.close()
    same = sum(r["identical"] for r in out)
    print(f"{same} of {len(out)} episodes identical through the wrapper and the testbed")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--config", default="DS")
    ap.add_argument("--fault", default="none")
    ap.add_argument("--route", default="track1")
    a = ap.parse_args()
    main(a.seeds, a.first_seed, a.config, a.fault, a.route)
