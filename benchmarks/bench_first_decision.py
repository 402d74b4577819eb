"""The first reverse decision after a forward switch, with and without the score-table
prefetch (issue 28), side by side in one run.

For each sampled weather state, three planners built as the arbiter builds them (default
configuration: 500 iterations, 20 ms budget, 2 ms slices; the shipped ONNX surrogate; the
compiled kernel; the system clock):

- **cold**: nothing before the switch; the decision fills the table as it searches;
- **prefetched**: the performant controller drove first: ``prefetch(root, 1 ms)`` once per
  step until the block around the state is in (steps and time per call reported), then the
  decision;
- **warm**: a second decision from the same state (another seed) on a planner that already
  decided once: the table holds what the search reads (the reference a prefetch aims at).

The decision's time is the sum of its ``think(2 ms)`` slices until it is done (the planner
time the arbiter spends on it), and the wall time from the switch to the advice at 10 Hz
steps is slices x 100 ms; reported: median per repetition, 3 repetitions.

    python benchmarks/bench_first_decision.py [--states 30] [--reps 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import numpy as np
from _stats import machine

from rta_sdk import av_schema
from rta_sdk._config import config_from_mapping
from rta_sdk._planning.ds_planner import DynamicSimplexPlanner
from rta_sdk._surrogate.onnx import OnnxSurrogate
from rta_sdk._types import State

SCH = av_schema()


def state(weather: tuple[float, ...], controller: int, t: float) -> State:
    return State(t, 2.0, (0.0, 0.0, 0.0), weather, 2.0, controller, (0, 0, 0), (0,), 1, 0, 40.0)


def decide(p: DynamicSimplexPlanner, root: State, slice_ms: float) -> dict[str, float]:
    t_total, slices = 0.0, 0
    p.reset(root, (0, 1))
    while True:
        t0 = time.perf_counter()
        adv = p.think(slice_ms)
        t_total += time.perf_counter() - t0
        slices += 1
        if adv.done:
            break
    mcts = p._mcts
    fills = getattr(mcts, "fills", 0)
    return {"ms": t_total * 1e3, "slices": slices, "iterations": adv.iterations,
            "fills": fills}


def progress(it, **kw):
    try:
        from tqdm import tqdm

        return tqdm(it, leave=False, file=sys.stderr, **kw)
    except ImportError:
        return it


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=30)
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    cfg = config_from_mapping({})
    slice_ms = cfg.planning.slice_ms
    sur = OnnxSurrogate.load()
    print(f"# {machine()}; loadavg {os.getloadavg()[0]:.2f}; {args.states} states x "
          f"{args.reps} repetitions; 500 iterations, budget {cfg.planning.budget_ms:g} ms, "
          f"slices {slice_ms:g} ms, prefetch {cfg.planning.prefetch_ms:g} ms per step")
    per_rep: dict[str, list[float]] = {"cold": [], "prefetched": [], "warm": []}
    detail: dict[str, list[dict[str, float]]] = {k: [] for k in per_rep}
    pf_calls: list[float] = []
    pf_steps: list[int] = []
    for rep in progress(range(args.reps), desc="repetitions"):
        rng = np.random.default_rng(rep)
        rows: dict[str, list[float]] = {k: [] for k in per_rep}
        for _ in progress(range(args.states), desc="states"):
            w = (*(float(v) for v in rng.integers(0, 21, 3) * 5.0), 45.0)
            drive, switch = state(w, 0, 0.0), state(w, 1, 1.5)
            p = DynamicSimplexPlanner(cfg, SCH, sur)
            assert p.kernel == "numba", p.kernel_note
            r = decide(p, switch, slice_ms)
            rows["cold"].append(r["ms"])
            detail["cold"].append(r)
            q = DynamicSimplexPlanner(cfg, SCH, sur)
            steps = 0
            while True:
                t0 = time.perf_counter()
                done = q.prefetch(drive, cfg.planning.prefetch_ms)
                pf_calls.append((time.perf_counter() - t0) * 1e3)
                steps += 1
                if done:
                    break
            pf_steps.append(steps)
            r = decide(q, switch, slice_ms)
            rows["prefetched"].append(r["ms"])
            detail["prefetched"].append(r)
            p.restart(seed=rep + 1)  # p's table holds what its cold decision filled
            r = decide(p, switch, slice_ms)
            rows["warm"].append(r["ms"])
            detail["warm"].append(r)
        for k in per_rep:
            per_rep[k].append(float(np.median(rows[k])))
    print("\n| first decision after the switch | planner ms, median per repetition | median |"
          " slices (median) | fills (mean) | iterations (median) |")
    print("|---|---|---|---|---|---|")
    for k in per_rep:
        d = detail[k]
        print(f"| {k} | {' / '.join(f'{x:.2f}' for x in per_rep[k])} | "
              f"{np.median(per_rep[k]):.2f} | {np.median([x['slices'] for x in d]):.0f} | "
              f"{np.mean([x['fills'] for x in d]):.2f} | "
              f"{np.median([x['iterations'] for x in d]):.0f} |")
    c, f, w = (float(np.median(per_rep[k])) for k in ("cold", "prefetched", "warm"))
    print(f"\ncold / prefetched: {c / f:.1f}x; prefetched / warm: {f / w:.2f}x")
    a = np.asarray(pf_calls)
    print(f"prefetch while driving: {np.median(pf_steps):.0f} steps (median; max "
          f"{max(pf_steps)}) until the block is in; per call p50 {np.percentile(a, 50):.2f} ms, "
          f"p99 {np.percentile(a, 99):.2f} ms, max {a.max():.2f} ms "
          f"(budget {cfg.planning.prefetch_ms:g} ms)")


if __name__ == "__main__":
    main()
